"""Reading input text files with one clear error for every way they can be wrong: missing,
a directory or device, larger than a limit, or bytes that are not UTF-8 (a UTF-8 byte order
mark is accepted and dropped)."""
from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import InputError

MAX_INPUT_BYTES = 64 * 2 ** 20     # layouts, setpoints, schedules, parameters, protocols


def read_text(path, what: str, *, max_bytes: int | None = MAX_INPUT_BYTES) -> str:
    """The text of the input file ``path``; ``what`` names it in errors (e.g. "layout file").

    Raises InputError (naming ``what``, the path and what was expected) when the file is
    missing, not a regular file, larger than ``max_bytes``, or not valid UTF-8."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise InputError(f"{what} {str(p)!r}: file not found") from None
    except OSError as e:
        raise InputError(f"{what} {str(p)!r}: cannot read ({e.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{what} {str(p)!r}: is a directory; expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{what} {str(p)!r}: not a regular file; expected a file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputError(f"{what} {str(p)!r}: {st.st_size} bytes; expected at most "
                         f"{max_bytes} bytes ({max_bytes / 2 ** 20:.0f} MiB)")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"{what} {str(p)!r}: cannot read ({e.strerror})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise InputError(f"{what} {str(p)!r}: byte 0x{data[e.start]:02x} at offset {e.start} "
                         f"(line {line}) is not UTF-8; expected UTF-8 text") from None
