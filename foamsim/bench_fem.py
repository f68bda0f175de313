"""Benchmark: the 7-module cluster at the default mesh, 1 and 2 MPI ranks.

    python -m foamsim.bench_fem [--level 0.5] [--mesh-size 1.0] [--sleeve]

Prints dofs, wall-clock seconds of ``run_configuration`` (setup + all load steps +
post-processing; the mesh comes from the cache and forms from the FFCx cache, both warmed
by a first untimed run), and the 2-rank speed-up. Target: <= 60 s on 2 cores.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np


def _run(level, h, sleeve):
    from mpi4py import MPI
    from fem_reference.run import run_configuration
    MPI.COMM_WORLD.Barrier()
    t = time.perf_counter()
    rec, _ = run_configuration("hex7", np.full(7, level), h=h, sleeve=sleeve)
    sec = MPI.COMM_WORLD.allreduce(time.perf_counter() - t, op=MPI.MAX)
    return rec, sec


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m foamsim.bench_fem")
    ap.add_argument("--level", type=float, default=0.5)
    ap.add_argument("--mesh-size", type=float, default=1.0)
    ap.add_argument("--sleeve", action="store_true")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        rec, sec = _run(a.level, a.mesh_size, a.sleeve)
        from mpi4py import MPI
        if MPI.COMM_WORLD.rank == 0:
            with open(a.child, "w") as f:
                json.dump({"seconds": sec, "dofs": rec["dofs"], "steps": rec["load_steps"]}, f)
        return 0
    _run(a.level, a.mesh_size, a.sleeve)               # warm the mesh and form caches
    rec, s1 = _run(a.level, a.mesh_size, a.sleeve)
    print(f"hex7 level {a.level} h {a.mesh_size} mm{' +sleeve' if a.sleeve else ''}: "
          f"{rec['dofs']} dofs, {rec['load_steps']} load steps, "
          f"{rec['newton_iterations']} Newton iterations")
    print(f"1 rank : {s1:.1f} s")
    mpirun = shutil.which("mpirun")
    if not mpirun:
        print("2 ranks: mpirun not found")
        return 1
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "bench.json")
        cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
               "-m", "mpi4py", "-m", "foamsim.bench_fem", "--level", str(a.level),
               "--mesh-size", str(a.mesh_size), "--child", out] + (["--sleeve"] if a.sleeve else [])
        # pass Python's snapshot of the environment: the C environment of this (MPI
        # singleton) process holds Open MPI variables that make a nested mpirun fail
        p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
        if p.returncode:
            print(f"2 ranks: failed (exit {p.returncode}): {(p.stderr or p.stdout).strip()[-500:]}")
            return 1
        r2 = json.load(open(out))
    print(f"2 ranks: {r2['seconds']:.1f} s, speed-up {s1 / r2['seconds']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
