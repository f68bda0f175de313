"""Benchmark: cold distributed spring solves on 1 and 2 MPI ranks.

    python -m foamsim.bench_mpi [--sizes 100000] [--ranks 1,2] [--timeout 3600] [--out FILE]

The sheets and levels of ``foamsim bench``'s large rows (an about-square sheet of N modules,
levels seeded uniform in [0.2, 0.8], default parameters, gtol 1e-5 N), solved by the
distributed solver (``spring_model.distributed``: what ``mpirun -n R foamsim solve`` runs),
each (size, ranks) in its own ``mpirun -n R`` job. A row: modules, unknowns, rows per rank,
seconds to build the network and the partition, seconds of the solve (the slowest rank)
and of its certificates (the MUMPS inertia; the converged solve is the difference),
Newton steps, CG iterations, V-cycle setups, peak RSS per rank and their sum (an upper
bound of the job's peak); a job that fails or passes --timeout is a row with its error.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time


def _child(n: int, out: str) -> int:
    import warnings
    import numpy as np
    from spring_model import network_for
    from spring_model.distributed import DistributedSolver, world
    from spring_model.equilibrium import solve_equilibrium_distributed
    from spring_model.layout import square_sheet
    from spring_model.params import default_params
    from mpi4py import MPI
    warnings.simplefilter("ignore", RuntimeWarning)
    comm = world()
    params = default_params()
    lay = square_sheet(n)
    levels = np.random.default_rng(n).uniform(0.2, 0.8, lay.n_modules)   # as foamsim bench
    comm.Barrier()
    t0 = time.perf_counter()
    net = network_for(lay, params, levels)
    ws = DistributedSolver(net, comm)
    t1 = time.perf_counter()
    res = solve_equilibrium_distributed(net, levels, params, workspace=ws)
    t2 = time.perf_counter()
    rss = comm.gather(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    rows = comm.gather(ws.part.n_rows)
    setup = comm.allreduce(t1 - t0, op=MPI.MAX)
    solve = comm.allreduce(t2 - t1, op=MPI.MAX)
    cert = comm.allreduce(ws.certificate_seconds, op=MPI.MAX)
    if comm.rank == 0:
        row = {"modules": lay.n_modules, "layout": lay.name, "ranks": comm.size,
               "unknowns": ws.part.n_free, "rows_per_rank": rows, "setup_seconds": setup,
               "solve_seconds": solve, "iterations": res.iterations,
               "cg_iterations": ws.cg_iterations, "preconditioner_setups": ws.pc_setups,
               "certificates": ws.certificates,
               "certificate_seconds": cert,
               "gradient_norm": res.gradient_norm,
               "in_regime": res.in_regime, "peak_rss_mb_per_rank": rss,
               "peak_rss_mb_sum": sum(rss)}
        with open(out, "w") as f:
            json.dump(row, f)
    return 0


def run_one(n: int, ranks: int, timeout: float) -> dict:
    """One ``mpirun -n ranks`` job of the distributed cold solve of ~n modules: its row."""
    mpirun = shutil.which("mpirun")
    if not mpirun:
        return {"modules": n, "ranks": ranks, "error": "mpirun not found (openmpi-bin)"}
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "row.json")
        cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", str(ranks),
               sys.executable, "-m", "mpi4py", "-m", "foamsim.bench_mpi", "--child", str(n),
               out]
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                               env=dict(os.environ))
        except subprocess.TimeoutExpired:
            return {"modules": n, "ranks": ranks,
                    "error": f"stopped after {timeout:g} s (timeout)"}
        if p.returncode or not os.path.exists(out):
            tail = " ".join((p.stderr or p.stdout).split())[-400:]
            return {"modules": n, "ranks": ranks,
                    "error": f"exit status {p.returncode}: {tail}"}
        with open(out) as f:
            row = json.load(f)
        row["job_seconds"] = time.perf_counter() - t0
        return row


def _ints(text: str, what: str, lo: int) -> list[int]:
    try:
        vals = [int(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if not vals or min(vals) < lo:
        raise ValueError(f"{text!r}: expected comma-separated {what} >= {lo}")
    return vals


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m foamsim.bench_mpi",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="100000", help="module counts (comma-separated)")
    ap.add_argument("--ranks", default="1,2", help="MPI rank counts (comma-separated)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per job [s]")
    ap.add_argument("--out", default=None, metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:        # inside mpirun: an exception aborts the job (python -m mpi4py)
        return _child(int(a.child[0]), a.child[1])
    from .cli import guarded
    return guarded(lambda: _parent(a, ap))


def _parent(a, ap) -> int:
    try:
        sizes = _ints(a.sizes, "module counts", 2)
        ranks = _ints(a.ranks, "rank counts", 1)
    except ValueError as e:
        ap.error(str(e))
    if not a.timeout > 0:
        ap.error(f"--timeout {a.timeout}: expected > 0 s")
    out = None
    if a.out:
        from .outputs import OutputFile
        out = OutputFile(a.out)
    rows = []
    for n in sizes:
        for r in ranks:
            row = run_one(n, r, a.timeout)
            rows.append(row)
            if "error" in row:
                print(f"{n} modules, {r} ranks: FAILED: {row['error']}", flush=True)
                continue
            rss = " + ".join(f"{v / 1024:.2f}" for v in row["peak_rss_mb_per_rank"])
            print(f"{row['modules']} modules ({row['unknowns']} unknowns), {r} rank(s): "
                  f"setup {row['setup_seconds']:.1f} s, solve {row['solve_seconds']:.1f} s "
                  f"(certificate {row['certificate_seconds']:.1f} s), "
                  f"{row['iterations']} Newton steps, {row['cg_iterations']} CG, "
                  f"{row['preconditioner_setups']} V-cycle setups, peak RSS {rss} GB, "
                  f"rows {row['rows_per_rank']}", flush=True)
    if out is not None:
        out.write(json.dumps({"rows": rows}, indent=1) + "\n")
    return 1 if any("error" in r for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
