"""Transitional: ``foamsim fem`` lives in ``foamsim.cli`` / ``foamsim.commands``.

Kept only for ``tests/fem_reference/test_fem_cli_outputs.py`` (owned elsewhere), which calls
``add_fem_parser`` and ``run_fem``; remove this module once that test uses
``foamsim.cli.main``. It is the one library module that imports the application package
(``tests/test_layers.py`` lists it as the exception), and it keeps that test's old prefix
``foamsim fem: error:``; the command line itself prints ``foamsim: error:``.
"""
from __future__ import annotations

import sys


def add_fem_parser(subparsers):
    p = subparsers.add_parser("fem", help="2D hyperelastic FEM reference (dolfinx)")
    p.add_argument("--layout", required=True)
    p.add_argument("--setpoints", required=True)
    p.add_argument("--sleeve", action="store_true")
    p.add_argument("--mesh-size", type=float, default=None)
    p.add_argument("--params", default=None)
    p.add_argument("--no-png", action="store_true")
    p.add_argument("--allow-large", action="store_true")
    p.add_argument("--out", required=True)
    p.set_defaults(func=run_fem)
    return p


def run_fem(args) -> int:
    """Run ``foamsim fem`` with parsed ``args``; 0, or 2 / 3 with one line on stderr."""
    from foamsim import cli
    from foamsim.commands import cmd_fem
    from spring_model.errors import ConvergenceError, InputError
    try:
        return cmd_fem(args)
    except InputError as e:
        status, msg = cli.EXIT_INPUT, str(e)
    except ConvergenceError as e:
        status, msg = cli.EXIT_CONVERGENCE, f"no verified equilibrium: {e}"
    if cli._rank0():
        print(f"foamsim fem: error: {' '.join(msg.split())}", file=sys.stderr)
    return status
