"""The subcommands: each checks its output locations, then its inputs and limits, before
computing anything; then calls the library, and writes files and prints. Errors propagate
to ``foamsim.cli.main``, which turns them into one line and an exit status."""
from __future__ import annotations

import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from spring_model.errors import InputError

from .outputs import OutputFile, check_output_dir, staged_dir
from .progress import Progress
from .runtime import mpi_ranks, sweep_mapper

FEM_MAX_MODULES = 64           # FEM layouts (hex7: 72,790 dofs ~6 s; 5x3 sheets ~25 s)
CONSENSUS_MAX_MODULES = 2000   # consensus sheets (its Jacobian is dense M x M)
CONSENSUS_MAX_ITERATIONS = 100_000
LOADCELL_MAX_LEVELS = 101


def _warn(text: str) -> None:
    sys.stderr.write(f"foamsim: warning: {' '.join(text.split())}\n")


def _layout(spec: str, allow_large: bool, max_modules: int | None = None):
    from spring_model.layout import MAX_MODULES, parse_layout
    lim = None if allow_large else (max_modules or MAX_MODULES)
    return parse_layout(spec, max_modules=lim)


def _params(path):
    from spring_model.params import load_params
    return load_params(path)


def _params_text(path) -> str:
    """The text of the parameter file (or preset) ``_params(path)`` read."""
    from spring_model.params import default_params_text, preset_names, preset_text
    from spring_model.textfile import read_text
    if path is None:
        return default_params_text()
    if not Path(path).exists() and str(path) in preset_names():
        return preset_text(str(path))
    return read_text(path, "parameter file")


def _warn_regime(res) -> None:
    if not res.in_regime:
        _warn("equilibrium outside the model's regime: " + "; ".join(res.regime_messages))


# --------------------------------------------------------------------------- spring model
def _collective(comm, fn):
    """fn() on every rank. InputError and ConvergenceError are collective (every rank
    raises the same, from global values) and propagate; anything else is one rank's and
    would leave the others waiting in a collective call: report it and abort the job."""
    from spring_model.errors import ConvergenceError
    try:
        return fn()
    except (InputError, ConvergenceError):
        raise
    except BaseException as e:
        if comm.size == 1:
            raise
        status = 130 if isinstance(e, KeyboardInterrupt) else 1
        sys.stderr.write(f"foamsim: error: MPI rank {comm.rank}: {type(e).__name__}: "
                         f"{' '.join(str(e).split())}; aborting the job, nothing written\n")
        sys.stderr.flush()
        comm.Abort(status)
        raise                                  # pragma: no cover - Abort does not return


def cmd_solve(a) -> int:
    from spring_model import network_for, parse_setpoints, sensor_readings, solve_equilibrium
    from spring_model.equilibrium import solve_equilibrium_distributed
    from spring_model.records import to_json
    from studies.report import equilibrium_record
    ranks = mpi_ranks()
    if ranks > 1 and a.solver == "trf":
        raise InputError(f"--solver trf under mpirun with {ranks} ranks: the paper's solver "
                         "is serial; expected --solver fast or petsc (distributed)")
    petsc = a.solver == "petsc" or ranks > 1
    out = OutputFile(a.out)
    params = _params(a.params)
    layout = _layout(a.layout, a.allow_large)
    levels = parse_setpoints(a.setpoints, layout)
    if petsc:
        from spring_model import distributed as D
        D.check_supported(params)
    net = network_for(layout, params, levels, sleeve=a.sleeve)
    rank0, where, dist = True, "", None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if petsc:
            comm = D.world()
            rank0, where = comm.rank == 0, f" on {comm.size} MPI ranks"
            ws = _collective(comm, lambda: D.DistributedSolver(net, comm))
            res = _collective(comm, lambda: solve_equilibrium_distributed(
                net, levels, params, workspace=ws))
            dist = {"ranks": comm.size, "unknowns": ws.part.n_free,
                    "rows_per_rank": comm.gather(ws.part.n_rows),
                    "cg_iterations": ws.cg_iterations, "preconditioner_setups": ws.pc_setups}
        else:
            res = solve_equilibrium(net, levels, params, solver=a.solver)
    if not rank0:
        return 0
    _warn_regime(res)
    rec = equilibrium_record(net, levels, res, sensor_readings(res.x, net, levels, params),
                             model=params.module.model)
    if dist is not None:
        rec["distributed"] = dist
    out.write(to_json(rec))
    print(f"solve: {layout.n_modules} modules, {res.solver}{where}, {res.iterations} "
          f"iterations, {res.seconds * 1e3:.1f} ms, max|dE/dx| = {res.gradient_norm:.2e} N, "
          f"in_regime = {res.in_regime} -> {a.out}")
    return 0


