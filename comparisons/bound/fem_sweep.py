"""The FEM side of the sweep: one Dask task per configuration, results cached on disk.

Each FEM run is a task on dask.distributed (``comparisons.tasks``: a LocalCluster of
``workers`` single-threaded process workers, or a running scheduler named by ``scheduler``).
Inside its worker a task runs ``python -m studies.fem_job`` in a fresh subprocess
(dolfinx 0.5.2 and VTK must not share a process in the wrong import order; the parent never
imports dolfinx) in a private temporary directory, and returns the record and the field file
as bytes; only this process writes the cache, so workers on other machines need no shared
file system. The cache holds ``<cache>/<key>.json`` (the fem.json record) and ``<key>.npz``
(the deformed mesh and its maximum principal strain, for renders), keyed by a hash of the
configuration, the mesh size, the parameter file's [module] and [sleeve] tables and the code
version (a hash of the FEM and mesh sources), so a rerun computes only what changed. Files
are written to temporaries and renamed.

A task whose FEM process fails, is killed or runs past ``timeout`` fails its configuration,
as does a task whose worker dies; each is reported by name, never waited on forever. If the
sweep is interrupted (an exception, SIGINT/SIGTERM turned into exceptions by the command
line), the local cluster is shut down and its FEM subprocesses die with their workers (they
are started with the parent-death signal SIGKILL). On a running scheduler a cancelled task's
FEM process runs to its end in its worker and the result is discarded.
"""
from __future__ import annotations

import hashlib
import importlib.util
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

ROOT = Path(__file__).resolve().parents[2]      # holds the packages: the FEM job's PYTHONPATH
CODE_DIRS = ("fem_reference", "meshes")
JOB = "studies.fem_job"      # the FEM process's entry point (the module run with -m)
JOB_VERSION = 1   # bump when fem_job's output changes
EXIT_NO_EQUILIBRIUM = 3   # fem_job's exit status when Newton found no verified equilibrium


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


def package_dir(name: str) -> Path:
    """The directory of the installed package ``name`` (found, not imported)."""
    return Path(importlib.util.find_spec(name).origin).parent


def code_version() -> str:
    """Hash of every source file the FEM result depends on."""
    h = hashlib.sha256(f"job{JOB_VERSION}".encode())
    for d in CODE_DIRS:
        for p in sorted(package_dir(d).glob("*.py")):
            h.update(p.name.encode())
            h.update(p.read_bytes())
    h.update(Path(importlib.util.find_spec(JOB).origin).read_bytes())
    return h.hexdigest()[:16]


def fem_relevant(params_text: str) -> str:
    """The part of a parameter file hashed into the cache key: the [module] and [sleeve]
    tables as parsed values (changing e.g. [sensor] reuses the cache). The FEM sheet reads
    no spring-model parameter (its inputs are in docs/fem.md); the virtual
    load cell reads the membrane strip's length (membrane_rest_length) and r_min as the
    limit of its squeeze. Hashing both tables is stricter than needed and kept: a narrower
    key would invalidate every cached FEM result (narrow it with the next FEM code change,
    which invalidates them anyway)."""
    from spring_model.params import params_from_dict, tomllib
    p = params_from_dict(tomllib.loads(params_text), "parameters")
    module = {k: v for k, v in asdict(p.module).items() if k not in PNEUMATIC_ONLY}
    return json.dumps({"module": module, "sleeve": asdict(p.sleeve)}, sort_keys=True)


# [module] keys of the pneumatic model alone, read by no FEM input (the FEM has its own
# depth and air): left out of the key, so that they leave the cache valid
PNEUMATIC_ONLY = ("model", "core_radius", "k_core", "k_bend", "depth", "ambient_pressure")


