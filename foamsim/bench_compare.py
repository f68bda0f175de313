"""Benchmark of the full comparison, cold: ``python -m foamsim.bench_compare [--workers 2]``.

Runs the FEM sweep into an empty temporary cache (so every FEM run is computed), then the
calibration and statistics, and prints the wall time of each part, the per-configuration FEM
times and the load average (the 2 cores may be shared). Target: <= 30 min cold.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np


def main(argv=None) -> int:
    from .options import MESH_SIZE, WORKERS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], parents=[WORKERS, MESH_SIZE])
    ap.add_argument("--subset", default="full", choices=["full", "ci"])
    a = ap.parse_args(argv)
    from spring_model.params import default_params, default_params_text
    from comparisons.bound import compare
    from studies.committed import committed_studies
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    from .runtime import sweep_mapper
    with tempfile.TemporaryDirectory(prefix="foamsim-bench-cache-") as cache, \
            sweep_mapper(a.workers, None) as mapper:
        res = compare.run(a.subset, h=a.mesh_size, workers=a.workers, cache_dir=cache,
                          params=default_params(), params_text=default_params_text(),
                          mapper=mapper, committed=committed_studies()).record
    total = time.perf_counter() - t0
    secs = np.array([r["seconds"] for r in res["fem"]["runs"].values()])
    print(f"compare benchmark ({a.subset}, h = {a.mesh_size} mm, {a.workers} workers), cold cache")
    print(f"  FEM runs computed      {len(res['fem']['computed']) + 1:5d} (+ load cell, + h/2 run)")
    print(f"  FEM sweep wall time    {res['fem']['sweep_seconds']:8.1f} s")
    print(f"  per-run FEM time       median {np.median(secs):.1f} s, max {secs.max():.1f} s, "
          f"sum {secs.sum():.0f} s")
    print(f"  total wall time        {total:8.1f} s  (target <= 1800 s: "
          f"{'met' if total <= 1800 else 'MISSED'})")
    print(f"  load average           {load0[0]:.2f} at start, {os.getloadavg()[0]:.2f} at end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
