"""Benchmark of the FEM reference (hex7 at the default mesh h = 1 mm).

    python -m foamsim.bench_fem [--profile] [--compare]
    python -m foamsim.bench_fem --mpi [--level 0.5] [--mesh-size 1.0] [--sleeve]

Default rows (one process, targets in docs/performance.md):

- ``sleeved unequal``: ``foamsim fem --layout hex7 --sleeve`` with module 1 at level 1.0 and
  the others at 0.5 (sleeve at rest at level 0), wall-clock seconds of ``run_configuration``
  (setup + load steps + post-processing); target <= 12 s;
- ``unsleeved uniform 0.6``: the same cluster without the sleeve at level 0.6;
- their ratio (target <= 2.5);
- with ``--compare``: a cold full ``foamsim compare`` (empty FEM cache, a subprocess), in
  minutes (target <= 7 min).

The mesh and FFCx caches are warmed by building each model once, untimed. ``--profile``
adds, per case, the time per Newton iteration in assembly, contact, the bordered matrix,
the factorisation and the solve, and per load step its Newton iterations, factorisations
and step cuts. Each row prints the load average (``os.getloadavg``) at its start.

``--mpi``: the older benchmark: wall-clock seconds on 1 and 2 MPI ranks and the speed-up.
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

CASES = {
    "sleeved unequal": (True, [0.5, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5]),
    "unsleeved uniform 0.6": (False, [0.6] * 7),
}
TARGET_SLEEVED_S = 12.0
TARGET_RATIO = 2.5
TARGET_COMPARE_MIN = 7.0
PHASES = ("assembly", "contact", "bordered", "factorisation", "solve")


def _load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _run(level, h, sleeve):
    from mpi4py import MPI
    from fem_reference.run import run_configuration
    MPI.COMM_WORLD.Barrier()
    t = time.perf_counter()
    rec, _ = run_configuration("hex7", np.full(7, level), h=h, sleeve=sleeve)
    sec = MPI.COMM_WORLD.allreduce(time.perf_counter() - t, op=MPI.MAX)
    return rec, sec


def run_case(name: str, h: float = 1.0) -> dict:
    """One default row: {seconds, dofs, steps, iterations, factorisations, cuts, phases
    (total seconds per phase), per_iteration (mean seconds per phase), steps_log, load}."""
    from fem_reference.run import build_model, run_configuration
    sleeve, levels = CASES[name]
    build_model("hex7", sleeve=sleeve, h=h)          # warm the mesh and form caches
    load = _load()
    t = time.perf_counter()
    rec, model = run_configuration("hex7", np.array(levels), sleeve=sleeve, h=h)
    sec = time.perf_counter() - t
    log = model.newton_log
    fresh = [r for r in log if not r.get("chord", False)]   # no "chord" key: before chords
    phases = {k: float(sum(r[k] for r in log)) for k in PHASES}
    per_it = {k: float(np.mean([r[k] for r in fresh])) if fresh else 0.0 for k in PHASES}
    return {"case": name, "seconds": sec, "load": load, "dofs": rec["dofs"],
            "steps": rec["load_steps"], "iterations": rec["newton_iterations"],
            "factorisations": len(fresh), "chord_steps": len(log) - len(fresh),
            "cuts": sum(not s["accepted"] for s in model.step_log),
            "phases": phases, "per_iteration": per_it, "steps_log": model.step_log,
            "setup_seconds": model.setup_seconds}


def _print_profile(r: dict) -> None:
    print("  per factorised Newton iteration [s]: "
          + ", ".join(f"{k} {v:.3f}" for k, v in r["per_iteration"].items()))
    print("  totals [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in r["phases"].items())
          + f"; setup {r['setup_seconds']:.1f}")
    for s in r["steps_log"]:
        what = (f"{s['iterations']} iterations, {s.get('factorisations', '-')} factorisations"
                if s["accepted"] else f"cut after {s['iterations']} iterations "
                f"({s.get('reason', '')[:60]})")
        print(f"    t {s['t']:.4f} + {s['dt']:.4f}: {what}")


def compare_cold() -> tuple[float, int]:
    """Wall seconds and exit status of a cold full ``foamsim compare`` (a subprocess with an
    empty FEM cache and output directory)."""
    with tempfile.TemporaryDirectory(prefix="foamsim-bench-compare-") as d:
        env = dict(os.environ, FOAMSIM_FEM_CACHE=os.path.join(d, "cache"))
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "foamsim", "compare", "--out",
                            os.path.join(d, "out")], env=env, capture_output=True, text=True)
        return time.perf_counter() - t, p.returncode


def main_rows(profile: bool, compare: bool) -> int:
    rows = {}
    for name in CASES:
        r = rows[name] = run_case(name)
        print(f"{name}: {r['seconds']:.1f} s ({r['dofs']} dofs, {r['steps']} load steps, "
              f"{r['cuts']} step cuts, {r['iterations']} Newton iterations of which "
              f"{r['chord_steps']} chord steps; {r['factorisations']} factorisations, "
              f"cut steps included; "
              f"{r['load']})")
        if profile:
            _print_profile(r)
    s, u = rows["sleeved unequal"]["seconds"], rows["unsleeved uniform 0.6"]["seconds"]
    print(f"sleeved unequal: {s:.1f} s (target <= {TARGET_SLEEVED_S:g} s: "
          f"{'met' if s <= TARGET_SLEEVED_S else 'MISSED'})")
    print(f"ratio sleeved unequal / unsleeved uniform: {s / u:.2f} (target <= {TARGET_RATIO:g}: "
          f"{'met' if s / u <= TARGET_RATIO else 'MISSED'})")
    if compare:
        load = _load()
        sec, rc = compare_cold()
        print(f"cold full foamsim compare: {sec / 60:.1f} min (exit {rc}; target <= "
              f"{TARGET_COMPARE_MIN:g} min: {'met' if sec / 60 <= TARGET_COMPARE_MIN else 'MISSED'}"
              f"; {load} at start)")
        if rc:
            return 1
    else:
        print("cold full foamsim compare: not run (--compare)")
    return 0


def main(argv=None) -> int:
    import argparse
    from .options import LEVEL, MESH_SIZE
    ap = argparse.ArgumentParser(prog="python -m foamsim.bench_fem", parents=[LEVEL, MESH_SIZE])
    ap.add_argument("--profile", action="store_true", help="per-phase and per-step detail")
    ap.add_argument("--compare", action="store_true", help="also time a cold foamsim compare")
    ap.add_argument("--mpi", action="store_true", help="1 vs 2 MPI ranks at --level")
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
    if not a.mpi:
        return main_rows(a.profile, a.compare)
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
