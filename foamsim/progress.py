"""Progress display on stderr for the library's progress callbacks.

Library functions take ``progress(stage, done=None, total=None, note="")``: ``done`` None
is a one-off message (a stage starting), ``total`` None a count without an end. This turns
the calls into a bar redrawn with ``\\r`` on a terminal, or into plain lines
(at most one per ``interval`` seconds per stage, plus the first and the last) when stderr
is not a terminal, so piped logs hold no carriage returns.
"""
from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, stream=None, *, interval: float = 2.0, tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval = interval
        self._last: dict = {}
        self._open = False          # a \r line is on screen

    def __call__(self, stage: str, done: int | None = None, total: int | None = None,
                 note: str = "") -> None:
        if done is None:
            self.message(f"{stage}: {note}" if note else stage)
            return
        now = time.monotonic()
        final = total is not None and done >= total
        if total is not None and total > 0:
            w = 24
            k = min(w, int(w * done / total))
            text = f"{stage} [{'#' * k}{'.' * (w - k)}] {done}/{total}"
        else:
            text = f"{stage} {done}"
        if note:
            text += f" {note}"
        if self.tty:
            self.stream.write(f"\r{text[:150]:<150}")
            self._open = True
            if final:
                self.stream.write("\n")
                self._open = False
        else:
            last = self._last.get(stage)
            if last is not None and not final and now - last < self.interval:
                return
            self._last[stage] = now
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A one-off line (a stage starting, a summary)."""
        if self._open:
            self.stream.write("\n")
            self._open = False
        self.stream.write(text + "\n")
        self.stream.flush()
