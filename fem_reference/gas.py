"""Level -> gas amount: the FROZEN mapping (do not recompute it from changed parameters).

A module's cavity holds a fixed amount of air (closed valve); isothermal ideal gas per unit
depth: (p + p_atm) A = G, with p the gauge pressure [MPa], A the cavity area [mm^2] and
G [N] the gas amount per unit depth. We write G = n(s) p_atm A0, where A0 is the module's
cavity area in the reference (level 0, unpressurised) mesh, so n(0) = 1 (air at
atmospheric pressure) and n is dimensionless.

n(s) was frozen on 2026-12-12 from ``fem_reference.axisym`` (the radial ODE of the ring) at
the default parameters (spring_model/default_params.toml: r_min 27 mm, r_max 50 mm,
k_m 1, k_i 3..6 N/mm, l0 27 mm), wall 2 mm and the default ``Material``: n(s) is the gas
that makes a free single module's outer radius equal to the spring model's free radius
r*(s) = (k_i r + k_m l0) / (k_i + k_m). Columns: level s, r*(s) [mm], gauge pressure [MPa],
n(s). Between table levels n is interpolated by PCHIP (monotone). ``freeze_table()``
reproduces the numbers; it is never called at run time.
"""
from __future__ import annotations

import numpy as np

from .material import P_ATM

# s, r*(s) [mm], p [MPa], n(s) [-]
TABLE = (
    (0.00, 27.0000, 0.000000, 1.0000000000),
    (0.05, 27.8729, 0.000534, 1.0814301649),
    (0.10, 28.7651, 0.001028, 1.1675089900),
    (0.15, 29.6747, 0.001486, 1.2582328875),
    (0.20, 30.6000, 0.001911, 1.3536036307),
    (0.25, 31.5395, 0.002307, 1.4536270561),
    (0.30, 32.4918, 0.002678, 1.5583120831),
    (0.35, 33.4559, 0.003026, 1.6676699693),
    (0.40, 34.4308, 0.003354, 1.7817137425),
    (0.45, 35.4154, 0.003663, 1.9004577660),
    (0.50, 36.4091, 0.003957, 2.0239174041),
    (0.55, 37.4111, 0.004237, 2.1521087654),
    (0.60, 38.4207, 0.004504, 2.2850485043),
    (0.65, 39.4374, 0.004760, 2.4227536682),
    (0.70, 40.4607, 0.005005, 2.5652415790),
    (0.75, 41.4900, 0.005242, 2.7125297421),
    (0.80, 42.5250, 0.005470, 2.8646357765),
    (0.85, 43.5653, 0.005691, 3.0215773609),
    (0.90, 44.6104, 0.005905, 3.1833721920),
    (0.95, 45.6602, 0.006113, 3.3500379545),
    (1.00, 46.7143, 0.006315, 3.5215922969),
)
_T = np.array(TABLE)


def gas_amount(level) -> np.ndarray:
    """n(s): gas per unit depth in units of p_atm * A0 [-] (frozen table, PCHIP)."""
    from scipy.interpolate import PchipInterpolator
    s = np.asarray(level, dtype=float)
    return PchipInterpolator(_T[:, 0], _T[:, 3])(s)


def gauge_pressure(n, area, area0):
    """Isothermal gas law: p = n p_atm A0 / A - p_atm [MPa]."""
    return n * P_ATM * area0 / area - P_ATM


def freeze_table(levels=None, wall: float = 2.0):
    """Recompute the table rows (s, r*, p, n) at the default parameters, at ``levels``
    (default 0, 0.05, ..., 1), for review, not run time."""
    levels = np.linspace(0, 1, 21) if levels is None else levels
    from spring_model.params import free_radius, load_params
    from .axisym import inflate_to_radius
    m = load_params(None).module
    a, b = m.r_min - wall, m.r_min
    rows = []
    for s in levels:
        rs = float(free_radius(s, m))
        p, ra = inflate_to_radius(a, b, rs)
        rows.append((float(s), rs, p, (p + P_ATM) * ra ** 2 / (P_ATM * a ** 2)))
    return rows
