"""Benchmark: one answer from every backend and rank count.

    python -m foamsim.bench_agreement [--cases bent100,bent_sleeve_19x11,...] [--gtol 1e-9]
                                      [--ranks 2] [--out FILE]

For each case, ``foamsim solve`` as a user runs it, at ``[solver] gtol`` = --gtol: the
SciPy backend (``fast``), the PETSc backend on one rank (``--solver petsc``) and under
``mpirun -n R``. A row: modules, each run's energy, Newton steps, seconds and in_regime, and
the largest difference of any module centre from the ``fast`` answer [mm] (public gauge:
module 0's centre fixed, its edge to sensor 0 at 0 deg). Cases: ``bent100`` (the bent
100 x 100 sheet), ``bent_sleeve_19x11``, ``random_30x20`` (600 levels seeded uniform in
[0.2, 0.8]), ``link_6x4`` (magnet links); on the pneumatic model (preset ``pneumatic``, not in
the default list): ``pneumatic_bent_19x11``, ``pneumatic_bent_40x30``,
``pneumatic_bent_sleeve_19x11``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

CASES = {
    "bent100": (["--layout", "sheet:100x100", "--setpoints", "bent"], False),
    "bent_sleeve_19x11": (["--layout", "sheet:19x11", "--setpoints", "bent", "--sleeve"], False),
    "random_30x20": (["--layout", "sheet:30x20"], False),
    "link_6x4": (["--layout", "sheet:6x4", "--setpoints", "bent"], True),
}
DEFAULT_CASES = tuple(CASES)
CASES.update({
    "pneumatic_bent_19x11": (["--layout", "sheet:19x11", "--setpoints", "bent"], False),
    "pneumatic_bent_40x30": (["--layout", "sheet:40x30", "--setpoints", "bent"], False),
    "pneumatic_bent_sleeve_19x11": (["--layout", "sheet:19x11", "--setpoints", "bent",
                                     "--sleeve"], False),
})


def _params(path: str, gtol: float, link: bool, preset: str | None = None) -> None:
    text = subprocess.run([sys.executable, "-m", "foamsim.cli", "params"]
                          + (["--preset", preset] if preset else []), check=True,
                          capture_output=True, text=True).stdout
    lines = [f"gtol = {gtol:g}" if ln.startswith("gtol =") else ln for ln in text.splitlines()]
    if link:
        lines = ['mode = "link"' if ln.startswith('mode = "shared"') else ln for ln in lines]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def _run(cmd, timeout: float):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:6])} ...: {r.stderr.strip().splitlines()[-1:]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foamsim.bench_agreement")
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES))
    ap.add_argument("--gtol", type=float, default=1e-9)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--out", default=None, help="write the rows as JSON")
    a = ap.parse_args(argv)
    names = [c for c in a.cases.split(",") if c]
    bad = [c for c in names if c not in CASES]
    if bad:
        print(f"bench_agreement: error: case {bad[0]!r}: expected one of {', '.join(CASES)}",
              file=sys.stderr)
        return 2
    mpirun = shutil.which("mpirun")
    if not mpirun:
        print("bench_agreement: error: mpirun not found", file=sys.stderr)
        return 2
    try:
        rows = _rows(names, a, mpirun)
    except (RuntimeError, subprocess.TimeoutExpired) as e:
        print(f"bench_agreement: error: {e}", file=sys.stderr)
        return 1
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


def _rows(names, a, mpirun):
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            args, link = CASES[name]
            prm = os.path.join(d, f"{name}.toml")
            _params(prm, a.gtol, link,
                    preset="pneumatic" if name.startswith("pneumatic") else None)
            args = list(args) + ["--params", prm]
            if name == "random_30x20":
                lv = np.random.default_rng(11).uniform(0.2, 0.8, 600)
                lvf = os.path.join(d, "levels.txt")
                with open(lvf, "w") as f:
                    f.write("\n".join(f"{v:.17g}" for v in lv) + "\n")
                args += ["--setpoints", lvf]
            runs = {"fast": [], "petsc": ["--solver", "petsc"]}
            out = {}
            for run, extra in runs.items():
                path = os.path.join(d, f"{name}_{run}.json")
                _run([sys.executable, "-m", "foamsim.cli", "solve", *args, *extra,
                      "--out", path], a.timeout)
                out[run] = path
            path = os.path.join(d, f"{name}_mpi.json")
            _run([mpirun, "--allow-run-as-root", "--oversubscribe", "-n", str(a.ranks),
                  sys.executable, "-m", "mpi4py", "-m", "foamsim.cli", "solve", *args,
                  "--out", path], a.timeout)
            out[f"petsc x{a.ranks}"] = path
            recs = {k: json.load(open(v)) for k, v in out.items()}
            ref = np.array([m["center"] for m in recs["fast"]["modules"]])
            row = {"case": name, "modules": len(ref), "gtol": a.gtol, "runs": {}}
            for k, r in recs.items():
                c = np.array([m["center"] for m in r["modules"]])
                row["runs"][k] = {"energy": r["energy"], "iterations": r["iterations"],
                                  "seconds": r["seconds"], "in_regime": r["in_regime"],
                                  "max_centre_diff_mm": float(np.abs(c - ref).max())}
            rows.append(row)
            for k, r in row["runs"].items():
                print(f"{name:18s} {row['modules']:6d} {k:9s} E = {r['energy']:.10g} N mm, "
                      f"{r['iterations']:3d} steps, {r['seconds']:8.2f} s, in_regime "
                      f"{str(r['in_regime']):5s}, max |centre - fast| = "
                      f"{r['max_centre_diff_mm']:.1e} mm", flush=True)
    return rows


if __name__ == "__main__":
    sys.exit(main())