def cmd_simulate(a) -> int:
    from spring_model import network_for, parse_setpoints
    from spring_model.actuation import (check_steps, log_csv_text, pressure_csv_text,
                                        read_schedule, settle_time, simulate)
    check_output_dir(a.out)
    params = _params(a.params)
    layout = _layout(a.layout, a.allow_large)
    levels = parse_setpoints(a.initial, layout)
    sched = read_schedule(a.schedule, layout.n_modules)
    duration = a.duration if a.duration is not None else settle_time(sched, levels, params)
    check_steps(duration, params.actuation.dt, layout.n_modules, limits=not a.allow_large)
    with staged_dir(a.out) as tmp:
        net = network_for(layout, params, levels, sleeve=a.sleeve)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            log = simulate(net, params, levels, sched, duration, solver=a.solver,
                           progress=Progress(), limits=not a.allow_large)
        n_out = int((~log.in_regime).sum())
        if n_out:
            _warn(f"{n_out} of {len(log.time)} steps outside the model's regime")
        (tmp / "sensor_log.csv").write_text(log_csv_text(log))
        files = "sensor_log.csv, sensor_log.npz"
        if params.module.pneumatic:
            (tmp / "pressure_log.csv").write_text(pressure_csv_text(log))
            files += ", pressure_log.csv"
        np.savez_compressed(tmp / "sensor_log.npz", time=log.time, levels=log.levels,
                            output=log.output, membrane_strain=log.membrane_strain,
                            pressure=log.pressure)
    print(f"simulate: {len(log.time)} steps, solves {log.solve_seconds:.2f} s -> "
          f"{a.out}/: {files}")
    return 0


def cmd_params(a) -> int:
    from spring_model.params import default_params_text, preset_text
    sys.stdout.write(default_params_text() if a.preset is None else preset_text(a.preset))
    return 0


def _loadcell_levels(text: str, allow_large: bool) -> list[float]:
    try:
        levels = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--levels {text!r}: expected comma-separated levels in [0, 1]") from None
    bad = [v for v in levels if not (np.isfinite(v) and 0 <= v <= 1)]
    if bad:
        raise InputError(f"--levels {text!r}: level {bad[0]!r}; expected levels in [0, 1]")
    if not allow_large and len(levels) > LOADCELL_MAX_LEVELS:
        raise InputError(f"--levels: {len(levels)} levels; expected at most "
                         f"{LOADCELL_MAX_LEVELS} (--allow-large lifts it)")
    return levels


def cmd_loadcell(a) -> int:
    """Virtual Fig. 2e: a module between a wall and a load cell, k per level; a membrane."""
    from spring_model.records import to_json
    from .figures import plot_loadcell
    check_output_dir(a.out)
    params = _params(a.params)
    levels = _loadcell_levels(a.levels, a.allow_large)
    if not a.max_compression < params.module.r_min:
        raise InputError(f"--max-compression {a.max_compression:g}: expected < r_min = "
                         f"{params.module.r_min:g} mm")
    with staged_dir(a.out) as tmp:
        if a.model == "spring":
            from spring_model.loadcell import loadcell_spring
            rec = loadcell_spring(levels, params, a.max_compression)
        else:
            from .render import import_vtk_first
            import_vtk_first()
            from fem_reference.loadcell import loadcell_fem
            rec = {"model": "fem",
                   **loadcell_fem(levels, params, max_compression=a.max_compression)}
        (tmp / "loadcell.json").write_text(to_json(rec))
        plot_loadcell(tmp / "loadcell.png", rec)
    print(f"load cell ({rec['model']} model): module spring constant k against level")
    print(f"{'level':>8}{'k [N/mm]':>12}")
    for s, k in zip(rec["levels"], rec["k_module"]):
        print(f"{s:8.2f}{k:12.4f}")
    print(f"membrane k_m = {rec['k_membrane']:.4f} N/mm -> {a.out}/loadcell.json, loadcell.png")
    return 0


