"""One solve of the reference-uncertainty study (``uncertainty``) in its own process:
``python -m studies.uncertainty_job SPEC OUT``.

SPEC: JSON {"config": Config fields, "variant": Variant fields}; writes OUT.json (the fem.json
record plus "variant") through a temporary file. Exit 3 (no verified equilibrium), 2 (bad
input) or 1 (anything else) with the error on stderr otherwise.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from .fem_job import run_job, write_json
from comparisons.bound.uncertainty import H, Variant


def solve_variant(config: dict, variant: Variant) -> dict:
    """The FEM record of ``config`` (Config fields) with ``variant``'s inputs; the same steps
    as ``fem_reference.run.run_configuration`` (contact with a sleeve; without one, solved
    again with contact if the membranes overlap), with the mesh and penalty inputs open."""
    from mpi4py import MPI
    from fem_reference.contact import KAPPA, Contact
    from fem_reference.hardware import SleeveFabric
    from fem_reference.material import Material
    from fem_reference.run import build_model, record
    from spring_model.layout import parse_layout
    t0 = time.perf_counter()
    s = np.array(config["levels"], float)
    rest = config.get("sleeve_rest") or config["levels"]

    def solve(contact):
        m = build_model(parse_layout(config["layout"]), sleeve=bool(config["sleeve"]),
                        h=variant.h or H, comm=MPI.COMM_SELF, material=Material(**dict(variant.material)),
                        fabric=SleeveFabric(**dict(variant.fabric)), contact=contact,
                        sleeve_rest_level=np.array(rest, float) if config["sleeve"] else None,
                        **dict(variant.mesh))
        if m.contact is not None and variant.kappa_factor != 1.0:
            m.contact = Contact(m, kappa=KAPPA * variant.kappa_factor)
        steps, its = m.solve(s)
        return record(m, s, steps=steps, iterations=its, seconds=0.0), m

    rec, model = solve(None)
    if model.contact is None and not rec["overlap_valid"]:
        rec, model = solve(True)
    rec["seconds"] = time.perf_counter() - t0
    rec["config_id"], rec["variant"] = config["id"], variant.label
    return rec


def _job_main(argv) -> int:
    spec_path, out = argv
    spec = json.loads(Path(spec_path).read_text())
    v = spec["variant"]
    variant = Variant(**{k: tuple(tuple(p) for p in v[k]) if k in ("material", "fabric", "mesh")
                         else v[k] for k in v})
    write_json(solve_variant(spec["config"], variant), out)
    return 0


if __name__ == "__main__":
    run_job(_job_main, sys.argv[1:])
