"""foamsim: spring-network and FEM simulators of Foambot collectives.

The command line (``foamsim COMMAND ...``): the argument tree and the one place where errors
become exit statuses. Every failure prints one line ``foamsim: error: ...`` on stderr and no
traceback; nothing is written at the output locations then.

    0    success
    1    any other failure (an FEM run that crashed, a full disk, an internal error)
    2    bad input (arguments, files, limits), refused before computing
    3    a solve found no verified equilibrium (spring model, FEM, compare)
    130  interrupted by SIGINT (Ctrl-C)
    143  terminated by SIGTERM

Set ``FOAMSIM_TRACEBACK=1`` to see the traceback of an internal error.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
import time

from spring_model.errors import ConvergenceError, InputError
from spring_model.equilibrium import LARGE_SHEET_MODULES

from .options import parent
from .runtime import is_rank0, mpi_ranks

EXIT_FAILURE, EXIT_INPUT, EXIT_CONVERGENCE = 1, 2, 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
RANK_EXIT_DELAY = 1.0   # [s] a failing rank other than 0 waits this long before it exits


class Terminated(BaseException):
    """SIGTERM, raised where the process is so that ``finally`` blocks (staging directories,
    worker processes) run before it exits."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse, with its errors raised as InputError (one line, the shared mapping)."""

    def error(self, message):
        # "argument --workers: '0': expected ..." -> "--workers 0: expected ..."
        m = re.fullmatch(r"argument ([^:]+): '(.*)': (expected .*)", message, flags=re.S)
        if m:
            message = f"{m.group(1).split('/')[0]} {m.group(2)}: {m.group(3)}"
        raise InputError(message)


# --------------------------------------------------------------------------- argument types
def _type(fn, name):
    def conv(text):
        try:
            return fn(text)
        except InputError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    conv.__name__ = name
    return conv


def finite_float(lo=None, hi=None, *, lo_open=False, what="a number"):
    """argparse type: a finite float in [lo, hi] (``lo_open``: > lo)."""
    def fn(text):
        try:
            v = float(text)
        except ValueError:
            raise InputError(f"{text!r}: expected {what}") from None
        bad = (not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo))
               or (hi is not None and v > hi))
        if bad:
            rng = ("" if lo is None and hi is None else
                   f" in {'(' if lo_open else '['}{'-inf' if lo is None else f'{lo:g}'}, "
                   f"{'inf' if hi is None else f'{hi:g}'}]")
            raise InputError(f"{text!r}: expected {what}, finite{rng}")
        return v
    return _type(fn, "number")


def bounded_int(lo, hi=None, *, what="an integer"):
    def fn(text):
        try:
            v = int(text)
        except ValueError:
            raise InputError(f"{text!r}: expected {what}") from None
        if v < lo or (hi is not None and v > hi):
            raise InputError(f"{text!r}: expected {what} in [{lo}, "
                             f"{'inf' if hi is None else hi}]")
        return v
    return _type(fn, "integer")


def int_list(lo, hi, *, what="integers"):
    def fn(text):
        parts = [p.strip() for p in text.split(",")]
        try:
            vals = [int(p) for p in parts]
        except ValueError:
            raise InputError(f"{text!r}: expected comma-separated {what}") from None
        bad = [v for v in vals if not lo <= v <= hi]
        if bad or not vals:
            raise InputError(f"{text!r}: expected comma-separated {what} in [{lo}, {hi}]")
        return vals
    return _type(fn, "list")


def _models_fn(text):
    from spring_model.params import MODELS
    vals = tuple(dict.fromkeys(p.strip() for p in text.split(",")))
    if not vals or any(v not in MODELS for v in vals):
        raise InputError(f"{text!r}: expected comma-separated module models from "
                         f"{', '.join(MODELS)}")
    return vals


_models = _type(_models_fn, "list")


def non_empty(what):
    def fn(text):
        if not text.strip():
            raise InputError(f"{text!r}: expected {what}")
        return text
    return _type(fn, "text")


# --------------------------------------------------------------------------- shared options
SEED_TYPE = bounded_int(0, 2 ** 63 - 1, what="a seed (integer >= 0)")
MESH_SIZE_TYPE = finite_float(0.05, 2.0, what="a mesh size [mm]")
WORKERS_TYPE = bounded_int(1, 64, what="a number of processes")

