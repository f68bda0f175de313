"""foamsim: spring-network and FEM simulators of Foambot collectives.

Errors in user input print one line ``foamsim: error: ...`` and exit with status 2; a solver
that finds no verified equilibrium exits with status 3. Nothing is written on failure.
"""
from __future__ import annotations

import argparse
import sys
import warnings

EXIT_INPUT, EXIT_CONVERGENCE = 2, 3


def _common(p, *, schedule=False):
    p.add_argument("--layout", default="single",
                   help="single | hex7 | sheet:CxR | CSV file of centres (x,y in lattice units)")
    p.add_argument("--params", default=None, help="parameter TOML (default: built-in defaults)")
    p.add_argument("--solver", default="fast", choices=["fast", "trf"],
                   help="fast: our Newton solver (default); trf: the paper's least_squares TRF")
    p.add_argument("--sleeve", action="store_true", help="add the compliant sleeve")


def cmd_solve(a) -> int:
    from spring_model import (load_params, network_for, parse_layout, parse_setpoints,
                              sensor_readings, solve_equilibrium)
    from spring_model.io import atomic_write_text, to_json
    from spring_model.report import equilibrium_record
    params = load_params(a.params)
    layout = parse_layout(a.layout)
    levels = parse_setpoints(a.setpoints, layout)
    net = network_for(layout, params, levels, sleeve=a.sleeve)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = solve_equilibrium(net, levels, params, solver=a.solver)
    for w in caught:
        print(f"foamsim: warning: {w.message}", file=sys.stderr)
    rec = equilibrium_record(net, levels, res, sensor_readings(res.x, net, levels, params))
    atomic_write_text(a.out, to_json(rec))
    print(f"solve: {layout.n_modules} modules, {res.solver}, {res.iterations} iterations, "
          f"{res.seconds * 1e3:.1f} ms, max|dE/dx| = {res.gradient_norm:.2e} N, "
          f"in_regime = {res.in_regime} -> {a.out}")
    return 0


def cmd_simulate(a) -> int:
    import numpy as np
    from spring_model import load_params, network_for, parse_layout, parse_setpoints
    from spring_model.actuation import log_csv_text, read_schedule, simulate
    from spring_model.io import staged_dir
    params = load_params(a.params)
    layout = parse_layout(a.layout)
    levels = parse_setpoints(a.initial, layout)
    sched = read_schedule(a.schedule, layout.n_modules)
    net = network_for(layout, params, levels, sleeve=a.sleeve)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        log = simulate(net, params, levels, sched, a.duration, solver=a.solver, progress=True)
    with staged_dir(a.out) as tmp:
        (tmp / "sensor_log.csv").write_text(log_csv_text(log))
        np.savez_compressed(tmp / "sensor_log.npz", time=log.time, levels=log.levels,
                            output=log.output, membrane_strain=log.membrane_strain)
    print(f"simulate: {len(log.time)} steps, solves {log.solve_seconds:.2f} s -> "
          f"{a.out}/sensor_log.csv, sensor_log.npz")
    return 0


def cmd_params(a) -> int:
    from spring_model.params import default_params_text
    sys.stdout.write(default_params_text())
    return 0


def cmd_bench(a) -> int:
    from spring_model.bench import main as bench_main
    return bench_main(a)


