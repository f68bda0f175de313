"""The command line's contract beyond bad input (docs/cli.md): exit 3 for no
verified equilibrium (spring model, FEM, compare), 130/143 on SIGINT/SIGTERM with nothing
left at --out, 1 on a full stdout, symlinks written through, a UTF-8 BOM accepted, dead
workers reported, progress as plain lines when stderr is not a terminal."""
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from foamsim.cli import main
from spring_model.errors import ConvergenceError



def _one_line(err):
    assert err.startswith("foamsim: error: ") and err.count("\n") == 1, err


def test_no_verified_equilibrium_exits_3(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["solve", "--layout", "sheet:2x1", "--out", str(out)]) == 3   # a hinge
    err = capsys.readouterr().err
    _one_line(err)
    assert "no verified equilibrium" in err and "not positive definite" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []


def test_fem_without_equilibrium_exits_3(tmp_path, capsys, monkeypatch):
    import fem_reference.run as run

    def fail(*a, **k):
        raise ConvergenceError("inflation: Newton failed at load step 3")
    monkeypatch.setattr(run, "run_configuration", fail)
    out = tmp_path / "fem"
    assert main(["fem", "--layout", "single", "--setpoints", "0.5", "--no-png",
                 "--out", str(out)]) == 3
    err = capsys.readouterr().err
    _one_line(err)
    assert "load step 3" in err and not out.exists() and not list(tmp_path.iterdir())