# Options of several subcommands, each defined once as a parent parser; a subcommand's --help
# lists its parents' options first. A required option stays a subcommand's own where another
# required one comes before it (the missing-arguments message names them in that order).
LAYOUT = parent("--layout", default="single", type=non_empty("a layout"),
                help="single | hex7 | sheet:CxR | CSV file of centres (x,y in lattice units)")
LAYOUT.add_argument("--params", default=None, help="parameter TOML (default: built-in defaults)")
SOLVER = parent("--solver", default="fast", choices=["fast", "trf"],
                help="fast: our Newton solver (default); trf: the paper's least_squares TRF")
SOLVER_PETSC = parent("--solver", default="fast", choices=["fast", "trf", "petsc"],
                      help="fast: our Newton solver (default); trf: the paper's "
                           "least_squares TRF; petsc: the fast solver's logic on distributed "
                           "PETSc objects (used by default under mpirun -n N > 1)")
SLEEVE = parent("--sleeve", action="store_true", help="add the compliant sleeve")
ALLOW_LARGE = parent("--allow-large", action="store_true",
                     help="lift the size limits (modules, time steps, trials; docs/cli.md, Limits)")
PARAMS = parent("--params", default=None, help="parameter TOML (default: built-in)")
PARAMS_FILE = parent("--params", default=None, metavar="FILE", help="parameter TOML")
PROTOCOL = parent("--protocol", default="validation7", help="validation7 | protocol TOML")
OUT_DIR = parent("--out", required=True, help="output directory")
NO_RENDER = parent("--no-render", action="store_true", help="skip the pyvista renders")


def _dask(workers_help: str, scheduler_help: str) -> argparse.ArgumentParser:
    """--workers and --scheduler of a Dask sweep, with the subcommand's help texts."""
    p = parent("--workers", type=WORKERS_TYPE, default=2, help=workers_help)
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help=scheduler_help)
    return p


