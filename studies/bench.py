"""``foamsim bench``: solver benchmark (a table, not a timed test).

209-module sheet (19 x 11, bent): fast and trf, cold (from the lattice at the mean free
radius) and warm (from the bent equilibrium after every level moves by a seeded uniform
+-0.01, as one consensus step does), at the same gtol; then the fast solver cold on about
square sheets of the requested sizes with seeded random levels in [0.2, 0.8]. Timings are
whole ``solve_equilibrium`` calls (post-checks included); cold fast timings include building
the solver workspace (Hessian pattern, symbolic factorisation). The large sizes each run in
a child process so that each peak memory (ru_maxrss) is its own.

The fast solver's warm solves are certified either by the kept verified factor (no new
factorisation) or by a new one; the table gives the numeric factorisations per warm solve.
Besides the independent steps from the bent equilibrium ("warm"), a random walk of
consecutive +-0.01 steps, each from the previous equilibrium ("walk"), shows the cost once
the drift accumulates. The load average is printed: timings on a shared machine vary.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import resource
import time
import warnings

import numpy as np

from spring_model.layout import bent_levels, sheet, square_sheet
from spring_model.network import network_for
from spring_model.params import default_params
from spring_model.solvers import HAVE_CHOLMOD, FastSolver
from spring_model.equilibrium import large_sheet_path, solve_equilibrium, solve_equilibrium_distributed


def load_average() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _median_time(fn, repeats):
    ts = []
    for i in range(repeats):
        t = time.perf_counter()
        fn(i)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), float(np.min(ts))


def model_params(model: str = "spring"):
    """The defaults with ``[module] model`` set (the benchmark's row per model)."""
    return default_params().replace(module={"model": model})


def bench_209(repeats: int = 5, params=None) -> dict:
    """The 209 sheet's rows; trf's only for the spring model (the paper's solver has no
    pneumatic model: its entries None)."""
    params = params or default_params()
    trf = not params.module.pneumatic
    lay = sheet(19, 11)
    s0 = bent_levels(lay)
    net = network_for(lay, params, s0)
    out = {"model": params.module.model, "modules": lay.n_modules, "nodes": net.n_nodes,
           "springs": net.n_springs,
           "gtol": params.solver.gtol, "backend": "cholmod" if HAVE_CHOLMOD else "superlu"}
    out["fast_cold"], _ = _median_time(
        lambda i: solve_equilibrium(net, s0, params, workspace=FastSolver(net)), repeats)
    out["trf_cold"] = _median_time(lambda i: solve_equilibrium(net, s0, params, solver="trf"),
                                   max(1, min(repeats, 3)))[0] if trf else None
    ws = FastSolver(net)
    base = solve_equilibrium(net, s0, params, workspace=ws)
    rng = np.random.default_rng(2024)
    steps = [np.clip(s0 + rng.uniform(-0.01, 0.01, lay.n_modules), 0, 1)
             for _ in range(max(repeats, 20))]

    ts, iters, nfac, ncg = [], [], [], []
    for s in steps:
        f0, c0 = ws.factorisations, ws.cg_iterations
        t = time.perf_counter()
        r = solve_equilibrium(net, s, params, x0=base.x, workspace=ws)
        ts.append(time.perf_counter() - t)
        iters.append(r.iterations)
        nfac.append(ws.factorisations - f0)
        ncg.append(ws.cg_iterations - c0)
        # back to the base state, as before a consensus step
        solve_equilibrium(net, s0, params, x0=base.x, workspace=ws)
    out["fast_warm"] = float(np.median(ts))
    out["fast_warm_mean"] = float(np.mean(ts))
    out["fast_warm_iterations"] = float(np.median(iters))
    out["fast_warm_factorisations"] = float(np.mean(nfac))
    out["fast_warm_cg"] = float(np.mean(ncg))
    # random walk: consecutive steps, each warm from the previous equilibrium
    wsw = FastSolver(net)
    r = solve_equilibrium(net, s0, params, workspace=wsw)
    s = s0
    tw, f0 = [], wsw.factorisations
    for _ in range(len(steps)):
        s = np.clip(s + rng.uniform(-0.01, 0.01, lay.n_modules), 0, 1)
        t = time.perf_counter()
        r = solve_equilibrium(net, s, params, x0=r.x, workspace=wsw)
        tw.append(time.perf_counter() - t)
    out["fast_walk"] = float(np.median(tw))
    out["fast_walk_mean"] = float(np.mean(tw))
    out["fast_walk_factorisations"] = (wsw.factorisations - f0) / len(steps)
    out["trf_warm"] = _median_time(
        lambda i: solve_equilibrium(net, steps[i], params, x0=base.x, solver="trf"),
        max(1, min(repeats, 7)))[0] if trf else None
    out["ratio_cold"] = out["trf_cold"] / out["fast_cold"] if trf else None
    out["ratio_warm"] = out["trf_warm"] / out["fast_warm"] if trf else None
    out["ratio_walk"] = out["trf_warm"] / out["fast_walk"] if trf else None
    return out


def _large_child(n, q, backend, model="spring"):
    warnings.simplefilter("ignore", RuntimeWarning)
    params = model_params(model)
    lay = square_sheet(n)
    levels = np.random.default_rng(n).uniform(0.2, 0.8, lay.n_modules)
    t0 = time.perf_counter()
    net = network_for(lay, params, levels)
    t1 = time.perf_counter()
    try:
        if backend == "petsc" or (backend is None and large_sheet_path(net, params)):
            from spring_model.distributed import DistributedSolver, self_comm
            ws = DistributedSolver(net, self_comm())
            res = solve_equilibrium_distributed(net, levels, params, workspace=ws)
            name, factorisations = "petsc", ws.certificates    # MUMPS inertias
            extra = {"certificate_seconds": ws.certificate_seconds}
        else:
            ws = FastSolver(net, backend=backend)
            res = solve_equilibrium(net, levels, params, workspace=ws)
            name, factorisations, extra = ws.linalg.backend, ws.factorisations, {}
        t2 = time.perf_counter()
        q.put({"modules": lay.n_modules, "layout": lay.name, "dofs": 2 * net.n_nodes - 3,
               "model": model, "backend": name,
               "build_network": t1 - t0, "solve_cold": t2 - t1,
               "iterations": res.iterations, "factorisations": factorisations, **extra,
               "cg_iterations": ws.cg_iterations, "load_average": load_average(),
               "gradient_norm": res.gradient_norm, "saddle_escapes": res.saddle_escapes,
               "in_regime": res.in_regime,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})
    except Exception as e:  # reported in the table, never hidden
        q.put({"modules": lay.n_modules, "layout": lay.name, "model": model,
               "error": f"{type(e).__name__}: {e}",
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def bench_large(n: int, timeout: float = 3600.0, backend: str | None = None,
                model: str = "spring") -> dict:
    """The cold solve of an about-square sheet of ``n`` modules in a child process (its own
    peak RSS), with the fast solver's linear-algebra ``backend`` (default: what
    ``solve_equilibrium`` takes; "petsc": the distributed solver on one rank at any size). A child
    that dies (a crash, an out-of-memory kill) or runs past ``timeout`` seconds is reported
    in the row ("error"), never waited on forever; if the caller is interrupted the child is
    killed."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n = {n!r}: expected a module count >= 1")
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_large_child, args=(n, q, backend, model), daemon=True)
    p.start()
    t0 = time.monotonic()
    try:
        while True:
            try:
                return q.get(timeout=0.5)
            except queue.Empty:
                pass
            if not p.is_alive():
                try:                   # a result put just before the child exited
                    return q.get(timeout=0.5)
                except queue.Empty:
                    code = p.exitcode
                    why = (f"killed by signal {-code}" if code is not None and code < 0
                           else f"exit status {code}")
                    return {"modules": n, "layout": f"~{n} modules", "model": model,
                            "error": f"worker died without a result ({why})"}
            if time.monotonic() - t0 > timeout:
                return {"modules": n, "layout": f"~{n} modules", "model": model,
                        "error": f"worker stopped after {timeout:g} s (timeout)"}
    finally:
        if p.is_alive():
            p.kill()
        p.join()
