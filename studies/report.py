"""JSON records of spring-model results (the names every foamsim package reads)."""
from __future__ import annotations

import numpy as np

from spring_model.network import Network
from spring_model.sensors import SensorReadings
from spring_model.equilibrium import EquilibriumResult


def module_radii(x: np.ndarray, network: Network) -> np.ndarray:
    """Mean centre-to-perimeter distance of each module [mm]."""
    d = x[network.perimeter] - x[network.centre][:, None, :]
    return np.linalg.norm(d, axis=-1).mean(axis=1)


def equilibrium_record(network: Network, levels, res: EquilibriumResult,
                       rd: SensorReadings, model: str = "spring") -> dict:
    """``foamsim solve`` JSON: energy [N mm], seconds (the solve alone), gradient_norm [N],
    saddle_escapes (negative-curvature steps the fast solver took out of saddles), model
    ("spring" | "pneumatic"), and per module id, row, level, center [mm], radius [mm],
    pressure (gauge [kPa]; null on the spring model), sensors (output, membrane_strain)."""
    x = res.x
    radii = module_radii(x, network)
    rows = network.layout.rows
    mods = []
    for m in range(network.n_modules):
        rec = {"id": m}
        if rows[m] >= 0:
            rec["row"] = int(rows[m])
        rec.update(level=float(levels[m]), center=x[network.centre[m]].tolist(),
                   radius=float(radii[m]), strain=float(rd.module_strain[m]),
                   pressure=(None if np.isnan(rd.pressure[m]) else float(rd.pressure[m])),
                   sensors=[{"index": j, "output": float(rd.output[m, j]),
                             "membrane_strain": float(rd.membrane_strain[m, j])}
                            for j in range(6)])
        mods.append(rec)
    return {
        "layout": network.layout.name, "model": model, "attachment": network.attachment,
        "sleeve": network.has_sleeve, "solver": res.solver, "energy": res.energy,
        "converged": res.converged, "in_regime": res.in_regime,
        "regime_messages": list(res.regime_messages), "iterations": res.iterations,
        "seconds": res.seconds, "gradient_norm": res.gradient_norm,
        "saddle_escapes": int(res.saddle_escapes),
        "boundary_active": res.boundary_active, "perimeter": res.perimeter,
        "n_nodes": network.n_nodes, "n_springs": network.n_springs, "modules": mods,
    }
