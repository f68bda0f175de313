"""Virtual load-cell experiments of paper Fig. 2e in the spring model.

Module: one free module between a fixed wall (below) and a load-cell plate (above), both
frictionless and flat, touching the two perimeter nodes of the hexagon's bottom edge
(sensors 4, 5) and top edge (sensors 1, 2). The plate is lowered by delta in steps; each
step is an energy minimum with those nodes' y held (x free) and the centre's x held (the
only rigid motion the plates leave). The plate force F = dE/dy summed over the plate nodes
[N]; the module's spring constant k(s) is the least-squares slope of F against delta.
Membrane: a membrane spring pulled from its rest length: k_m by construction (reported so
that the spring and FEM sides print the same table).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from . import physics
from .errors import ConvergenceError, InputError
from .layout import single
from .network import build_network, lattice_positions
from .params import Params, free_radius

PLATE, WALL = (1, 2), (4, 5)


def module_force_curve(level: float, params: Params, max_compression: float = 4.0,
                       n_steps: int = 8):
    """(delta (n+1,), force (n+1,)) for the plate lowered by 0..max_compression [mm]."""
    net = build_network(single())
    R = float(free_radius(level, params.module))
    x0 = lattice_positions(net, R)
    sc = physics.spring_constants(net, [level], params)
    held = np.zeros(2 * net.n_nodes, dtype=bool)
    per = net.perimeter[0]
    for j in PLATE + WALL:
        held[2 * per[j] + 1] = True
    held[2 * net.centre[0]] = True
    free = np.flatnonzero(~held)
    pat = physics.hessian_pattern(net, free, modules=sc.has_module_term)
    deltas = np.linspace(0.0, max_compression, n_steps + 1)
    forces = []
    x = x0.copy()
    for d in deltas:
        for j in PLATE:
            x[per[j], 1] = x0[per[j], 1] - d

        def fun(z, x=x):
            y = x.reshape(-1).copy()
            y[free] = z
            E, g, H, _, _ = physics.evaluate(y.reshape(-1, 2), net, sc, pat)
            return E, g

        def hess(z, x=x):
            y = x.reshape(-1).copy()
            y[free] = z
            return physics.evaluate(y.reshape(-1, 2), net, sc, pat)[2].toarray()

        res = minimize(fun, x.reshape(-1)[free], jac=True, hess=hess, method="trust-exact",
                       options={"gtol": params.solver.gtol})
        if not res.success:
            raise ConvergenceError(f"load cell at level {level}, compression {d} mm: {res.message}")
        y = x.reshape(-1).copy()
        y[free] = res.x
        x = y.reshape(-1, 2)
        g = physics.gradient(x, net, sc)
        forces.append(float(-sum(g[per[j], 1] for j in PLATE)))   # plate pushes down: F > 0
    return deltas, np.array(forces)


def loadcell_spring(levels, params: Params, max_compression: float = 4.0, n_steps: int = 8):
    s = np.asarray(levels, dtype=float).ravel()
    if not len(s) or np.any(~np.isfinite(s) | (s < 0) | (s > 1)):
        raise InputError(f"levels {s.tolist()}: expected levels in [0, 1]")
    if not 0 < max_compression < params.module.r_min:
        raise InputError(f"max_compression = {max_compression}: expected 0 < delta < r_min")
    curves = [module_force_curve(v, params, max_compression, n_steps) for v in s]
    k = [float(np.polyfit(d, f, 1)[0]) for d, f in curves]
    return {"model": params.module.model, "levels": s.tolist(), "k_module": k,
            "compression": [c[0].tolist() for c in curves],
            "force": [c[1].tolist() for c in curves],
            "k_membrane": params.module.k_membrane}
