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
and Newton does not chatter on the active set. The forces are those of the first variation
with n and xi held fixed (the usual node-to-segment simplification; exact as g -> 0); their
tangent is the full derivative of these forces (``pair_tangent``: n, xi and the vertex
normals differentiated, by central differences) for penetrations up to CONSISTENT_DEPTH, so
that Newton converges quadratically, and the fixed-normal one deeper (``fixed_normal_tangent``).
kappa = 1 N/mm^3: at the ~5 kPa gauge pressures here the penetration is ~5-10 um, far below
the overlap tolerance. The contact search runs on rank 0 from gathered node positions; rank 0
adds the residual (PETSc moves off-process entries at assembly) and sends each rank the
tangent entries of its rows, which ``Model._bordered`` merges into the Newton matrix.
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
        self._arc_lut = None
        # ownership ranges of the (blocked, global) dof rows: [r_0, r_1, ..., r_size]
        self._row_ranges = np.asarray(model.A.getOwnershipRanges())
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

    def _arc_index(self, nodes):
        """(..., 2) (module, arc) of global block indices, -1 where not on a sensor arc."""
        if self._arc_lut is None:
            n = max(self.arc_of) + 1 if self.arc_of else 0
            lut = np.full((n, 2), -1, dtype=np.int64)
            for g, ij in self.arc_of.items():
                lut[g] = ij
            self._arc_lut = lut
        lut = self._arc_lut
        out = np.full(nodes.shape + (2,), -1, dtype=np.int64)
        ok = nodes < len(lut)
        out[ok] = lut[nodes[ok]]
        return out

    def add_to(self, R, tangent=True):
        """Add the contact residual to R (PETSc Vec); return the contact tangent's entries
        in the rows this rank owns: (rows, cols, vals) in global dof numbers (duplicates
        to be summed; none when ``tangent`` is False)."""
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
                    sign = -1.0 if k == M else 1.0                    # sleeve: inward
                    e = closest_segments(xs[pen], xm)
                    nm = len(xm)
                    nodes5 = np.column_stack([gs[pen]] + [gm[(e + o) % nm] for o in (-1, 0, 1, 2)])
                    X5 = np.concatenate([xs[pen][:, None, :],
                                         np.stack([xm[(e + o) % nm] for o in (-1, 0, 1, 2)],
                                                  axis=1)], axis=1)
                    f_nodes, g, n = pair_forces(X5, Ls[pen], sign, self.kappa)
                    act = g < 0
                    if not act.any():
                        continue
                    f_nodes, g, n, X5 = f_nodes[act], g[act], n[act], X5[act]
                    nodes5, Lp = nodes5[act], Ls[pen][act]
                    worst = max(worst, float(np.max(-g)))
                    n_active += int(act.sum())
                    fs = -np.einsum("kd,kd->k", f_nodes[:, 0], n)    # normal force on slave
                    if k == M:
                        mod_f[i, 1] += fs.sum()
                    else:
                        mod_f[i, 0] += fs.sum()
                        mod_f[k, 0] += fs.sum()
                    nodes3 = nodes5[:, [0, 2, 3]]
                    arc = self._arc_index(nodes3)                     # force on node: -R
                    on = arc[..., 0] >= 0
                    np.add.at(arc_f, (arc[on][:, 0], arc[on][:, 1]), -f_nodes[on])
                    r6 = (2 * nodes3[:, :, None] + np.arange(2)).reshape(-1, 6)
                    c10 = (2 * nodes5[:, :, None] + np.arange(2)).reshape(-1, 10)
                    rows_r.append(r6.reshape(-1))
                    vals_r.append(f_nodes.reshape(-1))
                    if not tangent:
                        continue
                    Kp = pair_tangent(X5, Lp, sign, self.kappa)       # (m, 6, 10)
                    deep = -g > CONSISTENT_DEPTH
                    if deep.any():
                        Kp[deep] = fixed_normal_tangent(X5[deep], Lp[deep], sign, self.kappa)
                    trip.append((np.broadcast_to(r6[:, :, None], Kp.shape).reshape(-1),
                                 np.broadcast_to(c10[:, None, :], Kp.shape).reshape(-1),
                                 Kp.reshape(-1)))
        self.active, self.max_penetration = self.comm.bcast((n_active, worst), root=0)
        self.arc_forces, self.module_forces = arc_f, mod_f
        if self.comm.rank == 0 and rows_r:
            R.setValues(np.concatenate(rows_r).astype(PETSc.IntType), np.concatenate(vals_r),
                        addv=PETSc.InsertMode.ADD_VALUES)
        R.assemblyBegin()
        R.assemblyEnd()
        # the tangent's entries to the ranks owning their rows
        parts = None
        if self.comm.rank == 0:
            if trip:
                rr, cc, vv = (np.concatenate([t[j] for t in trip]) for j in range(3))
            else:
                rr = cc = np.zeros(0, dtype=np.int64)
                vv = np.zeros(0)
            ranges = np.asarray(self._row_ranges)
            owner = np.searchsorted(ranges[1:], rr, side="right")
            parts = [(rr[owner == q], cc[owner == q], vv[owner == q])
                     for q in range(self.comm.size)]
        return self.comm.scatter(parts, root=0)


