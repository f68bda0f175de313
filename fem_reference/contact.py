"""Frictionless node-to-segment penalty contact: module outer surfaces against the sleeve's
inner surface and against each other's outer surfaces.

Surfaces are the P2 nodes of the tagged boundaries, ordered by reference angle around
their module (or cluster) centre into closed polygons. A slave node (a module's outer-surface
node on an exterior facet) penetrates a master polygon when it lies inside another module's
outer polygon, or outside the sleeve's inner polygon; then, with g < 0 its signed distance to
the closest master segment (a, b) at parameter xi and n that segment's unit normal,

    E = L_s * e(d),  d = -g,  e'' = kappa min(d / delta, 1)   per unit depth

(L_s the slave node's tributary length) is added to the potential: a penalty whose stiffness
ramps from 0 at first touch to kappa over delta = 5 um, so that the tangent is continuous
and Newton does not chatter on the active set. Residual and tangent use the first variation with n and xi held
fixed within an iteration (the usual node-to-segment simplification; exact as g -> 0).
kappa = 1 N/mm^3: at the ~5 kPa gauge pressures here the penetration is ~5-10 um, far below
the overlap tolerance. The contact search runs on rank 0 from gathered node positions; rank 0
adds the entries (PETSc moves off-process entries at assembly).
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc

from dolfinx import fem

from meshes.geometry import ARC0, OUTER, SLEEVE_INNER, points_in_polygon

KAPPA = 1.0    # [N/mm^3]
DELTA = 5e-3   # [mm] penetration over which the penalty stiffness ramps from 0 to KAPPA


class Contact:
    def __init__(self, model, kappa: float = KAPPA):
        self.model, self.kappa = model, kappa
        V, msh, comm = model.V, model.msh, model.comm
        self.comm = comm
        imap = V.dofmap.index_map
        n_owned = imap.size_local
        X = V.tabulate_dof_coordinates()[:, :2]
        f2c = msh.topology.connectivity(1, 2)
        fv, fi = model.ft.values, model.ft.indices
        fk, fm = fv % 1000, fv // 1000 - 1
        outer = (fk == OUTER) | ((fk >= ARC0) & (fk < ARC0 + 6))
        exterior = np.array([len(f2c.links(f)) == 1 for f in fi], dtype=bool)
        groups = []   # (surface id, facets, slave?) ; surface id M = sleeve
        for i in range(model.M):
            groups.append((i, fi[outer & (fm == i)], False))
            groups.append((i, fi[outer & (fm == i) & exterior], True))
        if model.spec.has_sleeve():
            groups.append((model.M, fi[fv == SLEEVE_INNER], False))
        local = []
        for sid, fac, slave in groups:
            d = fem.locate_dofs_topological(V, 1, fac.astype(np.int32))
            d = d[d < n_owned]
            local.append((sid, slave, d))
        self.local = local
        # global block index -> (module, arc j) for the nodes of every sensor arc
        arcs = []
        for i in range(model.M):
            for j in range(6):
                fac = fi[(fk == ARC0 + j) & (fm == i)].astype(np.int32)
                d = fem.locate_dofs_topological(V, 1, fac)
                d = d[d < n_owned]
                arcs.append((i, j, imap.local_to_global(d.astype(np.int32))))
        all_arcs = comm.gather(arcs, root=0)
        self.arc_of = {}
        if comm.rank == 0:
            for part in all_arcs:
                for i, j, g in part:
                    for gg in g.tolist():
                        self.arc_of[int(gg)] = (i, j)
        # rank 0 gets (sid, slave, global block index, reference coords)
        mine = [(sid, slave, imap.local_to_global(d.astype(np.int32)), X[d])
                for sid, slave, d in local]
        allm = comm.gather(mine, root=0)
        self.surfaces = None
        if comm.rank == 0:
            cen = model.spec.centres_mm()
            g0 = cen.mean(axis=0)
            surf = {}
            for k, (sid, slave, _, _) in enumerate(mine):
                gi = np.concatenate([r[k][2] for r in allm]).astype(np.int64)
                Xr = np.vstack([r[k][3] for r in allm])
                c = g0 if sid == model.M else cen[sid]
                # the order in which rank 0 will receive displacements of this group
                surf[(sid, slave)] = (gi, Xr, c)
            self.surfaces = {}
            for (sid, slave), (gi, Xr, c) in surf.items():
                o = np.argsort(np.arctan2(Xr[:, 1] - c[1], Xr[:, 0] - c[0]))
                self.surfaces[(sid, slave)] = (gi, Xr, o)
            # tributary lengths of slave nodes, from the module's reference polygon
            self.trib = {}
            for i in range(model.M):
                gi_all, X_all, o_all = self.surfaces[(i, False)]
                P = X_all[o_all]
                seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
                trib = 0.5 * (seg + np.roll(seg, 1))
                by_dof = dict(zip(gi_all[o_all].tolist(), trib.tolist()))
                gi_s = self.surfaces[(i, True)][0]
                self.trib[i] = np.array([by_dof[g] for g in gi_s.tolist()])
        self.active = 0
        self.max_penetration = 0.0
        self.arc_forces = np.zeros((model.M, 6, 2))   # [N per mm depth], rank 0, last add_to
        # total normal penalty force on each module [N per mm depth], rank 0, last add_to:
        # column 0 from other modules, column 1 from the sleeve
        self.module_forces = np.zeros((model.M, 2))

    def _positions(self):
        """Rank 0: {key: deformed coords in received order}."""
        U = self.model.u.x.array.reshape(-1, 2)
        mine = [U[d] for _, _, d in self.local]
        allm = self.comm.gather(mine, root=0)
        if self.comm.rank != 0:
            return None
        out = {}
        for k, (sid, slave, _) in enumerate(self.local):
            out[(sid, slave)] = np.vstack([r[k] for r in allm])
        return out

    def add_to(self, R, A):
        """Add contact residual to R (PETSc Vec) and tangent to A (assembled Mat)."""
        pos = self._positions()
        rows_r, vals_r, trip = [], [], []
        n_active, worst = 0, 0.0
        arc_f = np.zeros((self.model.M, 6, 2))
        mod_f = np.zeros((self.model.M, 2))
        if self.comm.rank == 0:
            M = self.model.M
            polys = {}
            for key, (gi, Xr, o) in self.surfaces.items():
                if not key[1]:
                    x = Xr[o] + pos[key][o]
                    polys[key[0]] = (gi[o], x)
            kap = self.kappa
            for i in range(M):
                gs, Xs, _ = self.surfaces[(i, True)]
                xs = Xs + pos[(i, True)]
                Ls = self.trib[i]
                for k, (gm, xm) in polys.items():
                    if k == i:
                        continue
                    lo, hi = xm.min(axis=0), xm.max(axis=0)
                    near = np.all((xs >= lo - 1) & (xs <= hi + 1), axis=1)
                    if not near.any():
                        continue
                    idx = np.flatnonzero(near)
                    inside = points_in_polygon(xs[idx], xm)
                    pen = idx[~inside] if k == M else idx[inside]
                    if not len(pen):
                        continue
                    a, b = xm, np.roll(xm, -1, axis=0)
                    ga, gb = gm, np.roll(gm, -1)
                    ab = b - a
                    L2 = np.einsum("kd,kd->k", ab, ab)
                    tan = ab / np.sqrt(L2)[:, None]
                    nout = np.column_stack([tan[:, 1], -tan[:, 0]])   # CCW polygon: outward
                    vn = nout + np.roll(nout, 1, axis=0)              # vertex normals
                    vn /= np.linalg.norm(vn, axis=1)[:, None]
                    sign = -1.0 if k == M else 1.0                    # sleeve: inward
                    for s in pen:
                        p = xs[s]
                        t = np.clip(np.einsum("kd,kd->k", p - a, ab) / L2, 0, 1)
                        q = a + t[:, None] * ab
                        dist = np.linalg.norm(p - q, axis=1)
                        e = int(np.argmin(dist))
                        xi = float(t[e])
                        # continuous normal field: interpolated vertex normals
                        n = (1 - xi) * vn[e] + xi * vn[(e + 1) % len(vn)]
                        n = sign * n / np.linalg.norm(n)
                        g = float((p - q[e]) @ n)
                        if g >= 0:
                            continue
                        worst = max(worst, -g)
                        n_active += 1
                        w = np.array([1.0, -(1 - xi), -xi])
                        nodes = np.array([gs[s], ga[e], gb[e]])
                        dpen = -g
                        if dpen < DELTA:                      # C2 penalty: no chatter
                            Fd, Kd = kap * dpen ** 2 / (2 * DELTA), kap * dpen / DELTA
                        else:
                            Fd, Kd = kap * (dpen - DELTA / 2), kap
                        f = -Fd * Ls[s]                       # dE/dg
                        if k == M:
                            mod_f[i, 1] += -f
                        else:
                            mod_f[i, 0] += -f
                            mod_f[k, 0] += -f
                        for wi, ni in zip(w, nodes):          # force on node: -f w n
                            arc = self.arc_of.get(int(ni))    # None: not on a sensor arc
                            if arc is not None:
                                arc_f[arc] -= f * wi * n
                        for wi, ni in zip(w, nodes):
                            for c in range(2):
                                rows_r.append(2 * ni + c)
                                vals_r.append(f * wi * n[c])
                        for wi, ni in zip(w, nodes):
                            for wj, nj in zip(w, nodes):
                                for c in range(2):
                                    for d in range(2):
                                        trip.append((2 * ni + c, 2 * nj + d,
                                                     Kd * Ls[s] * wi * wj * n[c] * n[d]))
        self.active, self.max_penetration = self.comm.bcast((n_active, worst), root=0)
        self.arc_forces, self.module_forces = arc_f, mod_f
        if self.comm.rank == 0 and rows_r:
            R.setValues(np.array(rows_r, dtype=PETSc.IntType), np.array(vals_r),
                        addv=PETSc.InsertMode.ADD_VALUES)
        R.assemblyBegin()
        R.assemblyEnd()
        if self.comm.rank == 0 and trip:
            for r_, c_, v_ in trip:
                A.setValue(int(r_), int(c_), v_, addv=PETSc.InsertMode.ADD_VALUES)
        A.assemble()
