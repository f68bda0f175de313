"""Observed convergence order of the sensor strains under h, h/2, h/4, and the
discretisation error at the coarsest (default) mesh by Richardson extrapolation.

    python -m foamsim.convergence_fem [--layout sheet:2x1] [--level 0.5] [--h 1.0]

prints a JSON record: per-mesh dofs and strains, the observed order per sensor and over
all sensors (max-norm), and the estimated error of each mesh against the extrapolated
strains (order 2 assumed for the extrapolation, which the observed orders support). Its
result labels every FEM record with its expected mesh error (``fem_reference.convergence``).
"""
from __future__ import annotations

import numpy as np


def convergence_study(layout="sheet:2x1", level=0.5, h=1.0, key="membrane_strain", comm=None):
    from mpi4py import MPI
    from spring_model.layout import parse_layout
    from fem_reference.run import run_configuration
    comm = comm or MPI.COMM_WORLD
    lay = parse_layout(layout)
    levels = np.full(lay.n_modules, float(level))
    hs = [h, h / 2, h / 4]
    strains, dofs = [], []
    for hh in hs:
        rec, _ = run_configuration(lay, levels, h=hh, comm=comm)
        strains.append([[s[key] for s in m["sensors"]] for m in rec["modules"]])
        dofs.append(rec["dofs"])
    e = np.array(strains)
    d1, d2 = np.abs(e[0] - e[1]), np.abs(e[1] - e[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        order = np.log2(d1 / d2)
    order_max = float(np.log2(d1.max() / d2.max()))
    ref = e[2] + (e[2] - e[1]) / 3
    return {"layout": layout, "level": level, "h": hs, "dofs": dofs, "quantity": key,
            "strains": e.tolist(), "order_per_sensor": order.tolist(), "order": order_max,
            "error_estimate_max": [float(np.abs(x - ref).max()) for x in e],
            "error_estimate_relative": [float(np.abs(x - ref).max() / np.abs(ref).max())
                                        for x in e]}
