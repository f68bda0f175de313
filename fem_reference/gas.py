"""Level -> gas amount, derived from the hardware radius (the radius is the fact, the gas
follows).

A module's cavity holds a fixed amount of air (closed valve); isothermal ideal gas per unit
depth: (p + p_atm) A = G, with p the gauge pressure [MPa], A the cavity area [mm^2] and
G [N] the gas amount per unit depth. We write G = n(s) p_atm A0, where A0 is the module's
cavity area in the reference (level 0, unpressurised) mesh, so n(0) = 1 (air at
atmospheric pressure) and n is dimensionless.

n(s) is the gas that makes a free single module's outer radius equal to the hardware's
r(s) = r_min + s (r_max - r_min) (``hardware.hardware_radius``: 54 -> 100 mm diameter, paper
Sec. III), from the plane-strain ring ODE (``axisym``) of the FEM's own material and wall, on
the levels 0, 0.05, ..., 1 and PCHIP (monotone) between. It is re-derived (and cached) for
every (material, wall, r_out) it is asked for, so a changed FEM input changes the gas, never
the radius. No spring-model quantity enters.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from .hardware import R_MAX, R_MIN
from .material import P_ATM, Material

LEVELS = tuple(round(0.05 * i, 2) for i in range(21))
WALL = 2.0        # [mm], meshes.geometry.MeshSpec.wall default


@lru_cache(maxsize=32)
def gas_table(material: Material, wall: float = WALL, r_out: float = R_MIN,
              r_max: float = R_MAX) -> tuple:
    """Rows (s, r(s) [mm], gauge pressure [MPa], n(s) [-]) on LEVELS: the ring of outer radius
    r_out, wall ``wall`` and ``material`` inflated until its outer radius is r(s)."""
    from .axisym import inflate_to_radius
    from .hardware import hardware_radius
    a = r_out - wall
    rows = [(0.0, float(r_out), 0.0, 1.0)]
    for s in LEVELS[1:]:
        rs = float(hardware_radius(s, r_out, r_max))
        with np.errstate(invalid="ignore"):       # trial states of the collocation solver
            p, ra = inflate_to_radius(a, r_out, rs, material)
        rows.append((float(s), rs, p, (p + P_ATM) * ra ** 2 / (P_ATM * a ** 2)))
    return tuple(rows)


def gas_amount(level, material: Material | None = None, wall: float = WALL,
               r_out: float = R_MIN) -> np.ndarray:
    """n(s): gas per unit depth in units of p_atm * A0 [-] (PCHIP through ``gas_table``)."""
    from scipy.interpolate import PchipInterpolator
    t = np.array(gas_table(Material() if material is None else material, float(wall),
                           float(r_out)))
    return PchipInterpolator(t[:, 0], t[:, 3])(np.asarray(level, dtype=float))