def _print_209(b: dict) -> None:
    """``foamsim bench``'s 209-sheet table of one model (trf: spring model only)."""
    ms = lambda v, d=1: "-" if v is None else f"{v * 1e3:.{d}f}ms"  # noqa: E731
    rt = lambda v: "-" if v is None else f"{v:.1f}"                  # noqa: E731
    print(f"\n209-module sheet, {b['model']} model (19x11 bent, {b['nodes']} nodes, "
          f"{b['springs']} springs), gtol = {b['gtol']:g} N")
    print(f"{'':12}{'fast':>12}{'trf':>12}{'trf/fast':>10}")
    print(f"{'cold':12}{ms(b['fast_cold']):>12}{ms(b['trf_cold']):>12}{rt(b['ratio_cold']):>10}")
    print(f"{'warm':12}{ms(b['fast_warm'], 2):>12}{ms(b['trf_warm']):>12}"
          f"{rt(b['ratio_warm']):>10}   (fast: {b['fast_warm_iterations']:.0f} Newton steps, "
          f"{b['fast_warm_factorisations']:.2f} factorisations, {b['fast_warm_cg']:.1f} CG "
          f"iterations per solve; mean {b['fast_warm_mean'] * 1e3:.2f} ms)")
    print(f"{'walk':12}{ms(b['fast_walk'], 2):>12}{'':12}{rt(b['ratio_walk']):>10}   "
          f"(fast: {b['fast_walk_factorisations']:.2f} factorisations per solve; mean "
          f"{b['fast_walk_mean'] * 1e3:.2f} ms)")
    print(f"load average {b['load_average']}", flush=True)


def cmd_bench(a) -> int:
    from studies.bench import bench_209, bench_large, load_average, model_params
    from spring_model.records import to_json
    from spring_model.solvers import HAVE_CHOLMOD
    from spring_model.equilibrium import LARGE_SHEET_MODULES
    if a.backend == "amg":
        from spring_model.petsc_linalg import require_petsc
        require_petsc()                   # petsc4py with MUMPS, or a one-line error now
    elif a.backend == "petsc":            # not imported here: MPI starts in the workers
        import importlib.util
        if importlib.util.find_spec("petsc4py") is None or \
                importlib.util.find_spec("mpi4py") is None:
            raise InputError("--backend petsc needs petsc4py and mpi4py (Debian: apt-get "
                             "install python3-petsc4py)")
    out = OutputFile(a.out) if a.out is not None else None
    pr = Progress()
    warnings.simplefilter("ignore", RuntimeWarning)
    print(f"foamsim bench: linear algebra {'CHOLMOD' if HAVE_CHOLMOD else 'SuperLU'}; "
          f"medians of whole solve calls; load average {load_average()}", flush=True)
    by_model = {}
    for model in a.models:
        pr("bench", None, None, f"209-module sheet, {model} model, {a.repeats} repeats")
        b = bench_209(a.repeats, model_params(model))
        b["load_average"] = load_average()
        by_model[model] = b
        _print_209(b)
    large = []
    if a.sizes:
        print("\nfast solver, cold, seeded random levels in [0.2, 0.8]; linear algebra "
              + (a.backend or ("cholmod" if HAVE_CHOLMOD else "superlu") + ", from "
                 f"{LARGE_SHEET_MODULES} modules petsc (the distributed solver on one rank, "
                 "if petsc4py is installed; spring model only; factor. = its certificates)"))
        print(f"{'model':>10}{'modules':>9}{'layout':>16}{'dofs':>10}{'path':>9}{'solve':>10}"
              f"{'steps':>7}{'factor.':>8}{'CG':>5}{'peak RSS':>11}{'load':>17}", flush=True)
    runs = [(m, n) for m in a.models for n in a.sizes]
    for i, (model, n) in enumerate(runs):
        pr("bench large sheets", i, len(runs), f"{n} modules, {model} (worker process)")
        r = bench_large(n, timeout=a.timeout, backend=a.backend, model=model)
        large.append(r)
        if "error" in r:
            print(f"{model:>10}{r['modules']:9d}{r['layout']:>16}  FAILED: {r['error']}",
                  flush=True)
        else:
            print(f"{model:>10}{r['modules']:9d}{r['layout']:>16}{r['dofs']:10d}"
                  f"{r['backend']:>9}{r['solve_cold']:9.2f}s{r['iterations']:7d}"
                  f"{r['factorisations']:8d}{r['cg_iterations']:5d}{r['peak_rss_mb']:9.0f}MB"
                  f"{r['load_average']:>17}", flush=True)
            if "certificate_seconds" in r:
                print(f"{'':19}(of the solve, {r['certificate_seconds']:.2f} s certificate)")
            if r["saddle_escapes"]:
                print(f"{'':19}(left {r['saddle_escapes']} saddles along negative curvature)")
    if out is not None:
        out.write(to_json({"sheet209": by_model.get("spring"), "sheet209_by_model": by_model,
                           "large": large}))
    return 0


