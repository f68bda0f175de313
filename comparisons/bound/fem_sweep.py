"""The FEM side of the sweep: one subprocess per configuration, results cached on disk.

Each FEM run happens in its own process (``python -m comparisons.bound.fem_job``), so the
parent never imports dolfinx, runs stay isolated (a crash fails one configuration, not the
sweep) and ``workers`` of them run at once. Results are cached as
``<cache>/<key>.json`` (the fem.json record) and ``<key>.npz`` (the deformed mesh and its
maximum principal strain, for renders), keyed by a hash of the configuration, the mesh size,
the parameters the FEM reads ([module], [sleeve]) and the code version (a hash of the FEM and mesh sources), so a
rerun computes only what changed. Files are written to temporaries and renamed.

A worker that dies (a crash, an out-of-memory kill) or runs past ``timeout`` fails its
configuration and is reported, never waited on forever; if the sweep itself is interrupted
(an exception, SIGINT/SIGTERM turned into exceptions by the command line), its running
workers are killed and their temporary files removed.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from spring_model.errors import ConvergenceError
from spring_model.records import to_json

from .configs import Config

ROOT = Path(__file__).resolve().parents[2]
CODE_DIRS = ("fem_reference", "meshes")
JOB_VERSION = 1   # bump when fem_job's output changes
EXIT_NO_EQUILIBRIUM = 3   # fem_job's exit status when Newton found no verified equilibrium


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def raise_failures(sweep: dict) -> None:
    """Raise for a sweep's failed configurations: ConvergenceError when every failure was
    a solve that found no verified equilibrium, RuntimeError otherwise."""
    failed = sweep["failed"]
    bad = ", ".join(f"{k}: {v}" for k, v in failed.items())
    msg = f"FEM failed for {len(failed)} configuration(s): {bad}"
    if all(k in sweep.get("no_equilibrium", ()) for k in failed):
        raise ConvergenceError(msg)
    raise RuntimeError(msg)


def default_cache_dir() -> Path:
    env = os.environ.get("FOAMSIM_FEM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "foamsim" / "fem_results"


def code_version() -> str:
    """Hash of every source file the FEM result depends on."""
    h = hashlib.sha256(f"job{JOB_VERSION}".encode())
    for d in CODE_DIRS:
        for p in sorted((ROOT / d).glob("*.py")):
            h.update(p.name.encode())
            h.update(p.read_bytes())
    h.update((ROOT / "comparisons" / "bound" / "fem_job.py").read_bytes())
    return h.hexdigest()[:16]


def fem_relevant(params_text: str) -> str:
    """The part of a parameter file the FEM reads: the [module] and [sleeve] tables (r_min,
    the free radius r*(s) for the sleeve's rest length, the sleeve stiffness and rest
    perimeter), as parsed values, so that changing e.g. [sensor] reuses the cache."""
    from spring_model.params import params_from_dict, tomllib
    p = params_from_dict(tomllib.loads(params_text), "parameters")
    return json.dumps({"module": asdict(p.module), "sleeve": asdict(p.sleeve)}, sort_keys=True)


def job_key(config: Config, h: float, params_text: str, version: str) -> str:
    blob = json.dumps({"config": asdict(config), "h": float(h),
                       "params": fem_relevant(params_text), "code": version}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def run_sweep(configs: list[Config], *, h: float, params_text: str, cache_dir=None,
              workers: int = 2, progress=None, timeout: float = 3600.0) -> dict:
    """FEM records for ``configs`` ({config id: record}); computes only the uncached ones.

    progress : optional callback ``progress(stage, done, total, note)``, once per finished run.
    Returns {"records": {id: rec}, "fields": {id: npz path}, "computed": [ids],
    "cached": [ids], "failed": {id: message}, "no_equilibrium": [ids of failures that were
    solves without a verified equilibrium], "seconds": wall time}.
    """
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers = {workers!r}: expected an integer >= 1")
    cache = Path(cache_dir) if cache_dir else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    version = code_version()
    keys = {c.id: job_key(c, h, params_text, version) for c in configs}
    todo = [c for c in configs if not (cache / f"{keys[c.id]}.json").exists()]
    cached = [c.id for c in configs if c not in todo]
    failed, no_eq = {}, []
    t0 = time.perf_counter()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    running = []
    queue = list(todo)
    done = 0
    if todo and progress is not None:
        progress("FEM runs", 0, len(todo), f"{len(cached)} cached")
    try:
        while queue or running:
            while queue and len(running) < workers:
                c = queue.pop(0)
                spec = cache / f".{keys[c.id]}.job.json"
                _write_atomic(spec, to_json({"config": asdict(c), "h": h,
                                             "params_text": params_text}))
                err = open(cache / f".{keys[c.id]}.err", "w")
                p = subprocess.Popen([sys.executable, "-m", "comparisons.bound.fem_job",
                                      str(spec), str(cache / keys[c.id])],
                                     stdout=subprocess.DEVNULL, stderr=err, env=env,
                                     cwd=str(ROOT))
                running.append((c, p, err, spec, time.perf_counter()))
            time.sleep(0.2)
            for item in list(running):
                c, p, err, spec, ts = item
                rc = p.poll()
                if rc is None and time.perf_counter() - ts > timeout:
                    p.kill()
                    rc = p.wait()
                if rc is None:
                    continue
                running.remove(item)
                err.close()
                done += 1
                errfile = cache / f".{keys[c.id]}.err"
                if rc != 0 or not (cache / f"{keys[c.id]}.json").exists():
                    lines = [ln for ln in errfile.read_text().splitlines() if ln.strip()]
                    why = (f"killed by signal {-rc}" if rc < 0 else f"exit status {rc}")
                    failed[c.id] = (lines[-1] if lines else why)[:300]
                    if rc == EXIT_NO_EQUILIBRIUM:
                        no_eq.append(c.id)
                errfile.unlink(missing_ok=True)
                spec.unlink(missing_ok=True)
                if progress is not None:
                    progress("FEM runs", done, len(todo),
                             f"{c.id}, {time.perf_counter() - t0:.0f} s")
    finally:            # interrupted: no orphaned workers, no temporary files
        for c, p, err, spec, _ in running:
            p.kill()
            p.wait()
            err.close()
            for f in (cache / f".{keys[c.id]}.err", spec):
                f.unlink(missing_ok=True)
            for f in cache.glob(f"{keys[c.id]}.*.tmp.*"):
                f.unlink(missing_ok=True)
    recs, fields = {}, {}
    for c in configs:
        f = cache / f"{keys[c.id]}.json"
        if f.exists():
            recs[c.id] = json.loads(f.read_text())
            if (cache / f"{keys[c.id]}.npz").exists():
                fields[c.id] = str(cache / f"{keys[c.id]}.npz")
    return {"records": recs, "fields": fields, "computed": [c.id for c in todo
                                                            if c.id not in failed],
            "cached": cached, "failed": failed, "no_equilibrium": no_eq, "keys": keys, "code_version": version,
            "seconds": time.perf_counter() - t0}
