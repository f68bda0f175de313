"""The paper's sheet (or a smaller one) in both models: the states to solve and the
comparison at the sensors.

States of a ``cols`` x ``rows`` sheet (paper Sec. V): ``bent`` (``layout.bent_levels``) and the
end state of each consensus law run from it (``consensus.run_consensus`` with the parameter
file's alpha and stopping rule). The comparison is ``compare``'s: the spring model solved at
the state's levels, the FEM record (fem.json of ``foamsim fem``) read by
``quantities.fem_quantities``, errors per quantity and sensor class
(``metrics.stats_by_class``). Nothing is fitted: the parameter file on both sides.
"""
from __future__ import annotations

import warnings

import numpy as np

from spring_model.consensus import LAW_STOP_FRACTION, run_consensus
from spring_model.layout import bent_levels, sheet
from spring_model.network import network_for
from spring_model.params import Params
from spring_model.solvers import FastSolver
from spring_model.equilibrium import solve_equilibrium

from .bound.metrics import stats_by_class
from .bound.quantities import fem_quantities, spring_quantities

STATES = ("bent", "communication", "proprioceptive")
# rotation-invariant per-sensor quantities (positions need a common frame)
COMPARED = ("radius", "membrane_strain", "hoop_force", "contact_force", "squeeze_force",
            "output")


def sheet_states(cols: int, rows: int, params: Params, states=STATES, progress=None) -> dict:
    """{state: {"levels": (M,), "iterations": consensus iterations or None,
    "stop_reason": ...}} for the requested ``states`` of the sheet."""
    bad = [s for s in states if s not in STATES]
    if bad:
        raise ValueError(f"states {bad}: expected some of {', '.join(STATES)}")
    lay = sheet(cols, rows)
    s0 = bent_levels(lay)
    out = {}
    if "bent" in states:
        out["bent"] = {"levels": s0, "iterations": None, "stop_reason": None}
    if "communication" in states or "proprioceptive" in states:
        # as studies.consensus.run_experiment: the proprioceptive law's reference strain
        # eps* is the final mean strain of the communication run
        net = network_for(lay, params, s0)
        ws = FastSolver(net)
        kw = dict(alpha=params.consensus.alpha, workspace=ws, stop_fraction=LAW_STOP_FRACTION)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            x0 = solve_equilibrium(net, s0, params, workspace=ws).x
            if progress is not None:
                progress("paper sheet", None, None, f"{cols}x{rows}: communication consensus")
            comm = run_consensus(net, params, s0, "communication", x0=x0, **kw)
            runs = {"communication": comm}
            if "proprioceptive" in states:
                if progress is not None:
                    progress("paper sheet", None, None, f"{cols}x{rows}: proprioceptive consensus")
                runs["proprioceptive"] = run_consensus(
                    net, params, s0, "proprioceptive", x0=x0,
                    eps_star=float(comm.mean_strain[-1]), **kw)
        for law, run in runs.items():
            if law in states:
                out[law] = {"levels": run.levels[-1], "iterations": run.iterations,
                            "stop_reason": run.stop_reason}
    return out


def compare_state(cols: int, rows: int, levels, fem_record: dict, params: Params) -> dict:
    """Spring model vs FEM at the sensors for one state: {quantity: {class: error stats}}
    (model minus FEM; ``metrics.error_stats``) and the FEM's range of each quantity."""
    lay = sheet(cols, rows)
    levels = np.asarray(levels, float)
    net = network_for(lay, params, levels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = solve_equilibrium(net, levels, params)
    sq = spring_quantities(res.x, net, levels, params)
    fq = fem_quantities(fem_record, net, params)
    stats = stats_by_class([sq], [fq], COMPARED)
    ranges = {}
    for q in COMPARED:
        v = np.asarray(fq[q], float)
        v = v[np.isfinite(v)]
        ranges[q] = [float(v.min()), float(v.max())] if len(v) else None
    return {"errors": stats, "fem_range": ranges}