# --------------------------------------------------------------------------- experiments
def cmd_validate(a) -> int:
    from spring_model.actuation import check_steps
    from spring_model.protocol import check_protocol, load_protocol
    from studies.validation import check_validation_protocol, run_validation
    from .figures_validation import summary_lines, write_outputs
    check_output_dir(a.out)
    params = _params(a.params)
    protocol = load_protocol(a.protocol)
    layout = check_protocol(protocol)
    check_validation_protocol(protocol)
    check_steps(protocol.duration_s, params.actuation.dt, layout.n_modules,
                limits=not a.allow_large)
    with staged_dir(a.out) as tmp:
        res = run_validation(params, protocol, progress=Progress())
        write_outputs(tmp, res, render=not a.no_render)
    rec = res.record
    print("\n".join(summary_lines(rec)))
    c = rec.paper_ratio_comparison
    print(f"validate: ratio deflate/inflate ours {c.ours_default_variant.ratio:+.3f}, "
          f"paper simulator {c.paper_simulator.ratio:+.3f}, hardware "
          f"{c.paper_hardware.ratio:+.3f} -> {a.out}/validation.json", file=sys.stderr)
    return 0


def _paper_check_from_json(path, params):
    """An earlier run's paper_check.json; its mechanism traces recomputed if absent."""
    import json

    from studies.paper_check import PaperCheck, mechanisms
    from spring_model.textfile import read_text
    try:
        d = json.loads(read_text(Path(path), "paper-check record"))
        res = PaperCheck.from_dict(d)
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(f"--from-json {path}: not a paper_check.json ({e})") from None
    if not res.mechanism:
        Progress()("paper-check mechanism", None, None, "recomputing the mechanism traces")
        res = replace(res, mechanism=mechanisms(params, res.best))
    return res


def cmd_paper_check(a) -> int:
    from studies.paper_check import run_paper_check
    from .figures_paper_check import write_outputs
    check_output_dir(a.out)
    params = _params(a.params)
    if a.from_json is not None:
        res = _paper_check_from_json(a.from_json, params)
    with staged_dir(a.out) as tmp:
        if a.from_json is None:
            res = run_paper_check(params, n_points=a.points, n_refine=a.refine, seed=a.seed,
                                  consensus=not a.no_consensus, progress=Progress())
        write_outputs(tmp, res)
    for c, v in res.verdicts.items():
        best = res.best[c]
        print(f"paper-check {c:9s}: (a)+(b)+(c) at linear, A = 1.3 "
              f"{'possible' if v['a_b_c_at_paper_choice'] else 'not found'}; best point meets "
              f"{best['meets_of_a_to_c']}/3")
    print(f"paper-check: {len(res.points)} points in {res.seconds:.0f} s -> "
          f"{a.out}/paper_check.json", file=sys.stderr)
    return 0


def sheet_shape(spec: str, flag: str, min_cols: int = 1, min_rows: int = 1) -> tuple[int, int]:
    """(columns, rows) of a sheet given as "CxR" to option ``flag``, or InputError."""
    try:
        c, r = (int(v) for v in spec.lower().split("x"))
    except ValueError:
        raise InputError(f"{flag} {spec!r}: expected CxR with whole numbers, e.g. 19x11") from None
    if c < min_cols or r < min_rows:
        raise InputError(f"{flag} {spec!r}: expected at least {min_cols} columns and "
                         f"{min_rows} rows")
    return c, r


