"""gmsh (OCC) builders for single modules, clusters, sheets and layout files.

Each module is a membrane ring (outer radius ``r_out``, wall ``wall``) around its air
cavity, split into 12+ sectors by radial cuts at 60 deg * j +- sensor_arc_deg / 2 (module 0
also at 0, 90, 180, 270 deg, giving the vertices the rigid-motion supports use). Touching
modules are bridged by a ``patch_width`` wide rectangle (the fused magnet pair); the sleeve
is a band of thickness ``sleeve_thickness`` around the cluster's rounded convex hull (the
hull of the centres offset by ``r_out + gap``), bridged to the modules at the spring
model's sleeve points. One ``occ.fragment`` makes everything conforming; each piece is then
tagged from its position (see ``meshes.geometry`` for the tag table).

Meshes are cached as ``.msh`` files keyed by a hash of their ``MeshSpec``.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from spring_model.errors import InputError
from spring_model.layout import DIRECTIONS

from .geometry import (SLEEVE, SLEEVE_INNER, SLEEVE_OUTER, MeshSpec, arc_tag, base,
                       cavity_tag, contact_list, patch_tag, points_in_polygon, sector_tag,
                       OUTER)

CACHE_ENV = "FOAMSIM_MESH_CACHE"
_VERSION = 6   # bump when the builder changes what a spec produces


class MeshError(InputError):
    """gmsh could not build the requested mesh."""


_GMSH_READY = False


def ensure_gmsh():
    """gmsh 4.8 has no isInitialized(): initialise once per process."""
    global _GMSH_READY
    import gmsh
    if not _GMSH_READY:
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
        _GMSH_READY = True


def cache_dir() -> Path:
    d = os.environ.get(CACHE_ENV)
    return Path(d) if d else Path.home() / ".cache" / "foamsim" / "meshes"


def spec_hash(spec: MeshSpec) -> str:
    import gmsh
    key = {**spec.key(), "_v": _VERSION, "_gmsh": gmsh.__version__}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=list).encode()).hexdigest()[:16]


def convex_hull(c: np.ndarray) -> np.ndarray:
    """Convex hull vertices of points (CCW); collinear/point sets give their extreme points."""
    if len(c) >= 3:
        from scipy.spatial import ConvexHull, QhullError
        try:
            return c[ConvexHull(c).vertices]
        except QhullError:
            pass
    d = c - c.mean(axis=0)
    if len(c) == 1 or np.allclose(d, 0):
        return c[:1]
    axis = np.linalg.svd(d)[2][0]
    s = d @ axis
    return c[[int(np.argmin(s)), int(np.argmax(s))]]


def _dist_to_hull(p, hull, R):
    """Signed distance of points p (N,2) to the hull of centres offset by R (>0 outside)."""
    p = np.atleast_2d(p)
    n = len(hull)
    if n == 1:
        return np.linalg.norm(p - hull[0], axis=1) - R
    dmin = np.full(len(p), np.inf)
    for k in range(n if n > 2 else 1):
        a, b = hull[k], hull[(k + 1) % n]
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
        dmin = np.minimum(dmin, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    if n > 2:
        inside = points_in_polygon(p, hull)
        dmin = np.where(inside, -dmin, dmin)
    return dmin - R


def _rounded_region(occ, hull, R):
    """OCC surface of the hull polygon offset by R (Minkowski sum with a disk)."""
    parts = [(2, occ.addDisk(x, y, 0, R, R)) for x, y in hull]
    n = len(hull)
    for k in range(n if n > 2 else (1 if n == 2 else 0)):
        a, b = hull[k], hull[(k + 1) % n]
        L = float(np.linalg.norm(b - a))
        r = occ.addRectangle(0, -R, 0, L, 2 * R)
        occ.rotate([(2, r)], 0, 0, 0, 0, 0, 1, math.atan2(*(b - a)[::-1]))
        occ.translate([(2, r)], a[0], a[1], 0)
        parts.append((2, r))
    if n > 2:
        pts = [occ.addPoint(x, y, 0) for x, y in hull]
        lines = [occ.addLine(pts[k], pts[(k + 1) % n]) for k in range(n)]
        parts.append((2, occ.addPlaneSurface([occ.addCurveLoop(lines)])))
    if len(parts) == 1:
        return parts
    out, _ = occ.fuse(parts[:1], parts[1:])
    return out


def _rectangle(occ, start, direction, length, width):
    r = occ.addRectangle(0, -width / 2, 0, length, width)
    occ.rotate([(2, r)], 0, 0, 0, 0, 0, 1, math.atan2(direction[1], direction[0]))
    occ.translate([(2, r)], start[0], start[1], 0)
    return (2, r)


def _build_model(spec: MeshSpec):
    import gmsh
    occ = gmsh.model.occ
    c = spec.centres_mm()
    R, a, t = spec.r_out, spec.r_in, spec.wall
    half = math.radians(spec.sensor_arc_deg) / 2
    objects, owner = [], []          # owner: ("ring", i) | ("patch", k) | ("sleeve",) | None
    for i, (x, y) in enumerate(c):
        ring, _ = occ.cut([(2, occ.addDisk(x, y, 0, R, R))], [(2, occ.addDisk(x, y, 0, a, a))])
        objects += ring
        owner += [("ring", i)] * len(ring)
        angles = [math.pi / 3 * j + s * half for j in range(6) for s in (-1, 1)]
        if i == 0:
            angles += [0.0, math.pi / 2, math.pi, 1.5 * math.pi]
        for th in angles:
            d = np.array([math.cos(th), math.sin(th)])
            p0 = occ.addPoint(x + a * d[0], y + a * d[1], 0)
            p1 = occ.addPoint(x + R * d[0], y + R * d[1], 0)
            objects.append((1, occ.addLine(p0, p1)))
            owner.append(None)
    contacts = contact_list(spec)
    hull = convex_hull(c) if spec.has_sleeve() else None
    Rs = R + spec.gap
    patch_centres = []
    for k, (i, j, nb) in enumerate(contacts):
        owner.append(("patch", k))
        d = DIRECTIONS[j]
        p = c[i] + R * d
        if nb >= 0:
            length, mid = spec.gap, p + spec.gap / 2 * d
            objects.append(_rectangle(occ, p - t / 2 * d, d, spec.gap + t, spec.patch_width))
        else:
            # distance along d from the sensor point to the sleeve's inner surface
            lo, hi = 0.0, 4 * R
            for _ in range(60):
                m = (lo + hi) / 2
                lo, hi = (m, hi) if _dist_to_hull(p + m * d, hull, Rs)[0] < 0 else (lo, m)
            length = lo
            mid = p + length / 2 * d
            objects.append(_rectangle(occ, p - t / 2 * d, d,
                                      length + t / 2 + spec.sleeve_thickness / 2,
                                      spec.patch_width))
        patch_centres.append((i, j, mid, length))
    if spec.has_sleeve():
        outer = _rounded_region(occ, hull, Rs + spec.sleeve_thickness)
        inner = _rounded_region(occ, hull, Rs)
        band, _ = occ.cut(outer, inner)
        objects += band
        owner += [("sleeve",)] * len(band)
    occ.synchronize()
    _, pieces = occ.fragment(objects[:1], objects[1:])
    occ.synchronize()
    # Each output surface belongs to the first input of: ring, sleeve, patch.
    rank = {"ring": 0, "sleeve": 1, "patch": 2}
    origin = {}
    for own, outs in zip(owner, pieces):
        if own is None:
            continue
        for dim, tag in outs:
            if dim == 2 and (tag not in origin or rank[own[0]] < rank[origin[tag][0]]):
                origin[tag] = own
    return c, hull, Rs, patch_centres, origin


def _classify(spec: MeshSpec, c, hull, Rs, patch_centres, origin):
    """Physical groups from positions: surfaces by centre of mass, curves by a point on them."""
    import gmsh
    R, a = spec.r_out, spec.r_in
    half = math.radians(spec.sensor_arc_deg) / 2
    groups2, groups1 = {}, {}
    for _, s in gmsh.model.getEntities(2):
        x = np.array(gmsh.model.occ.getCenterOfMass(2, s)[:2])
        own = origin.get(s)
        if own is None:
            raise MeshError(f"mesh {spec.name}: a surface at {x.round(2)} is in no module, "
                            "patch or sleeve; expected none")
        if own[0] == "ring":
            i = own[1]
            th = math.atan2(*(x - c[i])[::-1]) % (2 * math.pi)
            j = int(round(th / (math.pi / 3))) % 6
            off = abs((th - j * math.pi / 3 + math.pi) % (2 * math.pi) - math.pi)
            tag = sector_tag(i, j) if off < half else base(i)
        elif own[0] == "sleeve":
            tag = SLEEVE
        else:
            i, j, _, _ = patch_centres[own[1]]
            tag = patch_tag(i, j)
        groups2.setdefault(tag, []).append(s)
    for _, cu in gmsh.model.getEntities(1):
        lo, hi = gmsh.model.getParametrizationBounds(1, cu)
        x = np.array(gmsh.model.getValue(1, cu, [(lo[0] + hi[0]) / 2])[:2])
        d = np.linalg.norm(c - x, axis=1)
        i = int(np.argmin(d))
        th = math.atan2(*(x - c[i])[::-1]) % (2 * math.pi)
        j = int(round(th / (math.pi / 3))) % 6
        off = abs((th - j * math.pi / 3 + math.pi) % (2 * math.pi) - math.pi)
        if abs(d[i] - a) < 1e-4 * R:
            groups1.setdefault(cavity_tag(i), []).append(cu)
        elif abs(d[i] - R) < 1e-4 * R:
            tag = arc_tag(i, j) if off < half else base(i) + OUTER
            groups1.setdefault(tag, []).append(cu)
        elif hull is not None:
            dh = _dist_to_hull(x, hull, Rs)[0]
            if abs(dh) < 1e-4 * R:
                groups1.setdefault(SLEEVE_INNER, []).append(cu)
            elif abs(dh - spec.sleeve_thickness) < 1e-4 * R:
                groups1.setdefault(SLEEVE_OUTER, []).append(cu)
    for tag, ents in sorted(groups2.items()):
        gmsh.model.addPhysicalGroup(2, ents, tag)
        gmsh.model.setPhysicalName(2, tag, _name(tag))
    for tag, ents in sorted(groups1.items()):
        gmsh.model.addPhysicalGroup(1, ents, tag)
        gmsh.model.setPhysicalName(1, tag, _name(tag))
    return groups2, groups1


def _name(tag: int) -> str:
    if tag == SLEEVE:
        return "sleeve"
    if tag == SLEEVE_INNER:
        return "sleeve_inner"
    if tag == SLEEVE_OUTER:
        return "sleeve_outer"
    i, k = tag // 1000 - 1, tag % 1000
    if k == 0:
        return f"module{i}_membrane"
    if 1 <= k <= 6:
        return f"module{i}_sector{k - 1}"
    if 10 <= k <= 15:
        return f"module{i}_patch{k - 10}"
    if k == 100:
        return f"module{i}_cavity"
    if k == 200:
        return f"module{i}_outer"
    return f"module{i}_arc{k - 201}"


def _set_sizes(spec: MeshSpec, patch_centres):
    import gmsh
    f = gmsh.model.mesh.field
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MeshSizeMax", spec.h)
    gmsh.option.setNumber("Mesh.Algorithm", 6)
    if not patch_centres:
        return
    fields = []
    for sleeve_bonds in (False, True):
        pts = []
        for i, j, m, length in patch_centres:   # points along each bridge's axis
            if (np.asarray(spec.neighbour)[i, j] < 0) != sleeve_bonds:
                continue
            n = max(1, int(math.ceil(length / (spec.patch_width / 2))))
            for s in np.linspace(-0.5, 0.5, n + 1) if n > 1 else [0.0]:
                q = m + s * length * DIRECTIONS[j]
                pts.append(gmsh.model.occ.addPoint(q[0], q[1], 0))
        if not pts:
            continue
        gmsh.model.occ.synchronize()
        dist = f.add("Distance")
        f.setNumbers(dist, "PointsList" if gmsh.__version__ >= "4.9" else "NodesList", pts)
        thr = f.add("Threshold")
        f.setNumber(thr, "InField", dist)
        if sleeve_bonds:   # sleeve bonds: milder refinement (they are long and many)
            f.setNumber(thr, "SizeMin", min(spec.h, 2 * spec.h_contact))
            f.setNumber(thr, "DistMin", 0.5 * spec.patch_width)
            f.setNumber(thr, "DistMax", spec.patch_width + 2 * spec.h)
        else:
            f.setNumber(thr, "SizeMin", spec.h_contact)
            f.setNumber(thr, "DistMin", 0.75 * spec.patch_width)
            f.setNumber(thr, "DistMax", 2 * spec.patch_width + 3 * spec.h)
        f.setNumber(thr, "SizeMax", spec.h)
        fields.append(thr)
    thr = fields[0]
    if len(fields) > 1:
        thr = f.add("Min")
        f.setNumbers(thr, "FieldsList", fields)
    f.setAsBackgroundMesh(thr)


def build_mesh(spec: MeshSpec, *, cache: bool = True, path: str | Path | None = None) -> Path:
    """Mesh ``spec`` with gmsh and write a .msh file (v4.1); returns its path.

    With ``cache`` the file is ``cache_dir()/<hash>.msh`` and reused when present. The file
    is written to a temporary name and renamed, so a failed build leaves nothing behind.
    Raises MeshError (an InputError) when gmsh fails.
    """
    import gmsh
    out = Path(path) if path is not None else cache_dir() / f"{spec_hash(spec)}.msh"
    if cache and path is None and out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    ensure_gmsh()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(f"foamsim_{spec_hash(spec)}")
    try:
        c, hull, Rs, patch_centres, origin = _build_model(spec)
        _classify(spec, c, hull, Rs, patch_centres, origin)
        _set_sizes(spec, patch_centres)
        gmsh.model.mesh.generate(2)
        if spec.order == 2:
            gmsh.model.mesh.setOrder(2)
        if not len(gmsh.model.mesh.getElementsByType(2 if spec.order == 1 else 9)[0]):
            raise MeshError(f"mesh {spec.name}: gmsh produced no triangles")
        fd, tmp = tempfile.mkstemp(suffix=".msh", dir=out.parent)
        os.close(fd)
        try:
            gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
            gmsh.write(tmp)
            os.replace(tmp, out)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except MeshError:
        raise
    except Exception as e:  # gmsh raises plain Exception
        raise MeshError(f"mesh {spec.name} (h = {spec.h} mm): gmsh failed: {e}") from None
    finally:
        gmsh.model.remove()
    return out


def mesh_layout(layout_spec: str, *, sleeve: bool = False, h: float = 1.0, r_out: float = 27.0,
                **kw) -> tuple[MeshSpec, Path]:
    """Convenience: ``single | hex7 | sheet:CxR | FILE`` -> (spec, path to .msh)."""
    from spring_model.layout import parse_layout
    from .geometry import spec_for_layout
    spec = spec_for_layout(parse_layout(layout_spec), sleeve=sleeve, r_out=r_out, h=h, **kw)
    return spec, build_mesh(spec)
