"""Geometry of a meshed collective and its tag numbering (no gmsh needed here).

Units: mm. The reference (undeformed) state of every module is the deflated ring of outer
radius ``r_out`` (= ``params.module.r_min``, level 0) and wall thickness ``wall``.

Packing. Module centres are the spring model's lattice centres times the spacing
``2 r_out + gap``: neighbouring membranes stand ``gap`` apart at their shared sensor point
and are joined there by a fused contact patch (the magnet pair), a ``patch_width`` wide
bridge across the gap. The gap avoids the zero-angle cusps two tangent circles would give
the mesher; its default (1 mm) is of the order of the magnet-pair thickness.

Tag numbering (cells and facets share the scheme; ``base(i) = 1000 (i + 1)``):

============================  ==================  ===========================================
entity                        tag                 note
============================  ==================  ===========================================
membrane of module i          base(i) + 0         wall outside the sensor sectors
sensor sector j of module i   base(i) + 1 + j     wall under sensor arc j (j = 0..5)
contact patch at (i, j)       base(i) + 10 + j    i = lower module id (or the module bonded
                                                  to the sleeve); j = its sensor index
cavity boundary of module i   base(i) + 100       facets
outer boundary of module i    base(i) + 200       facets outside the sensor arcs
sensor arc j of module i      base(i) + 201 + j   facets; arc of angle ``sensor_arc_deg``
                                                  centred on 60 deg * j (length
                                                  r_out * angle, 11.3 mm at default)
sleeve                        SLEEVE = 1          cells
sleeve inner / outer surface  2 / 3               facets (SLEEVE_INNER, SLEEVE_OUTER)
============================  ==================  ===========================================

A module's membrane is ``base(i) + 0..6``; its whole outer boundary ``base(i) + 200..206``.
Sensor arcs and sectors are wider than the patch so that sensor values do not sit on the
patch's corner singularities.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spring_model.errors import InputError
from spring_model.layout import DIRECTIONS, Layout

SLEEVE = 1
SLEEVE_INNER, SLEEVE_OUTER = 2, 3
MEMBRANE, SECTOR0, PATCH0, CAVITY, OUTER, ARC0 = 0, 1, 10, 100, 200, 201


def base(i: int) -> int:
    return 1000 * (int(i) + 1)


def sector_tag(i, j):
    return base(i) + SECTOR0 + int(j)


def patch_tag(i, j):
    return base(i) + PATCH0 + int(j)


def cavity_tag(i):
    return base(i) + CAVITY


def arc_tag(i, j):
    return base(i) + ARC0 + int(j)


def module_of_tag(tag):
    """Module id of a tag (-1 for the sleeve)."""
    return np.asarray(tag) // 1000 - 1


@dataclass(frozen=True)
class MeshSpec:
    """Everything a mesh depends on (the cache key). Lengths [mm], angles [deg].

    centres : (M, 2) lattice units (spring-model convention)
    neighbour : (M, 6) int, module touching sensor j or -1
    on_sleeve : (M, 6) bool, sensor points bonded to the sleeve (all False: no sleeve)
    """
    name: str
    centres: tuple
    neighbour: tuple
    on_sleeve: tuple
    r_out: float = 27.0          # outer radius at level 0 [mm] (params.module.r_min)
    wall: float = 2.0            # membrane wall thickness [mm] [ours]
    gap: float = 1.0             # membrane-to-membrane gap at a contact [mm] [ours]
    patch_width: float = 4.0     # contact patch (magnet pair) width [mm] [ours]
    sensor_arc_deg: float = 24.0  # sensor arc angle [deg] [ours]
    h: float = 1.0               # mesh size [mm]
    h_contact: float = 0.35      # mesh size at contact patches [mm]
    sleeve_thickness: float = 1.0  # [mm] [ours]
    order: int = 1               # geometry order of the gmsh mesh

    def __post_init__(self):
        for k in ("r_out", "wall", "gap", "patch_width", "sensor_arc_deg", "h", "h_contact",
                  "sleeve_thickness"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"mesh {k} = {v!r}: expected a positive number")
        if self.wall >= self.r_out:
            raise InputError(f"mesh wall = {self.wall}: expected < r_out = {self.r_out} mm")
        arc_len = math.radians(self.sensor_arc_deg) * self.r_out
        if arc_len <= self.patch_width * 1.5:
            raise InputError(f"mesh sensor_arc_deg = {self.sensor_arc_deg}: arc {arc_len:.3g} mm "
                             f"must be wider than 1.5 x patch_width = {1.5 * self.patch_width} mm")
        if self.sensor_arc_deg >= 50:
            raise InputError(f"mesh sensor_arc_deg = {self.sensor_arc_deg}: expected < 50 deg")
        if self.h > self.wall:
            raise InputError(f"mesh size h = {self.h}: expected <= wall thickness {self.wall} mm")
        if self.order not in (1, 2):
            raise InputError(f"mesh order = {self.order}: expected 1 or 2")

    @property
    def n_modules(self) -> int:
        return len(self.centres)

    @property
    def spacing(self) -> float:
        """Centre-to-centre distance of touching modules [mm]."""
        return 2 * self.r_out + self.gap

    @property
    def r_in(self) -> float:
        return self.r_out - self.wall

    def centres_mm(self) -> np.ndarray:
        return np.asarray(self.centres, dtype=float) * self.spacing

    def has_sleeve(self) -> bool:
        return bool(np.asarray(self.on_sleeve).any())

    def key(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def with_h(self, h: float, h_contact: float | None = None) -> "MeshSpec":
        import dataclasses
        hc = h_contact if h_contact is not None else self.h_contact * h / self.h
        return dataclasses.replace(self, h=float(h), h_contact=float(hc))


def spec_for_layout(layout: Layout, *, sleeve: bool = False, r_out: float = 27.0,
                    h: float = 1.0, **kw) -> MeshSpec:
    """MeshSpec of a spring-model layout; the sleeve bonds where the spring model's sleeve
    springs attach (``build_network(...).on_sleeve``). ``h_contact`` defaults to 0.35 h."""
    from spring_model.network import build_network
    if sleeve:
        if layout.n_modules < 2:
            raise InputError(f"sleeve with layout {layout.name}: expected at least 2 modules")
        gap = kw.get("gap", 1.0)
        on = build_network(layout, sleeve=True, sleeve_radius=r_out + gap / 2).on_sleeve
    else:
        on = np.zeros((layout.n_modules, 6), dtype=bool)
    kw.setdefault("h_contact", 0.35 * h)
    return MeshSpec(name=layout.name,
                    centres=tuple(map(tuple, np.round(np.asarray(layout.centres, float), 12))),
                    neighbour=tuple(map(tuple, np.asarray(layout.neighbour).tolist())),
                    on_sleeve=tuple(map(tuple, np.asarray(on).tolist())),
                    r_out=float(r_out), h=float(h), **kw)


def contact_list(spec: MeshSpec):
    """Contacts as (i, j, nb): module i < nb touch at i's sensor j; nb = -1 for sleeve bonds."""
    nb = np.asarray(spec.neighbour)
    on = np.asarray(spec.on_sleeve)
    out = []
    for i in range(spec.n_modules):
        for j in range(6):
            if nb[i, j] > i:
                out.append((i, j, int(nb[i, j])))
            elif on[i, j] and nb[i, j] < 0:
                out.append((i, j, -1))
    return out


def sensor_points_mm(spec: MeshSpec) -> np.ndarray:
    """(M, 6, 2) reference positions of the sensor points (outer surface) [mm]."""
    return spec.centres_mm()[:, None, :] + spec.r_out * DIRECTIONS[None, :, :]


def points_in_polygon(pts, poly) -> np.ndarray:
    """(N,) bool: points (N, 2) strictly inside the closed polygon (K, 2) (even-odd rule)."""
    p = np.atleast_2d(np.asarray(pts, dtype=float))
    a = np.asarray(poly, dtype=float)
    b = np.roll(a, -1, axis=0)
    x, y = p[:, 0:1], p[:, 1:2]
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(crosses & (x < xint), axis=1) % 2) == 1