def parse_sheet(spec: str, allow_large: bool = False):
    c, r = sheet_shape(spec, "--sheet", 3, 2)     # consensus needs interior modules
    if not allow_large and c * r > CONSENSUS_MAX_MODULES:
        raise InputError(f"--sheet {spec!r}: {c * r} modules; expected at most "
                         f"{CONSENSUS_MAX_MODULES} (--allow-large lifts it)")
    return c, r


def cmd_consensus(a) -> int:
    from studies.consensus import run_experiment
    from .figures_consensus import summary_lines, write_outputs
    check_output_dir(a.out)
    params = _params(a.params)
    c, r = parse_sheet(a.sheet, a.allow_large)
    if not a.allow_large and a.max_iterations > CONSENSUS_MAX_ITERATIONS:
        raise InputError(f"--max-iterations {a.max_iterations}: expected at most "
                         f"{CONSENSUS_MAX_ITERATIONS} (--allow-large lifts it)")
    if a.scheduler is not None:
        from comparisons.tasks import check_scheduler
        check_scheduler(a.scheduler)
    parallel = not (a.no_sweep and a.no_robustness)
    with staged_dir(a.out) as tmp:
        with sweep_mapper(a.workers if parallel else 1,
                          a.scheduler if parallel else None) as mapper:
            exp = run_experiment(params, cols=c, rows=r, max_iterations=a.max_iterations,
                                 seed=a.seed, sweep=not a.no_sweep,
                                 robustness=not a.no_robustness, progress=Progress(),
                                 mapper=mapper)
        write_outputs(tmp, exp, render=not a.no_render)
    print("\n".join(summary_lines(exp.record)))
    print(f"consensus: both laws {exp.record.seconds_both_laws:.2f} s -> "
          f"{a.out}/consensus.json", file=sys.stderr)
    return 0


def cmd_demo(a) -> int:
    from .main_job import run_main_job
    check_output_dir(a.out)
    params = _params(a.params)
    return run_main_job(a.out, params, params_text=_params_text(a.params),
                        render=not a.no_render, include_fem=not a.no_fem,
                        include_bound=not a.no_bound, progress=Progress())


# --------------------------------------------------------------------------- FEM
def cmd_fem(a) -> int:
    from spring_model.layout import parse_setpoints
    check_output_dir(a.out)
    if a.mesh_size is not None and not (np.isfinite(a.mesh_size) and
                                        0.05 <= a.mesh_size <= 2.0):
        raise InputError(f"--mesh-size {a.mesh_size!r}: expected a mesh size in [0.05, 2] mm")
    layout = _layout(a.layout, a.allow_large, FEM_MAX_MODULES)
    levels = parse_setpoints(a.setpoints, layout)
    if a.sleeve and layout.n_modules < 2:
        raise InputError(f"--sleeve with layout {layout.name}: expected at least 2 modules")
    if not a.no_png:
        from .render import import_vtk_first
        import_vtk_first()
    from mpi4py import MPI
    from fem_reference.run import DEFAULT_H, run_configuration
    from .fem_output import write_fem_outputs
    comm = MPI.COMM_WORLD
    rank0 = comm.rank == 0
    h = DEFAULT_H if a.mesh_size is None else a.mesh_size
    with _fem_staged(a.out, comm) as tmp:
        rec, model = run_configuration(layout, levels, sleeve=a.sleeve, h=h,
                                       comm=comm, progress=Progress() if rank0 else None)
        write_fem_outputs(rec, model, tmp, png=not a.no_png)
    if rank0:
        ok = ("" if rec["overlap_valid"] else
              f" (INVALID: membranes overlap by {rec['max_overlap']:.3g} mm)")
        print(f"fem: {rec['layout']}, {rec['dofs']} dofs, {rec['load_steps']} load steps, "
              f"{rec['seconds']:.1f} s, max overlap {rec['max_overlap']:.3g} mm{ok} -> {a.out}")
    return 0


