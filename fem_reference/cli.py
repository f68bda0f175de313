"""``foamsim fem``: run the FEM reference on a layout and write fem.json, XDMF and a PNG.

Wiring (done in foamsim_cli.py by its owner)::

    from fem_reference.cli import add_fem_parser, run_fem
    add_fem_parser(subparsers)          # adds the "fem" sub-command, sets func=run_fem

Exit status: 0 on success; 2 with a one-line ``foamsim fem: error: ...`` on bad input, a
failed mesh or a Newton that fails after step cutting (naming the load step and the levels
reached); no result files are written then.
"""
from __future__ import annotations

import sys


def add_fem_parser(subparsers):
    p = subparsers.add_parser(
        "fem", help="2D hyperelastic FEM reference (dolfinx)",
        description="Inflate a collective in the plane-strain FEM reference and write "
                    "fem.json, fem.xdmf/.h5 and fem_strain.png into --out.")
    p.add_argument("--layout", required=True, help="single | hex7 | sheet:CxR | FILE")
    p.add_argument("--setpoints", required=True, help="LEVEL | bent | FILE")
    p.add_argument("--sleeve", action="store_true", help="add the compliant sleeve")
    p.add_argument("--mesh-size", type=float, default=None, metavar="H",
                   help="mesh size [mm] (default 1.0; 0.35 H at the contact patches)")
    p.add_argument("--params", default=None, metavar="FILE", help="parameter TOML file")
    p.add_argument("--no-png", action="store_true", help="skip the PNG")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run_fem)
    return p


def run_fem(args) -> int:
    """Run ``foamsim fem``; returns the exit status."""
    if not getattr(args, "no_png", False):
        import fem_reference.render  # noqa: F401  (pyvista/VTK before dolfinx)
    from mpi4py import MPI
    from spring_model.errors import ConvergenceError, InputError
    from spring_model.layout import parse_layout, parse_setpoints
    from spring_model.params import load_params
    from .run import DEFAULT_H, run_configuration, write_outputs
    comm = MPI.COMM_WORLD
    try:
        params = load_params(args.params)
        layout = parse_layout(args.layout)
        levels = parse_setpoints(args.setpoints, layout)
        h = DEFAULT_H if args.mesh_size is None else args.mesh_size
        rec, model = run_configuration(layout, levels, sleeve=args.sleeve, h=h, params=params,
                                       comm=comm)
        write_outputs(rec, model, args.out, png=not getattr(args, "no_png", False))
    except (InputError, ConvergenceError) as e:
        if comm.rank == 0:
            print(f"foamsim fem: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    if comm.rank == 0:
        ok = "" if rec["overlap_valid"] else f" (INVALID: membranes overlap by {rec['max_overlap']:.3g} mm)"
        print(f"fem: {rec['layout']}, {rec['dofs']} dofs, {rec['load_steps']} load steps, "
              f"{rec['seconds']:.1f} s, max overlap {rec['max_overlap']:.3g} mm{ok} -> {args.out}")
    return 0


def main(argv=None) -> int:   # ``python -m fem_reference.cli fem ...`` until foamsim wires it
    import argparse
    ap = argparse.ArgumentParser(prog="foamsim")
    sub = ap.add_subparsers(dest="command", required=True)
    add_fem_parser(sub)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
