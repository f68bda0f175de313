"""The Dask cluster helper: an interrupt inside a LocalCluster's start ends the process
cleanly (in a subprocess: signals are never sent to the test process itself)."""
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = """
import sys, time
from comparisons.tasks import cluster
print("starting", flush=True)
try:
    with cluster(2):
        print("started", flush=True)
        time.sleep(60)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
"""


def _worker_spawned(pid: int) -> bool:
    """A worker process of ``pid``'s cluster exists (multiprocessing spawn child)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            try:
                if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                    return True
            except OSError:
                pass
    return False


def test_sigint_during_cluster_start_leaves_no_traceback():
    """SIGINT as soon as the first worker process exists, i.e. inside the LocalCluster's
    start (its workers are still starting), reaches the caller as KeyboardInterrupt, and
    interpreter exit prints no traceback from the half-built cluster (distributed's exit
    hook closed it: AssertionError: Status.init)."""
    p = subprocess.Popen([sys.executable, "-c", SCRIPT], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=ROOT)
    assert p.stdout.readline().strip() == "starting"
    deadline = time.time() + 30
    while not _worker_spawned(p.pid) and time.time() < deadline:
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert "started" not in out, "the cluster was up before the signal: not the start window"
    assert p.returncode == 130, err
    assert "interrupted" in out
    assert "Traceback" not in err and "AssertionError" not in err, err


FAILED_START = """
import logging
import dask.distributed as dd
from comparisons.tasks import cluster
real = dd.LocalCluster
def started_then_interrupted(**kw):
    real(**kw)      # left in SpecCluster._instances for the helper to close
    raise KeyboardInterrupt
dd.LocalCluster = started_then_interrupted
try:
    with cluster(1):
        pass
except KeyboardInterrupt:
    logging.getLogger("distributed.batched").info("logged after the close")
    print("interrupted", flush=True)
"""


def test_interrupted_start_keeps_distributed_quiet_after_the_close():
    """Closing the half-built cluster restores the handler levels ``silence_logs`` lowered;
    a stream that closes after that logs its CommClosedError traceback at INFO (seen in CI).
    After an interrupted start, distributed's INFO records stay off stderr."""
    p = subprocess.run([sys.executable, "-c", FAILED_START], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert "interrupted" in p.stdout, p.stderr
    assert "logged after the close" not in p.stderr, p.stderr