class _fem_staged:
    """``staged_dir`` for MPI: rank 0 stages and commits, every rank agrees on the path and
    on success (an error on any rank leaves nothing at ``out``)."""

    def __init__(self, out, comm):
        self.out, self.comm = out, comm

    def __enter__(self):
        from mpi4py import MPI
        self.MPI = MPI
        self.cm = staged_dir(self.out) if self.comm.rank == 0 else None
        tmp = self.cm.__enter__() if self.cm is not None else None
        return Path(self.comm.bcast(str(tmp) if tmp else None, root=0))

    def __exit__(self, et, ev, tb):
        ok = self.comm.allreduce(et is None, op=self.MPI.LAND)
        if self.cm is not None:
            if ok:
                self.cm.__exit__(None, None, None)
            else:
                err = ev if ev is not None else RuntimeError("FEM failed on another rank")
                try:
                    self.cm.__exit__(type(err), err, None)
                except BaseException:
                    pass
        self.comm.Barrier()
        if not ok and et is None:
            raise RuntimeError("FEM failed on another MPI rank")
        return False


# --------------------------------------------------------------------------- diagnosis
def _subset(flag: str, text: str, names: tuple, allow_none: bool = False) -> tuple:
    """'all', 'none' (if allowed) or a comma-separated subset of `names`."""
    if text == "all":
        return tuple(names)
    if allow_none and text == "none":
        return ()
    picked = tuple(n.strip() for n in text.split(","))
    if not picked or any(n not in names for n in picked):
        choices = "'all', 'none'" if allow_none else "'all'"
        raise InputError(f"{flag} {text!r}: expected {choices} or a comma-separated "
                         f"subset of {', '.join(names)}")
    return picked


def _effects(text: str):
    from comparisons import effects as fx
    return _subset("--effects", text, fx.NAMES)


def _refit(text: str):
    from comparisons import refit as rf
    return _subset("--refit", text, rf.REFIT_PARAMS, allow_none=True)


def cmd_diagnose(a) -> int:
    from comparisons.diagnose import diagnose
    from comparisons.logs import read_logs
    from spring_model.protocol import check_protocol, load_protocol
    from spring_model.actuation import check_steps
    check_output_dir(a.out)
    params = _params(a.params)
    protocol = load_protocol(a.protocol)
    layout = check_protocol(protocol)
    check_steps(protocol.duration_s, params.actuation.dt, layout.n_modules)
    cands = _effects(a.effects)
    refit = _refit(a.refit)
    logs = read_logs(a.data, layout.n_modules)
    t_end = max(float(ch.time.max()) for ch in logs.data.values())
    if t_end > protocol.duration_s:
        _warn(f"--data {a.data}: samples up to {t_end:g} s, past the protocol's "
              f"{protocol.duration_s:g} s; those samples are not used (counted in "
              "diagnosis.json samples_outside_protocol)")
    with staged_dir(a.out) as tmp:
        dg = diagnose(logs, protocol, params, candidates=cands, refit=refit,
                      structure=not a.no_structure,
                      structure_tie=a.structure_tie, progress=Progress())
        if not a.no_png:
            from .figures_diagnosis import plot_channels, plot_localisation
            plot_channels(tmp / "diagnosis_channels.png", dg)
            plot_localisation(tmp / "localisation.png", dg.record)
        (tmp / "diagnosis.json").write_text(dg.to_json())
    rec = dg.record
    if rec.samples_outside_protocol:
        _warn(f"{rec.samples_outside_protocol} samples outside the protocol were dropped")
    h = rec.heldout
    print(f"diagnose: {len(rec.trials)} trials, {len(rec.channels)} channels, noise "
          f"floor {rec.noise_floor.rms_pct_of_R0:.3g} % of R0; selected: "
          f"{rec.verdict}; refitted: {rec.verdict_parameters}; held-out RMS "
          f"{h.base_rms:.3g} -> {h.final_rms:.3g} % of R0; structural: "
          f"{rec.structural['finding']}; {rec.seconds:.1f} s -> {a.out}/diagnosis.json")
    if rec.not_separable:
        print(f"diagnose: not separable: {rec.identifiability['summary']}")
    return 0


def _trial_list(text):
    if text is None:
        return None
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--effect-trials {text!r}: expected comma-separated trial ids") from None


def _range_pair(text):
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--param-range {text!r}: expected LO,HI (two numbers)") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise InputError(f"--param-range {text!r}: expected finite factors 0 < LO <= HI")
    return (lo, hi)