def job_key(config: Config, h: float, params_text: str, version: str) -> str:
    blob = json.dumps({"config": asdict(config), "h": float(h),
                       "params": fem_relevant(params_text), "code": version}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


# Runs the FEM command with the parent-death signal SIGKILL set (Linux prctl
# PR_SET_PDEATHSIG = 1, kept across exec): it dies with the worker that started it. A launcher
# rather than preexec_fn, which is unsafe in a threaded Dask worker.
LAUNCH_DYING_WITH_PARENT = ("import ctypes, os, sys; ctypes.CDLL(None).prctl(1, 9); "
           "os.execvp(sys.argv[1], sys.argv[1:])")


def fem_task(spec: dict, timeout: float, command=None) -> dict:
    """One FEM run, in a Dask worker: ``command`` (default: this interpreter running
    studies.fem_job) on a spec file in a private temporary directory.
    Returns {"rc", "error" (last stderr line or why it died, None on success), "json" (record
    text or None), "npz" (bytes or None), "seconds"}."""
    cmd = list(command) if command else [sys.executable, "-m", JOB]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="foamsim-fem-") as d:
        spec_path, out = Path(d) / "job.json", Path(d) / "result"
        spec_path.write_text(to_json(spec))
        with open(Path(d) / "stderr", "w") as err:
            p = subprocess.Popen([sys.executable, "-c", LAUNCH_DYING_WITH_PARENT, *cmd,
                                  str(spec_path), str(out)],
                                 stdout=subprocess.DEVNULL, stderr=err, env=env, cwd=str(ROOT))
            try:
                rc = p.wait(timeout=timeout)
                why = None
            except subprocess.TimeoutExpired:
                p.kill()
                rc = p.wait()
                why = f"ran past the {timeout:g} s timeout"
            except BaseException:
                p.kill()
                p.wait()
                raise
        rec = out.with_suffix(".json")
        ok = rc == 0 and rec.exists()
        if not ok and why is None:
            lines = [ln for ln in (Path(d) / "stderr").read_text().splitlines() if ln.strip()]
            why = (lines[-1] if lines else
                   f"killed by signal {-rc}" if rc < 0 else f"exit status {rc}")[:300]
        npz = out.with_suffix(".npz")
        return {"rc": rc, "error": None if ok else why,
                "json": rec.read_text() if ok else None,
                "npz": npz.read_bytes() if ok and npz.exists() else None,
                "seconds": time.perf_counter() - t0}


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_sweep(configs: list[Config], *, h: float, params_text: str, cache_dir=None,
              workers: int = 2, scheduler: str | None = None, progress=None,
              timeout: float = 3600.0, command=None) -> dict:
    """FEM records for ``configs`` ({config id: record}); computes only the uncached ones,
    as Dask tasks (``workers`` local process workers, or the running ``scheduler``).

    progress : optional callback ``progress(stage, done, total, note)``, once per finished run.
    command : the FEM job command for tests (default: python -m studies.fem_job).
    Returns {"records": {id: rec}, "fields": {id: npz path}, "computed": [ids],
    "cached": [ids], "failed": {id: message}, "no_equilibrium": [ids of failures that were
    solves without a verified equilibrium], "seconds": wall time}.
    """
    from comparisons.tasks import cluster, map_tasks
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
    done = [0]

    def store(cid, ok, res):
        done[0] += 1
        if ok and res["error"] is None:
            if res["npz"] is not None:
                _write_bytes_atomic(cache / f"{keys[cid]}.npz", res["npz"])
            _write_bytes_atomic(cache / f"{keys[cid]}.json", res["json"].encode())
        else:
            failed[cid] = res["error"] if ok else res
            if ok and res["rc"] == EXIT_NO_EQUILIBRIUM:
                no_eq.append(cid)
        if progress is not None:
            progress("FEM runs", done[0], len(todo), f"{cid}, {time.perf_counter() - t0:.0f} s")

    if todo:
        jobs = {c.id: ({"config": asdict(c), "h": h, "params_text": params_text}, timeout,
                       command) for c in todo}
        with cluster(min(workers, len(todo)) if scheduler is None else workers,
                     scheduler) as client:
            if progress is not None:
                progress("FEM runs", 0, len(todo), f"{len(cached)} cached, "
                         f"{'scheduler ' + scheduler if scheduler else f'{workers} workers'}")
            map_tasks(client, fem_task, jobs, on_done=store)
    recs, fields = {}, {}
    for c in configs:
        f = cache / f"{keys[c.id]}.json"
        if f.exists():
            recs[c.id] = json.loads(f.read_text())
            if (cache / f"{keys[c.id]}.npz").exists():
                fields[c.id] = str(cache / f"{keys[c.id]}.npz")
    return {"records": recs, "fields": fields, "computed": [c.id for c in todo
                                                            if c.id not in failed],
            "cached": cached, "failed": failed, "no_equilibrium": no_eq, "keys": keys,
            "code_version": version, "seconds": time.perf_counter() - t0}
