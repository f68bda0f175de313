"""Where results go: output locations checked before anything is computed, files written
whole or not at all.

Rules (docs/cli.md, "Output locations"):
- an output file's parent directory must exist and be writable; an existing output that is
  a directory where a file is expected (or a file where a directory is expected) is refused;
- only regular files are ever replaced; a symlink is written through to its target; a
  device, FIFO, socket or other non-regular path is refused;
- a file is written to a temporary file beside its target and renamed onto it; a directory
  output is staged in a hidden directory beside it, created when the command starts, and
  its files are moved in only when everything was written. The staging directory is removed
  on every exit path (errors, SIGINT and SIGTERM turn into exceptions in ``foamsim.cli``),
  so an interrupted run leaves nothing at ``--out``, not even an empty directory;
- a staging path is named ``.<name>.stage-<pid>@<host>.<random>.tmp`` after the process that
  made it. A run killed by SIGKILL cannot remove its own; the next run on the same output
  removes every one of this host whose process is gone (``os.kill(pid, 0)``). Those of a live
  process (another run on the same output) or of another host are kept.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import shutil
import stat
import tempfile
from pathlib import Path

from spring_model.errors import InputError


STAGE_MARK = ".stage-"


def _host() -> str:
    return socket.gethostname().replace(os.sep, "_").replace("@", "_") or "localhost"


def stage_prefix(name: str) -> str:
    """Prefix of this process's staging paths for the output called ``name``."""
    return f".{name}{STAGE_MARK}{os.getpid()}@{_host()}."


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (signal 0 probes without signalling; a
    process of another user exists too)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_staging(parent: Path, name: str) -> list[Path]:
    """The staging paths beside output ``name`` in ``parent`` left by processes of this host
    that are gone."""
    head, host, out = f".{name}{STAGE_MARK}", _host(), []
    try:
        entries = list(Path(parent).iterdir())
    except OSError:
        return out
    for q in entries:
        n = q.name
        if not (n.startswith(head) and n.endswith(".tmp")):
            continue
        pid, _, rest = n[len(head):-len(".tmp")].partition("@")
        if not pid.isdigit() or rest.rpartition(".")[0] != host:
            continue
        if int(pid) != os.getpid() and not process_alive(int(pid)):
            out.append(q)
    return out


def remove_stale_staging(parent: Path, name: str) -> list[Path]:
    """Remove ``stale_staging(parent, name)``; returns what was removed."""
    gone = stale_staging(parent, name)
    for q in gone:
        if q.is_dir() and not q.is_symlink():
            shutil.rmtree(q, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                q.unlink()
    return gone


def _writable_dir(d: Path, what: str) -> None:
    """Refuse unless ``d`` is an existing directory we can create files in (probed)."""
    if not d.exists():
        raise InputError(f"{what}: directory {str(d)!r} does not exist; expected an existing "
                         "parent directory")
    if not d.is_dir():
        raise InputError(f"{what}: {str(d)!r} is not a directory; expected a directory")
    try:
        fd, probe = tempfile.mkstemp(dir=d, prefix=".foamsim-probe.")
    except OSError as e:
        raise InputError(f"{what}: cannot write in {str(d)!r} ({e.strerror}); expected a "
                         "writable directory") from None
    os.close(fd)
    os.unlink(probe)


def _refuse_non_regular(p: Path, what: str) -> None:
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what}: {str(p)!r} is a directory; expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what}: {str(p)!r} is not a regular file (a device, FIFO or "
                         "socket); expected a regular file or a new path")


def check_output_file(path, what: str = "--out") -> Path:
    """The path to write for an output file ``path`` (a symlink resolved to its target),
    after checking it; raises InputError naming ``what`` and the value."""
    if path is None or str(path).strip() == "":
        raise InputError(f"{what} {str(path)!r}: expected a file path")
    p = Path(path)
    if str(path).endswith(os.sep):
        raise InputError(f"{what} {str(path)!r}: ends with '{os.sep}'; expected a file path")
    if p.is_symlink():
        p = Path(os.path.realpath(p))
    _refuse_non_regular(p, what)
    _writable_dir(p.parent if str(p.parent) else Path("."), what)
    return p