# --------------------------------------------------------------------------- the parser
def build_parser() -> ArgumentParser:
    from . import commands as c
    ap = ArgumentParser(prog="foamsim", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("solve", help="equilibrium of a layout at given levels",
                       description="Solve one equilibrium and write its JSON record. "
                                   "Under mpirun -n N (N > 1) the network is partitioned "
                                   "over the ranks and solved on distributed PETSc objects; "
                                   "rank 0 writes the one result.",
                       parents=[LAYOUT, SOLVER_PETSC, SLEEVE, ALLOW_LARGE])
    p.add_argument("--setpoints", default="0.5",
                   help="LEVEL in [0, 1] | bent | file with one level per module id")
    p.add_argument("--out", required=True, help="result JSON path")
    p.set_defaults(func=c.cmd_solve)

    p = sub.add_parser("simulate", help="actuation over time, sensor log",
                       description="Run a schedule of timed level commands from the "
                                   "equilibrium at --initial; writes sensor_log.csv/.npz.",
                       parents=[LAYOUT, SOLVER, SLEEVE, ALLOW_LARGE])
    p.add_argument("--schedule", required=True,
                   help="CSV time_s,module,target_level (module * = all)")
    p.add_argument("--initial", default="0.0", help="initial levels: LEVEL | bent | file")
    p.add_argument("--duration", type=finite_float(0, what="a duration [s]"), default=None,
                   help="seconds to simulate (default: until every command is done, + 1 s)")
    p.add_argument("--out", required=True, help="output directory")
    p.set_defaults(func=c.cmd_simulate)

    p = sub.add_parser(
        "demo", help="the main job: validation, consensus, FEM, a diagnosis; index.md/.html",
        description="Run the validation sequence (Fig. 4b), both consensus laws on the 209 "
                    "sheet (Fig. 5) with the alpha sweep and robustness runs, the FEM of the "
                    "sleeved hex7, the bound (compare, CI subset), one diagnosis of synthetic "
                    "logs and the spring-model demo; "
                    "write figures, data, index.md and index.html into --out.",
        parents=[PARAMS, NO_RENDER])
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.add_argument("--no-fem", action="store_true",
                   help="skip the FEM and bound sections (dolfinx)")
    p.add_argument("--no-bound", action="store_true",
                   help="skip the bound section (foamsim compare on the CI subset)")
    p.set_defaults(func=c.cmd_demo)

    p = sub.add_parser(
        "validate", help="the paper's 7-module validation sequence (Fig. 4b) and criteria",
        description="Simulate the validation protocol, evaluate the event metric for every "
                    "sensor variant and an A sweep; writes validation.json, "
                    "listener_traces.csv and figures into --out.",
        parents=[OUT_DIR, PARAMS, ALLOW_LARGE])
    p.add_argument("--no-render", action="store_true", help="skip the pyvista render")
    p.add_argument("--protocol", default="validation7",
                   help="validation7 (built in) or a protocol TOML file (see docs/experiments.md)")
    p.set_defaults(func=c.cmd_validate)

    from studies import paper_check as pc
    p = sub.add_parser(
        "paper-check", help="which reading of the paper's simulator meets its statements",
        description="Score the paper's statements on its own simulator (Sec. IV-C, V-B) over "
                    "a seeded design of the mechanical parameters, every compression reading, "
                    "weighting and A in [0, 3]; writes paper_check.json and figures into --out.",
        parents=[OUT_DIR])
    p.add_argument("--params", default=None, help="base parameter TOML (default: built-in)")
    p.add_argument("--points", type=bounded_int(1, 5000, what="a number of design points"),
                   default=300, help="Latin-hypercube design points (default 300)")
    p.add_argument("--refine", type=bounded_int(0, 500, what="a number of refinement steps"),
                   default=20, help="local refinement steps per reading (default 20)")
    p.add_argument("--seed", type=SEED_TYPE, default=pc.SEED, help=f"design seed (default {pc.SEED})")
    p.add_argument("--no-consensus", action="store_true",
                   help="skip statements (e), (f) (the consensus runs of the best points)")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="reuse an earlier run's paper_check.json (design, refinement, "
                        "consensus); recompute only what it lacks and the figures")
    p.set_defaults(func=c.cmd_paper_check)

    from spring_model.consensus import MAX_ITERATIONS, SEED
    p = sub.add_parser(
        "consensus", help="strain consensus on the bent sheet (Fig. 5), alpha sweep, robustness",
        description="Run the communication (Eq. 2) and proprioceptive (Eq. 3) laws on the bent "
                    "sheet; writes consensus.json, Fig. 5b/5c plots, pyvista renders, and the "
                    "alpha sweep and robustness results into --out.",
        parents=[OUT_DIR, PARAMS, NO_RENDER,
                 _dask("alpha sweep and robustness runs: process workers of a local Dask "
                       "cluster (default 2; 1 runs them in-process)",
                       "run the sweeps on this running Dask scheduler instead"),
                 ALLOW_LARGE])
    p.add_argument("--sheet", default="19x11", help="CxR sheet size (default 19x11)")
    p.add_argument("--max-iterations", type=bounded_int(1, what="an iteration cap"),
                   default=MAX_ITERATIONS,
                   help=f"iteration cap per law (default {MAX_ITERATIONS})")
    p.add_argument("--seed", type=SEED_TYPE, default=SEED, help=f"RNG seed (default {SEED})")
    p.add_argument("--no-sweep", action="store_true", help="skip the alpha sweep")
    p.add_argument("--no-robustness", action="store_true", help="skip the robustness runs")
    p.set_defaults(func=c.cmd_consensus)

    p = sub.add_parser("loadcell", help="virtual load-cell test (paper Fig. 2e): k per level",
                       description="Press a module between a wall and a load-cell plate at "
                                   "several levels (k per level) and pull a membrane (k_m), "
                                   "in the spring model or the FEM reference.",
                       parents=[PARAMS, ALLOW_LARGE])
    p.add_argument("--model", choices=["spring", "fem"], default="spring",
                   help="spring: the reduced model of the parameter file (its [module] model, "
                        "spring or pneumatic); fem: the FEM reference")
    p.add_argument("--levels", default="0,0.25,0.5,0.75,1", help="comma-separated levels")
    p.add_argument("--max-compression", type=finite_float(0, lo_open=True, what="a travel [mm]"),
                   default=4.0, help="plate travel [mm]")
    p.add_argument("--out", default="loadcell", help="output directory")
    p.set_defaults(func=c.cmd_loadcell)

    p = sub.add_parser(
        "fem", help="2D hyperelastic FEM reference (dolfinx)",
        description="Inflate a collective in the plane-strain FEM reference and write "
                    "fem.json, fem.xdmf/.h5 and fem_strain.png into --out.",
        parents=[SLEEVE, ALLOW_LARGE])
    p.add_argument("--layout", required=True, type=non_empty("a layout"),
                   help="single | hex7 | sheet:CxR | FILE")
    p.add_argument("--setpoints", required=True, help="LEVEL | bent | FILE")
    p.add_argument("--mesh-size", type=MESH_SIZE_TYPE, default=None, metavar="H",
                   help="mesh size [mm] in [0.05, 2] (default 1.0; 0.35 H at the contact patches)")
    p.add_argument("--no-png", action="store_true", help="skip the PNG")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=c.cmd_fem)

    p = sub.add_parser(
        "diagnose", help="diagnose the sim-to-real gap in sensor logs",
        description="Localise the gap between measured sensor logs and the simulated "
                    "protocol, attribute it to catalogued effects by leave-one-trial-out "
                    "forward selection, and write diagnosis.json and PNGs into --out.",
        parents=[PROTOCOL, PARAMS_FILE])
    p.add_argument("--data", required=True, metavar="FILE",
                   help="CSV trial,time_s,module,sensor,resistance (>= 2 trials)")
    p.add_argument("--effects", default="all",
                   help="candidate effects: all (default) or a comma-separated subset")
    p.add_argument("--refit", default="all",
                   help="simulator parameters the diagnosis may refit: all (default), none, "
                        "or a comma-separated subset of k_internal_min,k_internal_max,"
                        "k_membrane,sleeve_stiffness,A,compression")
    p.add_argument("--no-structure", action="store_true",
                   help="leave out the quasi-static structural term (a per-channel quadratic in "
                        "the active module's level) from the candidates")
    p.add_argument("--structure-tie", default="none", choices=["none", "mirror"],
                   help="mirror: sensors the cluster's mirror symmetry maps onto each other "
                        "share the structural term's coefficients")
    p.add_argument("--no-png", action="store_true", help="skip the PNGs")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=c.cmd_diagnose)

    p = sub.add_parser(
        "surrogate", help="SYNTHETIC hardware-like sensor logs (simulator + effects + noise)",
        description="Write a synthetic data set in the measured-log CSV format: the "
                    "simulator plus chosen effects (seeded-random or --set parameters), "
                    "per-sensor R0 offsets, white and AR(1) noise; sensor 4 left out.",
        parents=[PROTOCOL, PARAMS_FILE,
                 _dask("with --fem-base: local Dask workers for missing FEM states",
                       "with --fem-base: compute missing FEM states on this running Dask "
                       "scheduler"),
                 ALLOW_LARGE])
    p.add_argument("--effects", default="none",
                   help="none | comma-separated: drift,leak,transient,relaxation,"
                        "hysteresis,gain")
    p.add_argument("--seed", type=SEED_TYPE, default=0)
    p.add_argument("--trials", type=bounded_int(2, what="a number of trials"), default=3)
    p.add_argument("--noise", type=finite_float(0, what="a noise sd"), default=0.5,
                   help="white noise sd [%% of R0]")
    p.add_argument("--ar-noise", type=finite_float(0, what="a noise sd"), default=0.0,
                   help="AR(1) noise stationary sd [%% of R0]")
    p.add_argument("--ar-rho", type=finite_float(0, what="an AR(1) coefficient"), default=0.9,
                   help="AR(1) coefficient in [0, 1)")
    p.add_argument("--scale-factor", type=finite_float(0, lo_open=True, what="a scale factor"),
                   default=1.0,
                   help="x the paper's processing scale (100 / simulated output at rest), > 0")
    p.add_argument("--sample-dt", type=finite_float(0, what="a sample step"), default=0.0,
                   help="a logger clock of its own: samples every SAMPLE_DT s from a random "
                        "start (0: the simulator's steps)")
    p.add_argument("--clock-jitter", type=finite_float(0, what="a clock jitter"), default=0.0,
                   help="sd of each sample time [s], < SAMPLE_DT / 6")
    p.add_argument("--drift-form", default="exponential", choices=["exponential", "linear"])
    p.add_argument("--leak-exponent", type=finite_float(0, lo_open=True, what="an exponent"),
                   default=1.0, help="leak ds/dt = -lambda s**exponent, exponent > 0")
    p.add_argument("--set", action="append", default=[], metavar="EFFECT.PARAM=VALUE",
                   help="fix a true parameter, e.g. leak.lambda_per_s=0.01 (repeatable)")
    p.add_argument("--effect-trials", default=None, metavar="K[,K...]",
                   help="only these trials get the effects (the others the bare simulator)")
    p.add_argument("--draw-params", action="store_true",
                   help="a wrong base: draw the simulator's parameters off --params first "
                        "(docs/diagnosis.md, test bed (a))")
    p.add_argument("--param-range", default="0.7,1.4", metavar="LO,HI",
                   help="with --draw-params: k_internal_min/max, k_membrane, A, sleeve "
                        "stiffness each x U(LO, HI) (default 0.7,1.4)")
    p.add_argument("--rest-length-range", type=finite_float(0, what="a relative range"),
                   default=0.05, metavar="R",
                   help="with --draw-params: membrane_rest_length x U(1-R, 1+R), 0 <= R < 1")
    p.add_argument("--compressions", default="vector,magnitude,squeeze", metavar="LIST",
                   help="with --draw-params: the compression readings drawn among")
    p.add_argument("--fem-base", action="store_true",
                   help="the FEM reference as the base instead of the simulator: the "
                        "protocol run quasi-statically through the FEM (docs/diagnosis.md, "
                        "test bed (b); 9 FEM states, from the result cache or computed, "
                        "~20-40 min cold)")
    p.add_argument("--truth", default=None, metavar="FILE",
                   help="also write the truth as JSON here")
    p.add_argument("--pressure-out", default=None, metavar="FILE",
                   help="also write every module's pressure sensor (gauge kPa, the "
                        "simulator's, no noise) as CSV here (pneumatic model)")
    p.add_argument("--out", required=True, metavar="FILE", help="output CSV")
    p.set_defaults(func=c.cmd_surrogate)

    p = sub.add_parser("compare", help="bound the spring model's sensor error against the FEM",
                       description="Run the FEM sweep over the envelope (cached); for each "
                                   "family withheld in turn, calibrate the spring model on the "
                                   "other families and report its error on the withheld one.",
                       parents=[_dask("FEM runs at once: process workers of the local Dask "
                                      "cluster (default 2)",
                                      "run the FEM sweep on this running Dask scheduler (e.g. "
                                      "tcp://host:8786) instead of a local cluster")])
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--subset", default="full", choices=["full", "ci"],
                   help="full: the 39-configuration envelope in 5 families (default); "
                        "ci: 6 small ones, at least one per family")
    p.add_argument("--mesh-size", type=MESH_SIZE_TYPE, default=1.0, metavar="H",
                   help="FEM mesh size [mm] in [0.05, 2] (default 1.0)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="FEM result cache (default $FOAMSIM_FEM_CACHE or "
                        "~/.cache/foamsim/fem_results)")
    p.add_argument("--params", default=None, metavar="FILE",
                   help="spring-model parameter TOML, the start of the calibration "
                        "(default: built-in defaults; the FEM takes none)")
    p.add_argument("--model", default=None, choices=["spring", "pneumatic"],
                   help="the reduced model to calibrate and bound (default: the parameter "
                        "file's [module] model)")
    p.add_argument("--no-renders", action="store_true", help="skip the pyvista renders")
    p.set_defaults(func=c.cmd_compare)

    p = sub.add_parser("params", help="print the documented default parameter file",
                       description="Print the default parameters (TOML, every key documented), "
                                   "or a shipped preset (usable by name in --params).")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="print the preset NAME instead (see spring_model/presets)")
    p.set_defaults(func=c.cmd_params)

    p = sub.add_parser("bench", help="solver benchmark (prints a table)",
                       description="209-module sheet: fast vs trf, cold and warm; fast solver "
                                   "on 1e3, 1e4, 1e5 modules. Prints medians and peak memory.")
    p.add_argument("--sizes", default="1000,10000,100000",
                   type=int_list(1, 1_100_000, what="module counts"),
                   help="comma-separated module counts for the large cold solves "
                        "(each in [1, 1100000])")
    p.add_argument("--repeats", type=bounded_int(1, 1000, what="a repeat count"), default=5,
                   help="repetitions for the 209 sheet")
    p.add_argument("--timeout", type=finite_float(1, what="a time [s]"), default=3600.0,
                   help="seconds before a large-size worker is stopped and reported")
    p.add_argument("--backend", choices=("cholmod", "superlu", "amg", "petsc"), default=None,
                   help="linear algebra of the large cold solves (default: what "
                        "solve_equilibrium takes: CHOLMOD if installed, else SuperLU, and "
                        f"from {LARGE_SHEET_MODULES} modules the distributed solver on one "
                        "rank if petsc4py is installed; petsc: that solver at every size; "
                        "amg: the serial solver with a PETSc GAMG preconditioner and a "
                        "MUMPS-inertia certificate)")
    p.add_argument("--models", default=("spring", "pneumatic"), type=_models,
                   help="comma-separated module models, a row per model (default "
                        "spring,pneumatic)")
    p.add_argument("--out", default=None, help="also write the table as JSON here")
    p.set_defaults(func=c.cmd_bench)
    return ap


