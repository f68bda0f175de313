"""Post-processing of a solved ``Model``: sensor values, module geometry, overlap, fields.

Sensor values at arc j of module i (all at the arc tagged ``arc_tag(i, j)``):
- membrane_strain: engineering hoop strain of the outer surface, deformed arc length over
  reference arc length minus 1 (= the stretch minus 1 averaged over the arc) [-];
- hoop_force: hoop force through the wall, averaged over the sensor sector,
  DEPTH / dtheta * int_sector (P E_t) . e_t / R dA, with E_t / e_t the reference / deformed
  hoop directions [N];
- contact_force: at a bonded sensor, the normal force the patch carries (compression > 0),
  -DEPTH * patch_width * mean over the patch of (P d) . n, d / n the reference / deformed
  patch axis [N]; 0 where nothing is bonded.
- squeeze_force: the normal squeeze, the whole normal force transmitted through the sensor
  between the module and whatever touches it, compression > 0 [N]: contact_force plus the
  penalty contact forces on the arc's nodes (other modules, the sleeve's inner surface) plus
  the load-cell plates' pressure on the arc, each projected on the arc's outward normal
  (the normal of the chord between the arc's deformed end points). The spring model's
  counterpart is ``spring_model.sensors.normal_squeeze``.
Module centre and radius: centroid of the deformed outer boundary polygon, and the mean
distance of the outer boundary from it (arc-length weighted) [mm].
Overlap: the largest depth by which an outer-boundary node of one module lies inside the
deformed outer boundary of another, or outside the sleeve's deformed inner surface [mm];
results with max_overlap > OVERLAP_TOL are marked
``overlap_valid: false`` (no contact between membranes beside the patches, nor between
membranes and sleeve, is modelled).
"""
from __future__ import annotations

import math

import numpy as np

import ufl
from dolfinx import fem

from meshes.geometry import (ARC0, OUTER, PATCH0, SECTOR0, SLEEVE_INNER, base,
                             contact_list, points_in_polygon)
from . import compat
from .material import DEPTH

OVERLAP_TOL = 0.05   # [mm]


def sensor_values(model) -> dict:
    """(M, 6) arrays: membrane_strain, hoop_force [N], contact_force [N]."""
    M = model.M
    tag = model.q_tag
    key = np.where(tag > 0, tag, -1)
    nkey = 1000 * (M + 1) + 1000
    L = model._sum_by(model._cell_sums(model.arc_len_form), key, nkey)
    D = model._sum_by(model._cell_sums(model.arc_def_form), key, nkey)
    H = model._sum_by(model._cell_sums(model.hoop_form), key, nkey)
    Pf = model._sum_by(model._cell_sums(model.patch_form), key, nkey)
    A = model._sum_by(model._cell_sums(model.vol_form), key, nkey)
    S = model._sum_by(model._cell_sums(model.hoop_stretch_form), key, nkey)
    dth = math.radians(model.spec.sensor_arc_deg)
    strain = np.zeros((M, 6))
    surface = np.zeros((M, 6))
    hoop = np.zeros((M, 6))
    contact = np.zeros((M, 6))
    for i in range(M):
        for j in range(6):
            t = base(i) + SECTOR0 + j
            surface[i, j] = D[t] / L[t] - 1
            strain[i, j] = S[t] / A[t] - 1
            hoop[i, j] = DEPTH * H[t] / dth
    for i, j, k in contact_list(model.spec):
        t = base(i) + PATCH0 + j
        f = -DEPTH * model.spec.patch_width * Pf[t] / A[t]
        contact[i, j] = f
        if k >= 0:
            contact[k, (j + 3) % 6] = f
    squeeze = contact.copy()
    extra = _arc_forces(model, key, nkey)          # (M, 6, 2) [N], rank-independent
    if extra is not None:
        n = arc_normals(model)
        squeeze -= np.einsum("mjk,mjk->mj", extra, n)
    return {"membrane_strain": strain, "surface_strain": surface, "hoop_force": hoop,
            "contact_force": contact, "squeeze_force": squeeze}


def penalty_contact_forces(model) -> np.ndarray:
    """(M, 2) total normal penalty-contact force on each module [N]: column 0 from other
    modules' outer surfaces, column 1 from the sleeve's inner surface (zeros without contact).
    Most of the sleeve's contact lies between the bonded sensor points, outside every arc."""
    if model.contact is None:
        return np.zeros((model.M, 2))
    f = model.comm.bcast(model.contact.module_forces if model.comm.rank == 0 else None, root=0)
    return DEPTH * f


