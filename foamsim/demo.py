"""The spring-model demo section of the main job (``demo/`` of ``foamsim demo``): figures
(PNG), their data (JSON/CSV) and an index (index.md) with the key numbers."""
from __future__ import annotations

import warnings

import numpy as np

from spring_model.actuation import log_csv_text, make_schedule, simulate
from spring_model.layout import bent_levels, hex7, sheet
from spring_model.network import network_for
from spring_model.records import to_json
from studies.report import equilibrium_record
from spring_model.sensors import sensor_readings
from spring_model.equilibrium import solve_equilibrium


def write_demo(tmp, params, *, progress=None) -> None:
    """Write the demo into the (staging) directory ``tmp``."""
    from . import figures as plotting
    lines = ["# foamsim spring-model demo", ""]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # 1. The 209-module sheet, bent (paper Fig. 5a)
        lay = sheet(19, 11)
        s = bent_levels(lay)
        net = network_for(lay, params, s)
        res = solve_equilibrium(net, s, params)
        rd = sensor_readings(res.x, net, s, params)
        (tmp / "sheet209_bent.json").write_text(to_json(equilibrium_record(
            net, s, res, rd, model=params.module.model)))
        plotting.plot_network(tmp / "sheet209_bent.png", res.x, net, rd.module_strain,
                              title="209 modules, bent (row i at level (i+1)/11)",
                              label="module strain (mean sensor output)")
        if progress is not None:
            progress("demo", None, None, f"209 sheet solved in {res.seconds * 1e3:.0f} ms")
        lines += ["## 209-module sheet, bent", "", "![sheet](sheet209_bent.png)", "",
                  f"- solve: {res.iterations} Newton steps, {res.seconds * 1e3:.0f} ms, "
                  f"max|dE/dx| = {res.gradient_norm:.1e} N, in regime: {res.in_regime}",
                  f"- module strain: min {rd.module_strain.min():.2f}, "
                  f"max {rd.module_strain.max():.2f} (data: sheet209_bent.json)", ""]
        # 2. Seven modules in the sleeve: module 1 inflates, holds, deflates (cf. Fig. 4)
        s7 = np.full(7, 0.5)
        net7 = network_for(hex7(), params, s7, sleeve=True)
        sched = make_schedule([(2.0, 1, 1.0), (8.0, 1, 0.0)], 7)
        log = simulate(net7, params, s7, sched, duration=14.0, progress=progress)
        (tmp / "hex7_log.csv").write_text(log_csv_text(log))
        plotting.plot_sensor_trace(tmp / "hex7_listener.png", log.time, log.output[:, 0, :],
                                   title="centre module's sensors; module 1 inflates at 2 s, "
                                         "deflates at 8 s", events=(2.0, 8.0))
        avg = log.output[:, 0, :].mean(axis=1)
        lines += ["## Seven modules in the sleeve", "", "![listener](hex7_listener.png)", "",
                  f"- {len(log.time)} time steps, solves {log.solve_seconds:.2f} s in all",
                  f"- listener average: {avg[0]:.3f} at rest, max {avg.max():.3f}, "
                  f"min {avg.min():.3f} (data: hex7_log.csv)", ""]
        (tmp / "index.md").write_text("\n".join(lines) + "\n")