def subcommands(parser: argparse.ArgumentParser | None = None) -> dict:
    """{name: subparser} of the parser (for the tests and the docs)."""
    parser = parser or build_parser()
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


# --------------------------------------------------------------------------- errors -> exit
def _fail(message: str, status: int) -> int:
    if is_rank0():
        line = " ".join(str(message).split()) or "(no message)"
        try:
            sys.stderr.write(f"foamsim: error: {line}\n")
            sys.stderr.flush()
        except OSError:
            pass
    elif mpi_ranks() > 1:
        # mpirun ends the job when a rank exits non-zero, which can kill rank 0 before its
        # line is out (seen once on Debian 13's Open MPI 5): the other ranks exit later
        time.sleep(RANK_EXIT_DELAY)
    return status


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv=None) -> int:
    """Run ``foamsim`` with ``argv`` (default sys.argv[1:]); returns the exit status."""
    def command():
        args = build_parser().parse_args(argv)
        return args.func(args)
    return guarded(command)


def guarded(command) -> int:
    """``command()`` (it returns an exit status) under the command line's one mapping of
    errors to a line on stderr and an exit status (docs/cli.md, "Exit status and errors"); SIGTERM raises
    ``Terminated`` meanwhile. Used by ``main`` and by the ``python -m foamsim.X`` tools."""
    old = None
    try:
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:          # not the main thread: leave signals alone
        pass
    try:
        status = command()
        sys.stdout.flush()
        return status
    except InputError as e:
        return _fail(e, EXIT_INPUT)
    except ConvergenceError as e:
        return _fail(f"no verified equilibrium: {e}", EXIT_CONVERGENCE)
    except KeyboardInterrupt:
        return _fail("interrupted (SIGINT); nothing written", EXIT_SIGINT)
    except Terminated:
        return _fail("terminated (SIGTERM); nothing written", EXIT_SIGTERM)
    except MemoryError:
        return _fail("out of memory; try a smaller problem", EXIT_FAILURE)
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        if e.filename is None and getattr(sys.stdout, "closed", False) is False:
            where = "writing output: "
        _quiet_stdout()
        return _fail(f"{where}{e.strerror or e}", EXIT_FAILURE)
    except Exception as e:      # a bug or an unexpected failure: one line, status 1
        if os.environ.get("FOAMSIM_TRACEBACK"):
            import traceback
            traceback.print_exc()
        return _fail(f"{type(e).__name__}: {e}", EXIT_FAILURE)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _quiet_stdout():
    """After a failed write to stdout (a full device, a closed pipe), point it at /dev/null
    so that the interpreter's final flush does not print a second error."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