def _arc_forces(model, key, nkey):
    """Forces on each sensor arc from penalty contact and plates (M, 6, 2) [N], or None."""
    M = model.M
    out = np.zeros((M, 6, 2))
    have = False
    if model.contact is not None:
        f = model.comm.bcast(model.contact.arc_forces if model.comm.rank == 0 else None, root=0)
        out += DEPTH * f
        have = True
    if getattr(model, "plates", False):
        fx = model._sum_by(model._cell_sums(model.plate_arc_form), key, nkey)
        for i in range(M):
            for j in range(6):
                out[i, j, 0] += DEPTH * fx[base(i) + SECTOR0 + j]
        have = True
    return out if have else None


def arc_normals(model) -> np.ndarray:
    """(M, 6, 2) deformed outward unit normals of the sensor arcs: the chord between each arc's
    deformed end points, rotated clockwise (the boundary runs counter-clockwise)."""
    polys = outer_polygons(model)
    res = None
    if model.comm.rank == 0:
        half = math.radians(model.spec.sensor_arc_deg) / 2
        cref = model.spec.centres_mm()
        res = np.zeros((model.M, 6, 2))
        for i, (ref, cur) in enumerate(polys[:model.M]):
            a = _boundary_points(ref, cur, cref[i], model.spec.r_out, -half)
            b = _boundary_points(ref, cur, cref[i], model.spec.r_out, half)
            t = b - a
            n = np.column_stack([t[:, 1], -t[:, 0]])
            res[i] = n / np.linalg.norm(n, axis=1)[:, None]
    return model.comm.bcast(res, root=0)


def outer_polygons(model):
    """Rank 0: list per module of (ref_points (n,2), deformed_points (n,2)) ordered by angle."""
    msh = model.msh
    V1 = compat.vector_space(msh, 1)
    u1 = fem.Function(V1)
    u1.interpolate(model.u)
    X = V1.tabulate_dof_coordinates()[:, :2]
    n_owned = V1.dofmap.index_map.size_local
    fv = model.ft.values
    fk, fm = fv % 1000, fv // 1000 - 1
    outer = (fk == OUTER) | ((fk >= ARC0) & (fk < ARC0 + 6))
    mine = []
    U = u1.x.array.reshape(-1, 2)
    for i in range(model.M):
        fac = model.ft.indices[outer & (fm == i)].astype(np.int32)
        d = fem.locate_dofs_topological(V1, 1, fac)
        d = d[d < n_owned]
        mine.append((X[d], X[d] + U[d]))
    fac = model.ft.indices[fv == SLEEVE_INNER].astype(np.int32)
    d = fem.locate_dofs_topological(V1, 1, fac)
    d = d[d < n_owned]
    mine.append((X[d], X[d] + U[d]))
    allp = model.comm.gather(mine, root=0)
    if model.comm.rank != 0:
        return None
    cen = model.spec.centres_mm()
    polys = []
    for i in range(model.M):
        ref = np.vstack([r[i][0] for r in allp])
        cur = np.vstack([r[i][1] for r in allp])
        o = np.argsort(np.arctan2(ref[:, 1] - cen[i, 1], ref[:, 0] - cen[i, 0]))
        polys.append((ref[o], cur[o]))
    ref = np.vstack([r[model.M][0] for r in allp])
    cur = np.vstack([r[model.M][1] for r in allp])
    if len(ref):
        g = cen.mean(axis=0)
        o = np.argsort(np.arctan2(ref[:, 1] - g[1], ref[:, 0] - g[0]))
        polys.append((ref[o], cur[o]))
    return polys


def _centre_radius(P):
    x, y = P[:, 0], P[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    A = cr.sum() / 2
    c = np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (6 * A)
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    r = np.linalg.norm(P - c, axis=1)
    rm = (r + np.roll(r, -1)) / 2
    return c, float((rm * seg).sum() / seg.sum())


def _inside_depth(pts, poly, outside=False):
    """Depth of points inside a closed polygon, 0 outside (``outside``: the reverse)."""
    inside = points_in_polygon(pts, poly)
    if outside:
        inside = ~inside
    if not inside.any():
        return np.zeros(len(pts))
    p = pts[inside]
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("pkd,kd->pk", p[:, None, :] - a[None], ab) / np.einsum("kd,kd->k", ab, ab),
                0, 1)
    dist = np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)
    out = np.zeros(len(pts))
    out[inside] = dist
    return out


