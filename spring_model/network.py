"""The spring network of a Foambot collective (paper Sec. IV), as one frozen record.

Per module: a centre node and 6 perimeter (sensor) nodes; internal springs centre -> sensor j
and membrane springs sensor j -> sensor j+1 (CCW). Touching modules share the perimeter node
at their contact ("shared") or keep their own, joined by a zero-length magnet spring ("link").
Optional springs: a compliant sleeve through the outer sensor nodes on the collective's convex
hull, and strain-limiting boundary springs on the outer membrane edges (switched by the
solver's active set). Stiffness and rest lengths that follow the levels are computed by
``physics.spring_constants``; only level-independent rest lengths are stored here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from .errors import InputError
from .layout import DIRECTIONS, Layout

INTERNAL, MEMBRANE, LINK, SLEEVE, BOUNDARY = range(5)
KIND_NAMES = ("internal", "membrane", "link", "sleeve", "boundary")


@dataclass(frozen=True)
class Network:
    """Topology of the spring network. Arrays are read-only.

    layout : Layout
    n_nodes : int
    springs : (S, 2) int, node indices (a, b)
    kind : (S,) int8, INTERNAL | MEMBRANE | LINK | SLEEVE | BOUNDARY
    rest_fixed : (S,) float, rest length [mm] of link and sleeve springs, NaN otherwise
    centre : (M,) int, centre node of each module
    perimeter : (M, 6) int, node of sensor j
    internal : (M, 6) int, spring centre -> sensor j
    membrane : (M, 6) int, spring sensor j -> sensor j+1
    neighbour : (M, 6) int, module attached at sensor j, -1 if none
    link : (M, 6) int, link spring at sensor j, -1 if none (link mode)
    on_sleeve : (M, 6) bool, sensor j is attached to the sleeve
    outer_edges : (B,) int, membrane springs along the outer perimeter, in CCW order
    boundary : (B,) int, the boundary springs on those edges (same order)
    """
    layout: Layout
    attachment: str
    n_nodes: int
    springs: np.ndarray
    kind: np.ndarray
    rest_fixed: np.ndarray
    centre: np.ndarray
    perimeter: np.ndarray
    internal: np.ndarray
    membrane: np.ndarray
    neighbour: np.ndarray
    link: np.ndarray
    on_sleeve: np.ndarray
    outer_edges: np.ndarray
    boundary: np.ndarray

    @property
    def n_modules(self) -> int:
        return len(self.centre)

    @property
    def n_springs(self) -> int:
        return len(self.springs)

    @property
    def has_sleeve(self) -> bool:
        return bool(self.on_sleeve.any())

    @property
    def anchor(self) -> int:
        """Node held fixed: module 0's centre."""
        return int(self.centre[0])

    @property
    def anchor_edge_node(self) -> int:
        """Module 0's sensor 0: the edge anchor -> it is held at 0 deg."""
        return int(self.perimeter[0, 0])


def _shared_perimeter_ids(layout: Layout) -> np.ndarray:
    """(M, 6) ids of contact points: touching modules get the same id; 0-based, compact."""
    m = layout.n_modules
    ids = np.arange(6 * m).reshape(m, 6)
    nb = layout.neighbour
    a, j = np.nonzero((nb >= 0) & (nb < np.arange(m)[:, None]))
    ids[a, j] = ids[nb[a, j], (j + 3) % 6]
    _, compact = np.unique(ids, return_inverse=True)
    return compact.reshape(m, 6)


def lattice_positions(network: Network, radius) -> np.ndarray:
    """(N, 2) node positions [mm] of the undeformed lattice with module radius ``radius``."""
    R = float(radius)
    c = network.layout.centres * 2 * R
    x = np.empty((network.n_nodes, 2))
    x[network.centre] = c
    x[network.perimeter] = c[:, None, :] + R * DIRECTIONS[None, :, :]
    return x


def _outer_loop(layout: Layout, pid: np.ndarray):
    """Outer boundary of the union of hexagons: list of (module, edge j) in CCW order."""
    nb = layout.neighbour
    free = ~((nb >= 0) & (np.roll(nb, -1, axis=1) >= 0))   # edge j not on a 3-module interstice
    mods, js = np.nonzero(free)
    pos = layout.centres[:, None, :] + 0.5 * DIRECTIONS[None]          # lattice units
    start_node = pid[mods, js]
    end_node = pid[mods, (js + 1) % 6]
    out = {}
    for e, a in enumerate(start_node):
        out.setdefault(int(a), []).append(e)
    pa = pos[mods, js]
    # Start at the lowest, then leftmost, boundary node: it lies on the convex hull.
    order = np.lexsort((pa[:, 0], np.round(pa[:, 1], 9)))
    first = int(order[0])
    loop, e = [], first
    for _ in range(len(mods) + 1):
        loop.append(e)
        b = int(end_node[e])
        d_in = pos[mods[e], (js[e] + 1) % 6] - pos[mods[e], js[e]]
        best, best_turn = None, None
        for f in out[b]:
            d_out = pos[mods[f], (js[f] + 1) % 6] - pos[mods[f], js[f]]
            turn = math.atan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out)
            if best_turn is None or turn < best_turn:
                best, best_turn = f, turn
        e = best
        if e == first:
            break
    else:  # pragma: no cover - a closed planar loop always returns
        raise RuntimeError("outer boundary loop did not close")
    return [(int(mods[e]), int(js[e])) for e in loop], pos