def cmd_surrogate(a) -> int:
    from comparisons.surrogate import (SurrogateSpec, check_spec, make_surrogate, parse_effects,
                                       parse_overrides)
    from spring_model.protocol import check_protocol, load_protocol
    from spring_model.records import to_json
    out = OutputFile(a.out)
    truth = OutputFile(a.truth, "--truth") if a.truth else None
    if truth is not None and truth.path.resolve() == out.path.resolve():
        raise InputError(f"--truth {a.truth}: the same file as --out; expected another path")
    pout = OutputFile(a.pressure_out, "--pressure-out") if a.pressure_out else None
    if pout is not None and pout.path.resolve() in {out.path.resolve()} | (
            {truth.path.resolve()} if truth is not None else set()):
        raise InputError(f"--pressure-out {a.pressure_out}: the same file as another output; "
                         "expected another path")
    from spring_model.actuation import check_steps
    params = _params(a.params)
    protocol = load_protocol(a.protocol)
    layout = check_protocol(protocol)
    check_steps(protocol.duration_s, params.actuation.dt, layout.n_modules,
                limits=not a.allow_large)
    spec = SurrogateSpec(effects=parse_effects(a.effects), trials=a.trials, seed=a.seed,
                         noise=a.noise, ar_noise=a.ar_noise, ar_rho=a.ar_rho,
                         scale_factor=a.scale_factor, drift_form=a.drift_form,
                         leak_exponent=a.leak_exponent, overrides=parse_overrides(a.set),
                         effect_trials=_trial_list(a.effect_trials),
                         draw_params=a.draw_params, param_range=_range_pair(a.param_range),
                         rest_length_range=a.rest_length_range,
                         compressions=tuple(c.strip() for c in a.compressions.split(",")),
                         fem_base=a.fem_base, sample_dt=a.sample_dt,
                         clock_jitter=a.clock_jitter)
    check_spec(spec, limits=not a.allow_large)
    fem_options = None
    if a.fem_base:
        from comparisons.bound.fem_sweep import default_cache_dir
        from comparisons.fem_driven import check_fem_protocol
        check_fem_protocol(protocol)
        if a.scheduler is not None:
            from comparisons.tasks import check_scheduler
            check_scheduler(a.scheduler)
        fem_options = {"cache_dir": default_cache_dir(), "workers": a.workers,
                       "scheduler": a.scheduler, "progress": Progress()}
    made = make_surrogate(protocol, params, spec, limits=not a.allow_large,
                          fem_options=fem_options, pressure=pout is not None)
    text, rec = made[:2]
    if truth is not None:
        truth.write(to_json(rec))
    if pout is not None:
        pout.write(made[2])
    out.write(text)
    base = ""
    if a.fem_base:
        w = rec["base_mismatch"]["where"]
        base = (f"; FEM base ({len(rec['fem_base']['cached'])} states cached, "
                f"{len(rec['fem_base']['computed'])} computed), largest residual after the "
                f"best refit: {w['class']} / {w['window']} {w['rms_pct_of_R0']:.3g} % of R0")
    if rec["base_params"]["drawn"]:
        b = rec["base_params"]
        base = ("; base drawn: " + ", ".join(f"{n} x{f:.3g}" for n, f in b["factors"].items())
                + f", compression {b['compression']}, membrane_rest_length "
                  f"x{b['membrane_rest_length_factor']:.3g}")
    print(f"surrogate (synthetic): {a.trials} trials, effects "
          f"{','.join(rec['effects']) or 'none'}, seed {a.seed}{base} -> {a.out}")
    return 0


