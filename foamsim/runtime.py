"""Where the command runs: the MPI job it was launched in (from the launcher's environment,
so that mpi4py is imported only under mpirun) and the mapper for a command's independent
tasks (serial, or on a Dask cluster)."""
from __future__ import annotations

import contextlib
import os
import sys


def is_rank0() -> bool:
    """Rank 0 of an MPI job, or not in one: mpi4py's rank once imported, else the
    launcher's (an error before mpi4py is imported is printed once, not once per rank)."""
    mpi = sys.modules.get("mpi4py.MPI")
    if mpi is not None:
        return mpi.COMM_WORLD.rank == 0
    return launcher_value("OMPI_COMM_WORLD_RANK", "PMI_RANK", default=0) == 0


def mpi_ranks() -> int:
    """The size of the MPI job this process was launched in (1 outside one), from the
    launcher's environment, so that mpi4py is imported only under mpirun."""
    return launcher_value("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", default=1)


def launcher_value(*names, default: int) -> int:
    """The first of the MPI launcher's variables ``names`` (Open MPI, MPICH/Hydra) set."""
    for var in names:
        v = os.environ.get(var, "")
        if v.isdigit():
            return int(v)
    return default


@contextlib.contextmanager
def sweep_mapper(workers: int, scheduler: str | None):
    """The mapper for a command's independent tasks: serial in this process for one local
    worker, else tasks on a Dask cluster (``workers`` local processes, or ``scheduler``),
    started at the mapper's first call (none when nothing is mapped) and shut down on leaving
    the block."""
    from comparisons.tasks import serial_map
    if scheduler is None and workers == 1:
        yield serial_map
        return
    from comparisons.tasks import cluster, dask_mapper
    with contextlib.ExitStack() as stack:
        live = []

        def mapper(fn, arglist, on_done=None):
            if not live:
                live.append(dask_mapper(stack.enter_context(cluster(workers, scheduler))))
            return live[0](fn, arglist, on_done=on_done)
        yield mapper
