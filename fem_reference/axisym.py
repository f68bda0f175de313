"""Axisymmetric plane-strain inflation of one ring (radial ODE), used to freeze the gas table.

Deformation r(R) on a <= R <= b; stretches lr = r', lt = r / R; equilibrium in the
reference configuration d(R P_r)/dR = P_t, with P_r(b) = 0 and Cauchy sigma_rr(a) = -p,
i.e. P_r(a) = -p r(a) / a. Solved with scipy's collocation BVP solver with p as an unknown
parameter and the outer radius r(b) prescribed.
"""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_bvp

from .material import Material


def _dP(lr, lt, m):
    """Partial derivatives of P_r: (dP_r/dlr, dP_r/dlt)."""
    J = lr * lt
    d11 = m.mu * (1 + 1 / lr ** 2) + m.lam * (1 - np.log(J)) / lr ** 2
    d12 = m.lam / (lr * lt)
    return d11, d12


def inflate_to_radius(a: float, b: float, r_b: float, m: Material | None = None):
    """Gauge pressure p [MPa] and inner radius r(a) [mm] of the ring with outer radius r_b
    (``m``: default ``Material()``)."""
    from .material import nominal_stresses
    m = Material() if m is None else m
    R = np.linspace(a, b, 41)

    def rhs(R, y, p):
        r, rp = y
        lr, lt = rp, r / R
        Pr, Pt = nominal_stresses(lr, lt, m)
        d11, d12 = _dP(lr, lt, m)
        dlt = (rp - r / R) / R
        rpp = (Pt - Pr - R * d12 * dlt) / (R * d11)
        return np.vstack([rp, rpp])

    def bc(ya, yb, p):
        Pra, _ = nominal_stresses(ya[1], ya[0] / a, m)
        Prb, _ = nominal_stresses(yb[1], yb[0] / b, m)
        return np.array([Pra + p[0] * ya[0] / a, Prb, yb[0] - r_b])

    s = r_b / b
    y0 = np.vstack([s * R, np.full_like(R, s)])
    sol = solve_bvp(rhs, bc, R, y0, p=[1e-3], tol=1e-10, max_nodes=20000)
    if not sol.success:
        raise RuntimeError(f"axisymmetric ring solve failed for r_b = {r_b}: {sol.message}")
    return float(sol.p[0]), float(sol.sol(a)[0])
