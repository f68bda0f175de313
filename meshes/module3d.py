"""Structured mesh of one eighth of a module's membrane in 3D (no gmsh needed).

Units: mm. The membrane in its reference state (level 0, unpressurised) is a tube of outer
radius ``r_out`` (= r_min, 27 mm) and wall ``wall`` (2 mm) whose free length between the two
clamped rims is ``2 * half_height``. One eighth is meshed (symmetry planes x = 0, y = 0 and
the mid-height plane z = 0): the parameter box

    (rho, theta, zeta) in [r_out - wall, r_out] x [0, pi/2] x [0, half_height]

split into ``n_r x n_theta x n_z`` hexahedra of 6 tetrahedra each, mapped by
x = rho cos(theta), y = rho sin(theta), z = zeta. Straight-edged (affine) tetrahedra: the
curved surfaces are chords, sagitta r (1 - cos(dtheta / 2)) (0.03 mm at r = 27 mm,
n_theta = 16). ``n_r`` tetrahedron layers (>= 2 for the brief) through the wall.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spring_model.errors import InputError


@dataclass(frozen=True)
class TubeMesh:
    """Resolution of the eighth-tube mesh: layers through the wall, around 90 deg, along z."""
    n_r: int = 2
    n_theta: int = 16
    n_z: int = 12

    def check(self):
        for name in ("n_r", "n_theta", "n_z"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise InputError(f"TubeMesh.{name} = {v!r}: expected an integer >= 1")
        return self


def parameter_box(r_out: float, wall: float, half_height: float):
    """Corners (lo, hi) of the (rho, theta, zeta) box [mm, rad, mm]."""
    if not (0 < wall < r_out):
        raise InputError(f"wall = {wall} mm: expected 0 < wall < r_out = {r_out} mm")
    if not half_height > 0:
        raise InputError(f"half_height = {half_height} mm: expected > 0")
    return (np.array([r_out - wall, 0.0, 0.0]), np.array([r_out, 0.5 * np.pi, half_height]))


def map_to_tube(X: np.ndarray) -> np.ndarray:
    """(N, 3) parameter coordinates (rho, theta, zeta) -> (N, 3) Cartesian [mm]."""
    X = np.asarray(X, dtype=float)
    rho, th = X[:, 0], X[:, 1]
    out = np.empty_like(X)
    out[:, 0] = rho * np.cos(th)
    out[:, 1] = rho * np.sin(th)
    out[:, 2] = X[:, 2]
    # exact zeros on the symmetry planes (cos(pi/2) = 6e-17)
    out[np.isclose(th, 0.5 * np.pi, atol=1e-12), 0] = 0.0
    out[np.isclose(th, 0.0, atol=1e-12), 1] = 0.0
    return out


def chord_volume(r: float, n_theta: int, half_height: float) -> float:
    """Volume [mm^3] inside the chord polygon of radius r over 90 deg (n_theta chords),
    height half_height: the exact cavity volume of the undeformed meshed eighth."""
    dth = 0.5 * np.pi / n_theta
    return 0.5 * r * r * np.sin(dth) * n_theta * half_height
