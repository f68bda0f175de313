"""Two MPI ranks give the serial answer to 1e-10 (on dolfinx 0.5.2 and 0.9 alike: 0.9 needs
the shared-facet ghosting of ``compat.model_to_mesh`` for the sensor arcs' dS integrals)."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np

from fem_reference.run import run_configuration

import pytest

CASES = {"hex7": ("hex7", [0.5, 0.8, 0.3, 0.6, 0.4, 0.6, 0.3], False),
         "sleeve_contact": ("sheet:2x1", [0.3, 0.5], True)}
SCRIPT = """
import json, sys
import numpy as np
from mpi4py import MPI
from fem_reference.run import run_configuration
rec, model = run_configuration(%r, np.array(%r), h=1.5, sleeve=%r)
if MPI.COMM_WORLD.rank == 0:
    open(sys.argv[1], "w").write(json.dumps(rec))
"""


def _flat(rec):
    out = []
    for m in rec["modules"]:
        out += [m["pressure"] * 1e3, m["radius"], *m["center"]]
        for s in m["sensors"]:
            out += [s["membrane_strain"], s["hoop_force"], s["contact_force"]]
    return np.array(out)


@pytest.mark.parametrize("case", sorted(CASES))
def test_two_ranks_equal_serial(tmp_path, case):
    layout, levels, sleeve = CASES[case]
    mpirun = shutil.which("mpirun")
    assert mpirun, "mpirun not found: install openmpi-bin (it comes with python3-dolfinx)"
    script = tmp_path / "run.py"
    script.write_text(SCRIPT % (layout, levels, sleeve))
    out = tmp_path / "fem2.json"
    env = dict(os.environ)
    cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, "-m",
           "mpi4py", str(script), str(out)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    par = json.loads(out.read_text())
    assert par["ranks"] == 2
    ser, _ = run_configuration(layout, np.array(levels), h=1.5, sleeve=sleeve)
    assert ser["dofs"] == par["dofs"]
    d = np.abs(_flat(ser) - _flat(par)).max()
    print(f"max |serial - 2 ranks| = {d:.2e}")
    assert d < 1e-10
    assert abs(ser["max_overlap"] - par["max_overlap"]) < 1e-10