def closest_segments(p, xm):
    """(m,) index e of the segment (xm[e], xm[e + 1]) of the closed polygon xm (K, 2) closest
    to each point p (m, 2) (the first on ties)."""
    a, b = xm, np.roll(xm, -1, axis=0)
    ab = b - a
    L2 = np.einsum("kd,kd->k", ab, ab)
    t = np.clip(np.einsum("mkd,kd->mk", p[:, None, :] - a[None], ab) / L2, 0, 1)
    q = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(p[:, None, :] - q, axis=2)
    return np.argmin(dist, axis=1)


def _unit_normal_out(a, b):
    """Outward unit normal (m, 2) of segments a -> b of a CCW polygon."""
    ab = b - a
    tan = ab / np.sqrt(np.einsum("md,md->m", ab, ab))[:, None]
    return np.column_stack([tan[:, 1], -tan[:, 0]])


def pair_forces(X5, Ls, sign, kappa):
    """Penalty forces of m slave/segment pairs, each with its closest segment held fixed.

    X5 : (m, 5, 2) deformed positions [mm] of the slave node and of the master polygon's
        nodes e-1, e, e+1, e+2 (segment (e, e+1), its neighbours giving the vertex normals).
    Ls : (m,) tributary lengths [mm]; sign: +1 against a module, -1 against the sleeve.
    Returns (R (m, 3, 2) [N/mm per mm depth] on the slave, node e and node e+1, the terms
    added to dPsi/du; g (m,) signed gaps [mm]; n (m, 2) the contact normals). Pairs with
    g >= 0 carry no force.
    """
    p, m0, a, b, m3 = (X5[:, j] for j in range(5))
    ab = b - a
    L2 = np.einsum("md,md->m", ab, ab)
    xi = np.clip(np.einsum("md,md->m", p - a, ab) / L2, 0, 1)
    q = a + xi[:, None] * ab
    n_prev, n_e, n_next = _unit_normal_out(m0, a), _unit_normal_out(a, b), _unit_normal_out(b, m3)
    va, vb = n_e + n_prev, n_next + n_e                                  # vertex normals
    va /= np.linalg.norm(va, axis=1)[:, None]
    vb /= np.linalg.norm(vb, axis=1)[:, None]
    n = (1 - xi)[:, None] * va + xi[:, None] * vb    # continuous normal field
    n = sign * n / np.linalg.norm(n, axis=1)[:, None]
    g = np.einsum("md,md->m", p - q, n)
    d = np.maximum(-g, 0.0)                           # penetration
    # C2 penalty: e'' = kappa min(d / DELTA, 1), Fd = e'(d)
    Fd = np.where(d < DELTA, kappa * d ** 2 / (2 * DELTA), kappa * (d - DELTA / 2))
    f = -Fd * Ls                                      # dE/dg
    w = np.column_stack([np.ones_like(xi), -(1 - xi), -xi])
    R = f[:, None, None] * w[:, :, None] * n[:, None, :]
    return R, g, n


FD_STEP = 1e-7   # [mm] central-difference step of the contact tangent
# [mm] deeper pairs use the fixed-normal tangent (symmetric positive semi-definite): far from
# equilibrium (a penetration many times DELTA, e.g. a long linear step into the sleeve) the
# full linearisation's rotation terms send Newton astray
CONSISTENT_DEPTH = 4 * DELTA


def fixed_normal_tangent(X5, Ls, sign, kappa):
    """(m, 6, 10) tangent of ``pair_forces`` with n and xi held fixed:
    K = kappa_d L_s w w^T (x) n n^T on (slave, e, e+1), zero on nodes e-1 and e+2."""
    R, g, n = pair_forces(X5, Ls, sign, kappa)
    p, a, b = X5[:, 0], X5[:, 2], X5[:, 3]
    ab = b - a
    xi = np.clip(np.einsum("md,md->m", p - a, ab) / np.einsum("md,md->m", ab, ab), 0, 1)
    d = np.maximum(-g, 0.0)
    Kd = kappa * np.minimum(d / DELTA, 1.0)
    w = np.column_stack([np.ones_like(xi), -(1 - xi), -xi])
    blk = (Kd * Ls)[:, None, None, None, None] * w[:, :, None, None, None] * \
        w[:, None, None, :, None] * n[:, None, :, None, None] * n[:, None, None, None, :]
    K = np.zeros((len(X5), 6, 10))
    K[:, :, [0, 1, 4, 5, 6, 7]] = blk.reshape(len(X5), 6, 6)   # columns of slave, e, e+1
    return K


def pair_tangent(X5, Ls, sign, kappa, h=FD_STEP):
    """(m, 6, 10) derivative of ``pair_forces``' R (slave, e, e+1; x, y) with respect to the
    five nodes' positions (slave, e-1, e, e+1, e+2; x, y), by central differences (the
    forces are C1 in the positions: the penalty is C2, the normal field continuous).
    The full linearisation, normal and projection included, keeps Newton quadratic."""
    m = len(X5)
    K = np.empty((m, 6, 10))
    for c in range(10):
        dX = np.zeros_like(X5)
        dX[:, c // 2, c % 2] = h
        Rp = pair_forces(X5 + dX, Ls, sign, kappa)[0]
        Rm = pair_forces(X5 - dX, Ls, sign, kappa)[0]
        K[:, :, c] = ((Rp - Rm) / (2 * h)).reshape(m, 6)
    return K