def cmd_loadcell(a) -> int:
    """Virtual Fig. 2e: a module between a wall and a load cell, k per level; a membrane."""
    from spring_model.io import staged_dir, to_json
    from spring_model.params import load_params
    from spring_model.errors import InputError
    params = load_params(a.params)
    try:
        levels = [float(v) for v in a.levels.split(",")]
    except ValueError:
        raise InputError(f"--levels {a.levels}: expected comma-separated levels") from None
    if a.model == "spring":
        from spring_model.loadcell import loadcell_spring
        rec = loadcell_spring(levels, params, a.max_compression)
    else:
        from spring_model.layout import check_levels
        check_levels(levels, len(levels))
        import fem_reference.render  # noqa: F401  (VTK before dolfinx)
        from fem_reference.loadcell import loadcell_fem
        rec = {"model": "fem", **loadcell_fem(levels, params, max_compression=a.max_compression)}
    from spring_model.plotting import plot_loadcell
    with staged_dir(a.out) as tmp:
        (tmp / "loadcell.json").write_text(to_json(rec))
        plot_loadcell(tmp / "loadcell.png", rec)
    print(f"load cell ({a.model} model): module spring constant k against level")
    print(f"{'level':>8}{'k [N/mm]':>12}")
    for s, k in zip(rec["levels"], rec["k_module"]):
        print(f"{s:8.2f}{k:12.4f}")
    print(f"membrane k_m = {rec['k_membrane']:.4f} N/mm -> {a.out}/loadcell.json, loadcell.png")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="foamsim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("solve", help="equilibrium of a layout at given levels",
                       description="Solve one equilibrium and write its JSON record.")
    _common(p)
    p.add_argument("--setpoints", default="0.5",
                   help="LEVEL in [0, 1] | bent | file with one level per module id")
    p.add_argument("--out", required=True, help="result JSON path")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("simulate", help="actuation over time, sensor log",
                       description="Run a schedule of timed level commands from the "
                                   "equilibrium at --initial; writes sensor_log.csv/.npz.")
    _common(p)
    p.add_argument("--schedule", required=True,
                   help="CSV time_s,module,target_level (module * = all)")
    p.add_argument("--initial", default="0.0", help="initial levels: LEVEL | bent | file")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds to simulate (default: until every command is done, + 1 s)")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=cmd_simulate)

    from spring_model import consensus, main_job, validation
    main_job.add_parser(sub, "demo")
    validation.add_parser(sub)
    consensus.add_parser(sub)

    p = sub.add_parser("loadcell", help="virtual load-cell test (paper Fig. 2e): k per level",
                       description="Press a module between a wall and a load-cell plate at "
                                   "several levels (k per level) and pull a membrane (k_m), "
                                   "in the spring model or the FEM reference.")
    p.add_argument("--model", choices=["spring", "fem"], default="spring")
    p.add_argument("--levels", default="0,0.25,0.5,0.75,1", help="comma-separated levels")
    p.add_argument("--max-compression", type=float, default=4.0, help="plate travel [mm]")
    p.add_argument("--params", default=None, help="parameter TOML (default: built-in)")
    p.add_argument("--out", default="loadcell", help="output directory")
    p.set_defaults(func=cmd_loadcell)

    from fem_reference.cli import add_fem_parser   # imports no dolfinx until it runs
    add_fem_parser(sub)
    from comparisons.cli import add_parsers as add_comparison_parsers
    add_comparison_parsers(sub)                    # diagnose, surrogate
    from comparisons.bound.cli import add_parser as add_compare_parser
    add_compare_parser(sub)                        # compare (spring vs FEM bound)

    p = sub.add_parser("params", help="print the documented default parameter file",
                       description="Print the default parameters (TOML, every key documented).")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("bench", help="solver benchmark (prints a table)",
                       description="209-module sheet: fast vs trf, cold and warm; fast solver "
                                   "on 1e3, 1e4, 1e5 modules. Prints medians and peak memory.")
    p.add_argument("--sizes", default="1000,10000,100000",
                   help="comma-separated module counts for the large cold solves")
    p.add_argument("--repeats", type=int, default=5, help="repetitions for the 209 sheet")
    p.add_argument("--out", default=None, help="also write the table as JSON here")
    p.set_defaults(func=cmd_bench)
    return ap


def main(argv=None) -> int:
    from spring_model.errors import ConvergenceError, InputError
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except InputError as e:
        print(f"foamsim: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except ConvergenceError as e:
        print(f"foamsim: no verified equilibrium: {e}", file=sys.stderr)
        return EXIT_CONVERGENCE


if __name__ == "__main__":
    sys.exit(main())