def test_compare_without_equilibrium_exits_3(tmp_path, capsys, monkeypatch):
    from comparisons.bound import compare
    from comparisons.bound.fem_sweep import raise_failures
    with pytest.raises(ConvergenceError, match="hex7_0.5"):
        raise_failures({"failed": {"hex7_0.5": "ConvergenceError: load step 2"},
                        "no_equilibrium": ["hex7_0.5"]})
    with pytest.raises(RuntimeError, match="crash"):
        raise_failures({"failed": {"a": "ConvergenceError: x", "b": "crash"},
                        "no_equilibrium": ["a"]})

    def fail(*a, **k):
        raise_failures({"failed": {"hex7_0.5": "Newton failed"}, "no_equilibrium": ["hex7_0.5"]})
    monkeypatch.setattr(compare, "run", fail)
    out = tmp_path / "cmp"
    assert main(["compare", "--out", str(out), "--cache", str(tmp_path / "c")]) == 3
    _one_line(capsys.readouterr().err)
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_leaves_nothing_at_out(tmp_path, sig, status):
    out = tmp_path / "results"
    p = subprocess.Popen([sys.executable, "-m", "foamsim", "demo", "--no-render", "--out",
                          str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=tmp_path)
    deadline = time.time() + 60
    while time.time() < deadline and not any(tmp_path.glob(".results.*")):
        time.sleep(0.1)                      # the staging directory exists: mid-run
    assert any(tmp_path.glob(".results.*")), "the run never started staging"
    time.sleep(1.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == status, err
    assert err.strip().splitlines()[-1].startswith("foamsim: error: ")
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def _dead_pid() -> int:
    """The pid of a child that has exited and been reaped (gone, unless reused at once)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_staging_of_a_dead_process_is_removed_and_a_live_one_kept(tmp_path):
    from foamsim import outputs
    host = outputs._host()
    dead = _dead_pid()
    assert not outputs.process_alive(dead)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert outputs.process_alive(sleeper.pid)
        made = {
            "dead": tmp_path / f".results.stage-{dead}@{host}.abc123.tmp",
            "dead_file": tmp_path / f".results.stage-{dead}@{host}.def456.tmp",
            "live": tmp_path / f".results.stage-{sleeper.pid}@{host}.ghi789.tmp",
            "other_host": tmp_path / f".results.stage-{dead}@{host}x.jkl012.tmp",
            "other_output": tmp_path / f".other.stage-{dead}@{host}.mno345.tmp",
            "no_pid": tmp_path / ".results.pqr678.tmp",
        }
        for k, q in made.items():
            if k == "dead_file":
                q.write_text("partial")
            else:
                q.mkdir()
                (q / "part.json").write_text("{}")
        assert sorted(outputs.stale_staging(tmp_path, "results")) == sorted(
            [made["dead"], made["dead_file"]])
        with outputs.staged_dir(tmp_path / "results") as st:
            assert st.name.startswith(f".results.stage-{os.getpid()}@{host}.")
            (st / "a.txt").write_text("done")
        left = {q.name for q in tmp_path.iterdir()}
        assert left == {"results"} | {made[k].name for k in
                                      ("live", "other_host", "other_output", "no_pid")}
        assert (tmp_path / "results" / "a.txt").read_text() == "done"
    finally:
        sleeper.kill()
        sleeper.wait()


def test_sigkill_leaves_staging_that_the_next_run_removes(tmp_path):
    """kill -9 mid-run leaves the staging directory (nothing can remove it then); the next
    run on the same --out removes it, and leaves only its own output."""
    sched = tmp_path / "s.csv"
    sched.write_text("time_s,module,target_level\n1,0,0.9\n")
    out = tmp_path / "results"
    cmd = ["simulate", "--layout", "hex7", "--schedule", str(sched), "--out", str(out)]
    p = subprocess.Popen([sys.executable, "-m", "foamsim", *cmd, "--duration", "600"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    deadline = time.time() + 60
    while time.time() < deadline and not any(tmp_path.glob(".results.*")):
        time.sleep(0.1)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    left = list(tmp_path.glob(".results.*"))
    assert len(left) == 1 and f".stage-{p.pid}@" in left[0].name, left
    assert main(["solve", "--layout", "single", "--out", str(tmp_path / "results.json")]) == 0
    assert left[0].exists()                    # another output's staging: not touched
    assert main([*cmd, "--duration", "2"]) == 0
    assert not left[0].exists()
    assert sorted(q.name for q in tmp_path.iterdir()) == ["results", "results.json", "s.csv"]


def test_full_stdout_exits_1_with_one_line():
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "foamsim", "params"], stdout=full,
                           stderr=subprocess.PIPE, text=True)
    assert r.returncode == 1
    _one_line(r.stderr)
    assert "No space left" in r.stderr


def test_symlink_out_is_written_through(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    assert main(["solve", "--layout", "single", "--out", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text())["converged"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


def test_utf8_bom_is_accepted(tmp_path):
    lay = tmp_path / "lay.csv"
    lay.write_bytes(b"\xef\xbb\xbfx,y\n0,0\n1,0\n0.5,0.8660254\n")
    out = tmp_path / "r.json"
    assert main(["solve", "--layout", str(lay), "--out", str(out)]) == 0
    assert len(json.loads(out.read_text())["modules"]) == 3


def test_large_sheet_within_the_limit_is_admitted():
    from spring_model.layout import MAX_MODULES, parse_layout
    assert MAX_MODULES >= 1_000_000
    # parse only the spec check: a 1000 x 1000 sheet is within the documented limit
    from spring_model.errors import InputError
    with pytest.raises(InputError, match="expected at most"):
        parse_layout("sheet:1001x1100")
    assert parse_layout("sheet:1000x1000", max_modules=MAX_MODULES).n_modules == 1_000_000


def test_dead_bench_worker_is_reported(monkeypatch):
    import studies.bench as bench

    def die(n, q, backend, model):
        os._exit(9)
    monkeypatch.setattr(bench, "_large_child", die)
    t0 = time.perf_counter()
    r = bench.bench_large(50, timeout=60)
    assert "worker died" in r["error"] and "exit status 9" in r["error"]
    assert time.perf_counter() - t0 < 30


def test_progress_is_plain_lines_without_a_terminal():
    from foamsim.progress import Progress
    buf = io.StringIO()
    pr = Progress(buf, interval=0.0)
    for k in range(5):
        pr("stage", k, 4, "note")
    pr("stage", None, None, "done")
    text = buf.getvalue()
    assert "\r" not in text and text.count("\n") == 6
    tty = io.StringIO()
    Progress(tty, tty=True)("stage", 1, 2)
    assert tty.getvalue().startswith("\r")