def _sleeve_selection(layout: Layout, pid, lm, lj, pos) -> np.ndarray:
    """Indices into the outer loop of the sleeve nodes: loop nodes that belong to one module
    and lie on the convex hull of the collective (where a taut fabric sleeve touches)."""
    shared_count = np.bincount(pid.ravel(), minlength=pid.max() + 1)
    p = pos[lm, lj]
    cand = shared_count[pid[lm, lj]] == 1
    if len(np.unique(np.round(p, 9), axis=0)) >= 3:
        hull = ConvexHull(p)
        on_hull = (p @ hull.equations[:, :2].T + hull.equations[:, 2]).max(axis=1) > -1e-9
    else:
        on_hull = np.ones(len(p), dtype=bool)
    sel = np.flatnonzero(cand & on_hull)
    if len(sel) < 3:
        raise InputError(f"sleeve: layout {layout.name} has {len(sel)} outer sensor nodes on "
                         "its hull; expected at least 3")
    return sel


def build_network(layout: Layout, *, sleeve: bool = False, attachment: str = "shared",
                  sleeve_radius: float = 0.0, sleeve_rest_perimeter: float = 0.0) -> Network:
    """Assemble the network of ``layout``.

    With ``sleeve``, the sleeve springs' rest lengths are the segment lengths of the lattice
    with module radius ``sleeve_radius`` [mm] (the initial state), scaled so that they sum to
    ``sleeve_rest_perimeter`` [mm] when that is > 0.
    """
    if attachment not in ("shared", "link"):
        raise InputError(f"attachment {attachment!r}: expected shared or link")
    m = layout.n_modules
    pid = _shared_perimeter_ids(layout)
    if attachment == "shared":
        perimeter = m + pid
        n_nodes = m + int(pid.max()) + 1
    else:
        perimeter = m + np.arange(6 * m).reshape(m, 6)
        n_nodes = 7 * m
    centre = np.arange(m)
    springs = [np.column_stack([np.repeat(centre, 6), perimeter.ravel()]),
               np.column_stack([perimeter.ravel(), np.roll(perimeter, -1, axis=1).ravel()])]
    kinds = [np.full(6 * m, INTERNAL), np.full(6 * m, MEMBRANE)]
    rest = [np.full(6 * m, np.nan), np.full(6 * m, np.nan)]
    internal = np.arange(6 * m).reshape(m, 6)
    membrane = 6 * m + internal
    n = 12 * m
    link = -np.ones((m, 6), dtype=np.int64)
    nb = layout.neighbour
    if attachment == "link":
        a, j = np.nonzero((nb >= 0) & (nb > np.arange(m)[:, None]))
        b, jb = nb[a, j], (j + 3) % 6
        springs.append(np.column_stack([perimeter[a, j], perimeter[b, jb]]))
        kinds.append(np.full(len(a), LINK))
        rest.append(np.zeros(len(a)))
        link[a, j] = link[b, jb] = n + np.arange(len(a))
        n += len(a)

    loop, pos = _outer_loop(layout, pid)
    lm = np.array([e[0] for e in loop])
    lj = np.array([e[1] for e in loop])
    outer_edges = membrane[lm, lj]

    on_sleeve = np.zeros((m, 6), dtype=bool)
    if sleeve:
        if not sleeve_radius > 0:
            raise InputError(f"sleeve_radius = {sleeve_radius}: expected > 0 mm")
        sel = _sleeve_selection(layout, pid, lm, lj, pos)
        sm, sj = lm[sel], lj[sel]
        on_sleeve[sm, sj] = True
        nodes = perimeter[sm, sj]
        p = pos[sm, sj] * 2 * sleeve_radius
        seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
        if sleeve_rest_perimeter > 0:
            seg = seg * (sleeve_rest_perimeter / seg.sum())
        springs.append(np.column_stack([nodes, np.roll(nodes, -1)]))
        kinds.append(np.full(len(nodes), SLEEVE))
        rest.append(seg)
        n += len(nodes)

    springs.append(np.column_stack([perimeter[lm, lj], perimeter[lm, (lj + 1) % 6]]))
    kinds.append(np.full(len(lm), BOUNDARY))
    rest.append(np.full(len(lm), np.nan))
    boundary = n + np.arange(len(lm))

    arrays = dict(springs=np.concatenate(springs).astype(np.int64),
                  kind=np.concatenate(kinds).astype(np.int8),
                  rest_fixed=np.concatenate(rest), centre=centre, perimeter=perimeter,
                  internal=internal, membrane=membrane, neighbour=nb.copy(), link=link,
                  on_sleeve=on_sleeve, outer_edges=outer_edges, boundary=boundary)
    for a in arrays.values():
        a.setflags(write=False)
    return Network(layout=layout, attachment=attachment, n_nodes=n_nodes, **arrays)


def network_for(layout: Layout, params, initial_levels, sleeve: bool = False) -> Network:
    """The network of ``layout`` with the parameter file's attachment mode; with ``sleeve``,
    the sleeve is at rest on the lattice at the mean free radius of ``initial_levels`` (or
    scaled to ``[sleeve] rest_perimeter`` when that is > 0)."""
    from .params import free_radius
    r0 = float(np.mean(free_radius(np.asarray(initial_levels, dtype=float), params.module)))
    return build_network(layout, sleeve=sleeve, attachment=params.attachment.mode,
                         sleeve_radius=r0, sleeve_rest_perimeter=params.sleeve.rest_perimeter)
