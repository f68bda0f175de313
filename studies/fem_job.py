"""One FEM configuration in its own process: ``python -m studies.fem_job SPEC OUT``.

SPEC: JSON {"config": Config fields, "h": mesh size, "params_text": parameter TOML}; a config
of family ``loadcell`` runs ``loadcell_fem`` at its levels instead (no npz).
Writes OUT.npz (deformed points, triangles, max principal strain per cell) and then OUT.json
(the fem.json record), each through a temporary file; OUT.json appearing marks success.
Exit 3 (no verified equilibrium), 2 (bad input) or 1 (anything else) with the error on
stderr otherwise.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile


def main(argv):
    spec_path, out = argv
    spec = json.loads(open(spec_path).read())
    from mpi4py import MPI
    import numpy as np
    from fem_reference.run import deformed_strain_field, run_configuration
    from fem_reference.results import fields
    from spring_model.params import params_from_dict, tomllib

    c = spec["config"]
    params = params_from_dict(tomllib.loads(spec["params_text"]), "sweep parameters")
    if c["family"] == "loadcell":        # the virtual load cell and membrane pull
        from fem_reference.loadcell import loadcell_fem
        rec = loadcell_fem(np.array(c["levels"], float), params, h=float(spec["h"]),
                           comm=MPI.COMM_SELF)
        rec["config_id"] = c["id"]
        write_json(rec, out)
        return 0
    rest = c.get("sleeve_rest") or c["levels"]
    rec, model = run_configuration(c["layout"], np.array(c["levels"], float),
                                   sleeve=bool(c["sleeve"]), h=float(spec["h"]),
                                   comm=MPI.COMM_SELF,
                                   sleeve_rest_level=np.array(rest, float) if c["sleeve"] else None)
    emax = [f for f in fields(model) if f.name == "max_principal_strain"][0]
    pts, tris, vals = deformed_strain_field(model, emax)
    d = os.path.dirname(out)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=os.path.basename(out) + ".", suffix=".tmp.npz")
    os.close(fd)
    np.savez_compressed(tmp, points=pts, triangles=tris, max_principal_strain=vals)
    os.replace(tmp, out + ".npz")
    rec["config_id"] = c["id"]
    write_json(rec, out)
    return 0


def write_json(rec, out):
    """OUT.json through a temporary file: its appearance marks the job's success."""
    import numpy as np
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(out), prefix=os.path.basename(out) + ".",
                               suffix=".tmp.json")
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(rec, indent=1,
                           default=lambda o: o.tolist() if isinstance(o, np.ndarray) else
                           o.item()) + "\n")
    os.replace(tmp, out + ".json")


def run_job(job, argv) -> None:
    """Exit with ``job(argv)``'s status; any error as one line on stderr (for the sweep's
    failure table) and exit 3 (no verified equilibrium), 2 (bad input) or 1."""
    from spring_model.errors import ConvergenceError, InputError
    try:
        sys.exit(job(argv))
    except Exception as e:
        print(f"{type(e).__name__}: {' '.join(str(e).split())}", file=sys.stderr)
        sys.exit(3 if isinstance(e, ConvergenceError) else 2 if isinstance(e, InputError) else 1)


if __name__ == "__main__":
    run_job(main, sys.argv[1:])