def _sensor_points(ref, cur, centre, r_out):
    """Deformed positions (6, 2) of the outer-surface points at reference angles 60 deg x j:
    the reference point plus the boundary displacement interpolated linearly in reference
    angle (periodic; bridges the gap the bonded patch leaves in the outer boundary)."""
    return _boundary_points(ref, cur, centre, r_out, 0.0)


def _boundary_points(ref, cur, centre, r_out, offset):
    """Deformed positions (6, 2) of the outer-surface points at reference angles
    60 deg x j + offset [rad] (interpolated as in ``_sensor_points``)."""
    th = np.arctan2(ref[:, 1] - centre[1], ref[:, 0] - centre[0])
    o = np.argsort(th)
    th, du = th[o], (cur - ref)[o]
    thp = np.concatenate([th - 2 * np.pi, th, th + 2 * np.pi])
    dup = np.vstack([du, du, du])
    tj = np.radians(60.0 * np.arange(6)) + offset
    tj = np.mod(tj + np.pi, 2 * np.pi) - np.pi
    d = np.column_stack([np.interp(tj, thp, dup[:, 0]), np.interp(tj, thp, dup[:, 1])])
    return centre + r_out * np.column_stack([np.cos(tj), np.sin(tj)]) + d


def geometry_and_overlap(model, with_sensors=False):
    """(centres (M,2), radii (M,), max_overlap) on every rank; with ``with_sensors`` also the
    deformed sensor points (M, 6, 2) [mm]."""
    polys = outer_polygons(model)
    res = None
    if model.comm.rank == 0:
        cs, rs, sp = [], [], []
        cref = model.spec.centres_mm()
        for i, (ref, cur) in enumerate(polys[:model.M]):
            c, r = _centre_radius(cur)
            cs.append(c)
            rs.append(r)
            sp.append(_sensor_points(ref, cur, cref[i], model.spec.r_out))
        cs, rs, sp = np.array(cs), np.array(rs), np.array(sp)
        worst = 0.0
        for i in range(model.M):
            lo_i, hi_i = polys[i][1].min(axis=0), polys[i][1].max(axis=0)
            for k in range(model.M):
                if k == i:
                    continue
                lo_k, hi_k = polys[k][1].min(axis=0), polys[k][1].max(axis=0)
                if np.any(lo_i > hi_k) or np.any(lo_k > hi_i):
                    continue
                worst = max(worst, float(_inside_depth(polys[i][1], polys[k][1]).max()))
        if len(polys) > model.M:   # modules through the sleeve's inner surface
            for i in range(model.M):
                worst = max(worst, float(_inside_depth(polys[i][1], polys[model.M][1],
                                                       outside=True).max()))
        res = (cs, rs, worst, sp) if with_sensors else (cs, rs, worst)
    return model.comm.bcast(res, root=0)


def fields(model):
    """dolfinx Functions for output: displacement (P1), Green-Lagrange strain, max principal
    strain, Cauchy stress [MPa], pressure [MPa] (DG0), cell tag (DG0)."""
    msh = model.msh
    V1 = compat.vector_space(msh, 1)
    u1 = fem.Function(V1, name="displacement")
    u1.interpolate(model.u)
    T0 = compat.tensor_space(msh, 0, "DG")
    F = model.F
    E = 0.5 * (F.T * F - ufl.Identity(2))
    sig = model.P * F.T / ufl.det(F)
    emax = (E[0, 0] + E[1, 1]) / 2 + ufl.sqrt(((E[0, 0] - E[1, 1]) / 2) ** 2 + E[0, 1] ** 2)
    out = [u1]
    for name, expr, space in (("green_lagrange_strain", E, T0), ("cauchy_stress", sig, T0),
                              ("max_principal_strain", emax, model.Q)):
        f = fem.Function(space, name=name)
        f.interpolate(compat.expression(expr, space))
        out.append(f)
    p = fem.Function(model.Q, name="pressure")
    p.x.array[:] = model.p_c.x.array
    tagf = fem.Function(model.Q, name="cell_tag")
    tagf.x.array[model.qdof] = model.cell_tag
    out += [p, tagf]
    return out
