"""Gauges of the equilibrium problem: the energy is invariant under rigid motions, so a
solve fixes three dofs.

Public gauge (every result): the anchor node (module 0's centre) fixed and the anchor edge
(module 0's centre to its sensor 0) at 0 deg.

Internal gauge (every Newton backend): the anchor pinned and the *far* node (the node
farthest from it on the lattice) held on the anchor's x axis. Locking rotation with the
short anchor edge would make the rotation about the anchor a spurious near-null mode of the
reduced Hessian (eigenvalue ~ k r^2 / (N L^2)); the long chord removes it. Answers are
rotated into the public gauge exactly (energy unchanged).
"""
from __future__ import annotations

import math

import numpy as np

from .network import Network, lattice_positions


def rotate_to_axis(x: np.ndarray, a: int, s: int, with_rotation: bool = False):
    """x (N, 2) rotated about node a so that node s lies on a's +x axis (y[s, 1] = y[a, 1]
    exactly); with ``with_rotation`` also the 2 x 2 rotation."""
    d = x[s] - x[a]
    th = math.atan2(d[1], d[0])
    if th == 0.0:
        return (x.copy(), np.eye(2)) if with_rotation else x.copy()
    c, si = math.cos(-th), math.sin(-th)
    rot = np.array([[c, -si], [si, c]])
    xa, ya = float(x[a, 0]), float(x[a, 1])
    dx, dy = x[:, 0] - xa, x[:, 1] - ya
    y = np.empty_like(x, dtype=float)
    y[:, 0] = c * dx - si * dy + xa
    y[:, 1] = si * dx + c * dy + ya
    y[s, 1] = y[a, 1]  # exact, not to round-off
    return (y, rot) if with_rotation else y


def apply_gauge(x: np.ndarray, network: Network) -> np.ndarray:
    """x in the public gauge: rotated about the anchor so that the anchor edge points along
    +x (energy unchanged)."""
    return rotate_to_axis(x, network.anchor, network.anchor_edge_node)


def far_node(network: Network) -> int:
    """The internal gauge's far node: the node farthest from the anchor on the lattice."""
    ref = lattice_positions(network, 1.0)
    return int(np.argmax(np.linalg.norm(ref - ref[network.anchor], axis=1)))


def internal_fixed_dofs(network: Network, far: int) -> np.ndarray:
    """The three dofs the internal gauge holds: the anchor's x and y, the far node's y."""
    a = network.anchor
    return np.array([2 * a, 2 * a + 1, 2 * far + 1])


def to_internal(x: np.ndarray, network: Network, far: int) -> np.ndarray:
    """x rotated about the anchor so that the chord anchor -> far node lies along +x."""
    return rotate_to_axis(x, network.anchor, far)


def rigid_motions(ref: np.ndarray, anchor: int) -> np.ndarray:
    """(2 N, 3): x and y translation and the rotation about the anchor at positions ref,
    over all dofs (algebraic multigrid's near null space, once restricted to the unknowns)."""
    rel = ref - ref[anchor]
    rigid = np.zeros((2 * len(ref), 3))
    rigid[0::2, 0] = rigid[1::2, 1] = 1.0
    rigid[0::2, 2], rigid[1::2, 2] = -rel[:, 1], rel[:, 0]
    return rigid


def public_gauge_solve(minimise, network: Network, x, far: int, gtol: float, public_g):
    """Minimise in the internal gauge and return the answer in the public one. The held
    dof carries a reaction ~ the sum of the residual torques, so the tolerance starts at
    gtol / 2 and tightens 100x until the public gauge's gradient meets gtol too (or it is
    below 1e-14). ``minimise(xi, tol)`` -> (xi, E, iterations, extra, history);
    ``public_g(x, rot, extra)`` -> the gradient over the public gauge's free dofs at the
    rotated answer x. Returns (x, E, iterations, g, history)."""
    a, s = network.anchor, network.anchor_edge_node
    tol, iters, xi = 0.5 * gtol, 0, rotate_to_axis(x, a, far)
    while True:
        xi, E, it, extra, hist = minimise(xi, tol)
        iters += it
        x, rot = rotate_to_axis(xi, a, s, with_rotation=True)
        g = public_g(x, rot, extra)
        if np.abs(g).max() <= gtol or tol < 1e-14:
            return x, E, iters, g, hist
        tol *= 0.01