# --------------------------------------------------------------------------- compare
def cmd_compare(a) -> int:
    from comparisons.bound import compare
    from comparisons.bound.fem_sweep import default_cache_dir
    from studies.committed import committed_studies
    from . import figures_compare as figures
    from .report_compare import headline_text, markdown
    check_output_dir(a.out)
    cache = Path(a.cache) if a.cache else default_cache_dir()
    if cache.exists() and not cache.is_dir():
        raise InputError(f"--cache {str(cache)!r}: exists and is not a directory; expected a "
                         "directory")
    params = _params(a.params)
    if a.model is not None:
        params = params.replace(module={"model": a.model})
    text = _params_text(a.params)
    if a.scheduler is not None:
        from comparisons.tasks import check_scheduler
        check_scheduler(a.scheduler)
    t0 = time.perf_counter()
    with staged_dir(a.out) as tmp:
        with sweep_mapper(a.workers, a.scheduler) as mapper:      # the folds
            res = compare.run(a.subset, h=a.mesh_size, workers=a.workers,
                              scheduler=a.scheduler, cache_dir=cache, params=params,
                              params_text=text, progress=Progress(), mapper=mapper,
                              committed=committed_studies())
        rec, A = res.record, res.arrays
        figures.error_map(tmp / "error_map.png", A["err_map"], A["held_ids"],
                          norm=_output_norm(A))
        hctx = [(i, A["ctx"][i]) for i in A["held_ids"]]
        figures.error_vs_level(tmp / "error_vs_level.png", A["held_q"], A["ref_held"], hctx)
        figures.bound_bars(tmp / "bound.png", rec["bound"],
                           ["membrane_strain", "hoop_force", "stretch_force", "squeeze_force",
                            "output"])
        figures.output_by_A(tmp / "output_error_by_A.png", rec["output_error_by_A"],
                            rec["output_headline"])
        files = ["error_map.png", "error_vs_level.png", "bound.png", "output_error_by_A.png",
                 "errors_per_sensor.csv"]
        if not a.no_renders:
            files += _renders(tmp, rec, A, figures)
        (tmp / "errors_per_sensor.csv").write_text(_csv(A))
        rec["files"] = files + ["compare.json", "compare_report.md"]
        (tmp / "compare.json").write_text(res.to_json() + "\n")
        (tmp / "compare_report.md").write_text(markdown(rec))
    for old in Path(a.out).glob("render_*.png"):     # renders of an earlier run
        if old.name not in rec["files"] and old.is_file():
            old.unlink()
    print(f"compare: {len(rec['folds'])} leave-one-family-out folds, max over folds: "
          f"{headline_text(rec)}; {time.perf_counter() - t0:.0f} s -> {a.out}/compare_report.md")
    return 0


def _csv(A) -> str:
    import csv
    import io
    from comparisons.bound.metrics import entry_errors
    from comparisons.bound.quantities import CLASSES, QUANTITIES
    buf = io.StringIO()
    w = csv.writer(buf)
    qs = [q for q in QUANTITIES if q not in ("radius", "rel_position", "stretch_force")]
    w.writerow(["config", "set", "module", "sensor", "class", "level", "level_difference"]
               + [f"{q}_{s}" for q in qs for s in ("spring", "fem", "error")]
               + ["position_error_mm", "stretch_force_error_N"])
    rows = [(cid, f"withheld (fold {A['fold_of'][cid]})", m, r) for cid, m, r in
            zip(A["held_ids"], A["held_q"], A["ref_held"])]
    for cid, which, m, r in rows:
        ctx = A["ctx"][cid]
        pe = entry_errors(m["rel_position"], r["rel_position"])
        se = entry_errors(m["stretch_force"], r["stretch_force"])
        M = ctx["level"].shape[0]
        for i in range(M):
            for j in range(6):
                row = [cid, which, i, j, CLASSES[ctx["sensor_class"][i, j]],
                       f"{ctx['level'][i, j]:.4f}", f"{ctx['level_difference'][i, j]:.4f}"]
                for q in qs:
                    x, y = m[q][i, j], r[q][i, j]
                    row += [f"{x:.6g}", f"{y:.6g}", f"{x - y:.6g}"]
                w.writerow(row + [f"{pe[i, j]:.6g}", f"{se[i, j]:.6g}"])
    return buf.getvalue()


def _output_norm(A) -> float:
    v = np.concatenate([np.ravel(r["output"]) for r in A["ref_held"]])
    return float(np.sqrt(np.mean(v ** 2))) or 1.0


def _renders(tmp, rec, A, figures) -> list:
    from comparisons.bound.calibrate import SpringEvaluator
    out = []
    for role in ("worst", "typical"):
        cid = rec["renders"][role]
        if cid not in A["fields"]:
            continue
        cfg = A["by_id"][cid]
        p = A["params_of"][cid]              # its fold's calibrated parameters
        ev = SpringEvaluator([cfg], p)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            q = ev.quantities(p)[0]
        name = f"render_{role}_{cid}.png"
        figures.render_side_by_side(tmp / name, ev.x[0], ev.nets[0], q["output"],
                                    A["fields"][cid], title=f"{role} withheld: {cid}")
        out.append(name)
    rec["renders"]["files"] = out
    return out
