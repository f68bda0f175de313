"""Independent tasks on dask.distributed: a LocalCluster by default, a running scheduler if named.

The default cluster is ``workers`` process workers with one thread each (its HTTP endpoint
on a free port: Dask's fixed :8787 warns when another cluster holds it); a task
whose worker dies (a crash, an out-of-memory kill) is not retried but reported as failed
(``distributed.scheduler.allowed-failures`` = 0 on the local scheduler; a running scheduler
keeps its own setting). Leaving the ``with cluster(...)`` block by any path, an exception or an
interrupt included, cancels what is still running and shuts the local cluster down.

Dask is imported only here and only when a cluster is asked for.
"""
from __future__ import annotations

import logging
import uuid
from contextlib import contextmanager

from spring_model.errors import InputError


# The local cluster's settings: a dead worker fails its task (no retries); no statistical
# profiler (10 ms sampling), a 1 s event-loop tick and a 2 s system monitor: idle overhead of
# a 2-worker cluster 19 % -> 4.5 % of one core (measured), which a 2-core machine feels.
LOCAL_CONFIG = {"distributed.scheduler.allowed-failures": 0,
                "distributed.worker.profile.enabled": False,
                "distributed.admin.tick.interval": "1s",
                "distributed.admin.system-monitor.interval": "2s",
                "distributed.admin.system-monitor.gil.enabled": False}


@contextmanager
def cluster(workers: int = 2, scheduler: str | None = None, connect_timeout: float = 10.0,
            config: dict | None = None):
    """A dask.distributed Client: on ``scheduler`` (an address such as tcp://host:8786) when
    given, else on a fresh LocalCluster of ``workers`` single-threaded process workers with
    ``config`` (default LOCAL_CONFIG)."""
    import dask
    from dask.distributed import Client
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{connect_timeout}s")
        except (OSError, ValueError, TypeError) as e:
            raise InputError(f"scheduler {scheduler!r}: no Dask scheduler reachable there "
                             f"({' '.join(str(e).split())[:160]})") from None
        try:
            yield client
        finally:
            client.close()
        return
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers = {workers!r}: expected an integer >= 1")
    with dask.config.set(LOCAL_CONFIG if config is None else config):
        lc = _start_local(workers)
        try:
            client = Client(lc)
            try:
                yield client
            finally:
                client.close()
        finally:
            lc.close()


def _start_local(workers: int):
    """A started LocalCluster. If its start is interrupted (a SIGINT lands inside it as
    KeyboardInterrupt) or fails, the half-built cluster is taken out of distributed's exit
    hook, which would otherwise try to close it at interpreter exit and print a traceback
    (``AssertionError: Status.init``: workers still starting; distributed 2026.11), and the
    asyncio noise of its failed start is silenced. A worker process still unpickling its
    start-up state opens the cluster's semaphores by name; closing the cluster would unlink
    them, and it would print ``FileNotFoundError`` (seen on a loaded machine, also from
    workers a nanny restarts or a start thread spawns after the interrupt). So every
    semaphore alive then is kept until interpreter exit (``_KEPT``; exit unlinks them), the
    spawned workers are killed and reaped before and after the close. The close restores
    the log handlers' levels that ``silence_logs`` lowered, and a scheduler stream still
    open then logs ``CommClosedError`` with its traceback at INFO (seen in CI), so the
    ``distributed`` logger itself stays at CRITICAL for the rest of the process. The
    exception itself propagates unchanged."""
    import multiprocessing as mp
    from dask.distributed import LocalCluster
    from distributed.deploy.spec import SpecCluster
    before = set(SpecCluster._instances)
    children = set(mp.active_children())
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=logging.CRITICAL)
    except BaseException:
        import gc
        from multiprocessing.synchronize import SemLock
        for name in ("asyncio", "distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
        _KEPT.extend(o for o in gc.get_objects() if isinstance(o, SemLock))
        _kill_spawned(mp, children)
        for half in set(SpecCluster._instances) - before:
            SpecCluster._instances.discard(half)
            try:
                half.close(timeout=5)
            except BaseException:       # it is being abandoned either way
                pass
        _kill_spawned(mp, children)
        raise


_KEPT: list = []    # semaphores of interrupted cluster starts, unlinked at interpreter exit


def _kill_spawned(mp, before) -> None:
    """Kill and reap the multiprocessing children started since ``before`` (a set of
    ``mp.active_children()``)."""
    spawned = [c for c in mp.active_children() if c not in before]
    for c in spawned:
        c.kill()
    for c in spawned:
        c.join(5)


def check_scheduler(address: str) -> None:
    """Refuse, before any work, an address with no Dask scheduler answering within 3 s."""
    with cluster(scheduler=address, connect_timeout=3.0):
        pass


def failure_text(exc: BaseException) -> str:
    """One line for a failed task; a dead worker says so."""
    if type(exc).__name__ == "KilledWorker":
        return "its worker process died (crash or out-of-memory kill)"
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:300]


def map_tasks(client, fn, jobs: dict, *, on_done=None) -> dict:
    """Run ``fn(*args)`` for every ``name: args`` of ``jobs`` on ``client``.

    on_done : optional callback ``on_done(name, ok, value)`` as each task ends.
    Returns {name: (True, result) or (False, one-line failure)}. Tasks still running when
    this is left early (an exception, an interrupt) are cancelled."""
    from dask.distributed import as_completed
    run = uuid.uuid4().hex[:8]
    futures = {client.submit(fn, *args, key=f"foamsim-{fn.__name__}-{name}-{run}", pure=False):
               name for name, args in jobs.items()}
    out = {}
    try:
        for f in as_completed(list(futures)):
            name = futures[f]
            if f.status == "finished":
                out[name] = (True, f.result())
            else:
                out[name] = (False, failure_text(f.exception()))
            if on_done is not None:
                on_done(name, *out[name])
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending, force=True)
    return out


def dask_mapper(client):
    """A ``mapper(fn, arglist, on_done=None) -> list`` (the sweeps' contract, see
    ``comparisons.tasks.serial_map``) that runs the calls as tasks on ``client``; the
    list is in ``arglist`` order whatever order the tasks end in. A failed task raises
    RuntimeError naming it."""
    def mapper(fn, arglist, on_done=None):
        jobs = {str(k): tuple(args) for k, args in enumerate(arglist)}

        def ended(name, ok, value):
            if not ok:
                raise RuntimeError(f"{fn.__name__} task {name} failed: {value}")
            if on_done is not None:
                on_done(int(name), value)
        res = map_tasks(client, fn, jobs, on_done=ended)
        return [res[str(k)][1] for k in range(len(jobs))]
    return mapper


def serial_map(fn, arglist, on_done=None) -> list:
    """The default ``mapper`` of the sweeps: ``[fn(*args) for args in arglist]`` in order;
    ``on_done(k, result)`` after each. A parallel mapper (e.g. on Dask, from the application
    layer) must return the same list."""
    out = []
    for k, args in enumerate(arglist):
        out.append(fn(*args))
        if on_done is not None:
            on_done(k, out[-1])
    return out
