"""The progress output of a run (or a sweep): a status line on stderr and a log file.

On a terminal the status line is redrawn in place (``\\r``) at most once a second, like tqdm.
When stderr is not a terminal (a batch log, Jupyter, a sweep's worker) an in-place line would
become a new line every second; there, as tqdm does with a large ``mininterval``, the status is
printed as a full line only when its ``fraction`` enters a new ``NON_TTY_STEP`` (5 %) bucket,
or, for a status without a fraction, once every ``NON_TTY_INTERVAL_S`` (60 s). Events (load
steps, errors) are always printed as a line and written to the log.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

NON_TTY_STEP = 0.05  # fraction of the work between two status lines when stderr is no terminal
NON_TTY_INTERVAL_S = 60.0  # s between two status lines without a fraction, idem
TTY_INTERVAL_S = 1.0  # s between two redraws of the in-place line on a terminal


class Progress:
    """A status line on stderr (``quiet`` = nothing on stderr) and a log file (``log_path``,
    appended to, line-buffered; None = no log)."""

    def __init__(self, log_path: Path | None, quiet: bool, stream=None):
        self.quiet = quiet
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log = open(log_path, "a", buffering=1) if log_path is not None else None
        self.last = -math.inf  # time of the last status line printed (s, perf_counter)
        self.last_bucket = -math.inf  # NON_TTY_STEP bucket of the last status printed (no tty)

    def _due(self, now: float, fraction: float | None) -> bool:
        if self.tty:
            return now - self.last >= TTY_INTERVAL_S
        if fraction is not None:  # a new NON_TTY_STEP bucket (1e-9: 0.15 / 0.05 < 3 in floats)
            return math.floor(fraction / NON_TTY_STEP + 1e-9) > self.last_bucket
        return now - self.last >= NON_TTY_INTERVAL_S

    def line(self, text: str, fraction: float | None = None, force: bool = False) -> None:
        """The status ``text``; ``fraction`` (0..1) of the work done, if known."""
        now = time.perf_counter()
        if self.quiet or not (force or self._due(now, fraction)):
            return
        self.last = now
        if fraction is not None:
            self.last_bucket = math.floor(fraction / NON_TTY_STEP + 1e-9)
        if self.tty:
            end = "\n" if force else ""
            print("\r" + text.ljust(110), end=end, file=self.stream, flush=True)
        else:
            print(text, file=self.stream, flush=True)

    def event(self, text: str) -> None:
        """A line on stderr and in the log."""
        self.log_only(text)
        self.line(text, force=True)

    def log_only(self, text: str) -> None:
        if self.log is not None:
            self.log.write(time.strftime("%Y-%m-%d %H:%M:%S ") + text + "\n")

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