def check_output_dir(path, what: str = "--out") -> Path:
    """Check an output directory ``path``: absent (then created at the end) or an existing
    directory; its parent must exist and be writable; entries inside it that a run may
    replace must be regular files, directories or symlinks."""
    if path is None or str(path).strip() == "":
        raise InputError(f"{what} {str(path)!r}: expected a directory path")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{what}: {str(path)!r} exists and is not a directory; expected "
                             "a directory (new or existing)")
        for q in p.iterdir():
            if q.is_symlink():
                continue
            m = os.lstat(q).st_mode
            if not (stat.S_ISREG(m) or stat.S_ISDIR(m)):
                raise InputError(f"{what}: {str(q)!r} is not a regular file; expected only "
                                 "regular files and directories in an output directory")
    elif p.is_symlink():
        raise InputError(f"{what}: {str(path)!r} is a dangling symlink; expected a directory")
    parent = p.resolve().parent
    _writable_dir(parent, what)
    return p


def exit_status(main, argv=None) -> int:
    """``main(argv)`` of a ``python -m`` command, a bad input (InputError) reported as one line
    and exit status 2 (as the ``foamsim`` CLI does)."""
    try:
        return main(argv)
    except InputError as e:
        print(f"foamsim: error: {e}", file=sys.stderr)
        return 2


def cached_record(path: Path, current) -> dict | None:
    """The JSON record in ``path`` when ``current(record)`` says it is up to date, else None
    (no file, not JSON, or stale): the cache test of the cached study commands."""
    try:
        old = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return old if isinstance(old, dict) and current(old) else None


def write_text(path, text: str, what: str = "--out") -> Path:
    """Write ``text`` to ``path`` atomically (temporary file beside the target, then rename);
    a symlink is written through to its target, only a regular file is replaced."""
    p = check_output_file(path, what)
    remove_stale_staging(p.parent, p.name)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=stage_prefix(p.name), suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        if p.exists():
            os.chmod(tmp, stat.S_IMODE(os.stat(p).st_mode))
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return p


class OutputFile:
    """An output file checked now (before computing) and written later with ``write``."""

    def __init__(self, path, what: str = "--out"):
        self.what = what
        self.path = Path(path)
        check_output_file(path, what)

    def write(self, text: str) -> Path:
        return write_text(self.path, text, self.what)


def _place(src: Path, dst: Path) -> None:
    """Move the staged file ``src`` onto ``dst`` (through a symlink; regular files only)."""
    if dst.is_symlink():
        dst = Path(os.path.realpath(dst))
    if dst.exists() and not dst.is_file():
        raise InputError(f"--out: {str(dst)!r} is not a regular file; expected a regular file "
                         "or a new path")
    try:
        os.replace(src, dst)
    except OSError:                       # a symlink target on another file system
        shutil.copyfile(src, dst)


@contextlib.contextmanager
def staged_dir(out, what: str = "--out"):
    """Check ``out`` and yield a staging directory beside it; when the block finishes, its
    files are moved into ``out`` (created if absent); on any exception, SIGINT and SIGTERM
    included, the staging directory is removed and ``out`` is left as it was."""
    out = check_output_dir(out, what)
    parent = out.resolve().parent
    remove_stale_staging(parent, out.name)
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=stage_prefix(out.name), suffix=".tmp"))
    created = False
    try:
        yield tmp
        if not out.exists():
            out.mkdir()
            created = True
        for src in sorted(tmp.rglob("*")):
            dst = out / src.relative_to(tmp)
            if src.is_dir():
                dst.mkdir(parents=True, exist_ok=True)
            else:
                dst.parent.mkdir(parents=True, exist_ok=True)
                _place(src, dst)
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
