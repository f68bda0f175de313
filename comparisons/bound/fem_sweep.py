"""The FEM side of the sweep: one subprocess per configuration, results cached on disk.

Each FEM run happens in its own process (``python -m comparisons.bound.fem_job``), so the
parent never imports dolfinx, runs stay isolated (a crash fails one configuration, not the
sweep) and ``workers`` of them run at once. Results are cached as
``<cache>/<key>.json`` (the fem.json record) and ``<key>.npz`` (the deformed mesh and its
maximum principal strain, for renders), keyed by a hash of the configuration, the mesh size,
the parameters the FEM reads ([module], [sleeve]) and the code version (a hash of the FEM and mesh sources), so a
rerun computes only what changed. Files are written to temporaries and renamed.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from spring_model.io import atomic_write_text, to_json

from .configs import Config

ROOT = Path(__file__).resolve().parents[2]
CODE_DIRS = ("fem_reference", "meshes")
JOB_VERSION = 1   # bump when fem_job's output changes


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


def _progress(done, total, t0, note, stream):
    w = 30
    k = int(w * done / total) if total else w
    el = time.perf_counter() - t0
    stream.write(f"\r  FEM [{'#' * k}{'.' * (w - k)}] {done}/{total} {el:6.0f} s  {note[:40]:40s}")
    stream.flush()


def run_sweep(configs: list[Config], *, h: float, params_text: str, cache_dir=None,
              workers: int = 2, stream=sys.stderr, timeout: float = 3600.0) -> dict:
    """FEM records for ``configs`` ({config id: record}); computes only the uncached ones.

    Returns {"records": {id: rec}, "fields": {id: npz path}, "computed": [ids],
    "cached": [ids], "failed": {id: message}, "seconds": wall time}.
    """
    cache = Path(cache_dir) if cache_dir else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    version = code_version()
    keys = {c.id: job_key(c, h, params_text, version) for c in configs}
    todo = [c for c in configs if not (cache / f"{keys[c.id]}.json").exists()]
    cached = [c.id for c in configs if c not in todo]
    failed = {}
    t0 = time.perf_counter()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    running = []
    queue = list(todo)
    done = 0
    if todo:
        _progress(0, len(todo), t0, f"{len(cached)} cached", stream)
    while queue or running:
        while queue and len(running) < max(1, workers):
            c = queue.pop(0)
            spec = cache / f".{keys[c.id]}.job.json"
            atomic_write_text(spec, to_json({"config": asdict(c), "h": h,
                                             "params_text": params_text}))
            err = open(cache / f".{keys[c.id]}.err", "w")
            p = subprocess.Popen([sys.executable, "-m", "comparisons.bound.fem_job", str(spec),
                                  str(cache / keys[c.id])], stdout=subprocess.DEVNULL,
                                 stderr=err, env=env, cwd=str(ROOT))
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
                failed[c.id] = (lines[-1] if lines else f"exit status {rc}")[:300]
            errfile.unlink(missing_ok=True)
            spec.unlink(missing_ok=True)
            _progress(done, len(todo), t0, c.id, stream)
    if todo:
        stream.write("\n")
    recs, fields = {}, {}
    for c in configs:
        f = cache / f"{keys[c.id]}.json"
        if f.exists():
            recs[c.id] = json.loads(f.read_text())
            if (cache / f"{keys[c.id]}.npz").exists():
                fields[c.id] = str(cache / f"{keys[c.id]}.npz")
    return {"records": recs, "fields": fields, "computed": [c.id for c in todo
                                                            if c.id not in failed],
            "cached": cached, "failed": failed, "keys": keys, "code_version": version,
            "seconds": time.perf_counter() - t0}
