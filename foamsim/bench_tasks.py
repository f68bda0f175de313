"""Idle overhead of the local Dask cluster: ``python -m foamsim.bench_tasks [--seconds 8]``.

A 2-worker LocalCluster (``comparisons.tasks.cluster``) runs two tasks that only sleep; the
CPU time of this process and every process under it (scheduler thread, nannies, workers)
over the sleep, divided by the wall time, is the cluster's idle overhead in cores. Measured
with ``tasks.LOCAL_CONFIG`` and with Dask's defaults (allowed-failures 0 in both). Prints
both and writes them as JSON with --out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time


def _cpu(procs) -> float:
    import psutil
    total = 0.0
    for p in procs:
        try:
            c = p.cpu_times()
            total += c.user + c.system
        except psutil.Error:          # a process that ended in between
            pass
    return total


def idle_overhead(config, seconds: float = 8.0, workers: int = 2) -> float:
    """Cores used by an idle local cluster of ``workers`` under ``config`` (None:
    tasks.LOCAL_CONFIG) while its tasks sleep ``seconds``."""
    import psutil
    from comparisons.tasks import cluster
    with cluster(workers, config=config) as client:
        futs = [client.submit(time.sleep, seconds, pure=False) for _ in range(workers)]
        time.sleep(1.0)                               # the tasks have started
        me = psutil.Process()
        procs = [me, *me.children(recursive=True)]
        c0, t0 = _cpu(procs), time.perf_counter()
        time.sleep(max(seconds - 2.0, 1.0))
        c1, t1 = _cpu(procs), time.perf_counter()
        client.gather(futs)
    return (c1 - c0) / (t1 - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench_tasks", description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="sleep per task [s]")
    ap.add_argument("--out", default=None, metavar="FILE", help="also write JSON here")
    a = ap.parse_args(argv)
    if not (a.seconds >= 3.0):
        ap.error(f"--seconds {a.seconds}: expected at least 3")
    rows = {"local_config": idle_overhead(None, a.seconds),
            "dask_defaults": idle_overhead({"distributed.scheduler.allowed-failures": 0},
                                           a.seconds)}
    for k, v in rows.items():
        print(f"{k}: {100 * v:.1f} % of one core (2 idle workers, {a.seconds:g} s)")
    if a.out:
        from .outputs import OutputFile
        OutputFile(a.out).write(json.dumps({"idle_cores": rows, "seconds": a.seconds},
                                           indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
