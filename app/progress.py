"""Progress of a long offline job on stderr (`graspmap map`, `graspmap evaluate`).

Quiet for short jobs; updated in place on a terminal, one line every few seconds otherwise.
"""

from __future__ import annotations

import time
from typing import TextIO


class StderrProgress:
    """`<prefix>: <what> NN.N%`, shown only once the job has run for `after_s` seconds."""

    def __init__(self, stream: TextIO, prefix: str, *, enabled: bool = True, after_s: float = 2.0) -> None:
        self.stream = stream
        self.prefix = prefix
        self.enabled = enabled
        self.after_s = after_s
        self.t0 = time.monotonic()
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last = -1e9
        self.printed = False

    def __call__(self, what: str, fraction: float) -> None:
        """Report that `fraction` (0..1) of the step `what` is done."""
        now = time.monotonic()
        if not self.enabled or now - self.t0 < self.after_s:
            return
        if now - self._last < (0.5 if self.tty else 5.0) and fraction < 1.0:
            return
        self._last = now
        text = f"{self.prefix}: {what} {100.0 * min(max(fraction, 0.0), 1.0):5.1f}%"
        self.stream.write(("\r" + text.ljust(60)) if self.tty else (text + "\n"))
        self.stream.flush()
        self.printed = True

    def done(self) -> None:
        """End the in-place line, if one was drawn."""
        if self.printed and self.tty:
            self.stream.write("\n")
            self.stream.flush()
