"""One line about long work: redrawn in place on a terminal, a line every few seconds otherwise.

``dyrac sysid``, ``dyrac experiment`` (its own block bar, same rule) and the soak
report how far they are on stderr, so stdout stays for results (``--json``):

* on a terminal one line is redrawn with ``\\r`` at most every ``tty_every`` s,
  and ended with a newline when the work is done;
* anywhere else (a log file, CI) a whole line is written at most every
  ``every`` s (default 5), plus one at the end, so logs stay short and readable.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO


class ProgressLine:
    """Progress of ``total`` units of work (bench seconds, segments, ...).

    :param what: the line's start (``sysid``).
    :param total: units of work in all.
    :param unit: the unit's name in the line (``s`` of bench time).
    :param stream: where to write (default stderr).
    :param every: seconds between lines when the stream is not a terminal.
    :param clock: wall clock in seconds (tests pass their own).
    :param tty: override the terminal test of ``stream``.
    """

    def __init__(self, what: str, total: float, unit: str = "s", stream: TextIO | None = None,
                 every: float = 5.0, clock: Callable[[], float] = time.monotonic,
                 tty: bool | None = None, tty_every: float = 0.2) -> None:
        self.what = what
        self.total = max(total, 1e-12)
        self.unit = unit
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.every = tty_every if self.tty else every
        self.clock = clock
        self.t0 = clock()
        self._last = self.t0
        self._width = 0
        self.done = 0.0
        self.closed = False

    def line(self, done: float, note: str = "") -> str:
        wall = self.clock() - self.t0
        frac = min(1.0, done / self.total)
        speed = f"  {done / wall:.1f}x real time" if wall > 0 and self.unit == "s" else ""
        left = wall * (1 - frac) / frac if frac > 0 else float("nan")
        return (f"{self.what}: {note + '  ' if note else ''}{_num(done)}/{_num(self.total)} {self.unit} "
                f"({100 * frac:3.0f} %){speed}  elapsed {_clock(wall)}  left {_clock(left)}")

    def update(self, done: float, note: str = "") -> None:
        """Work done so far; writes a line when one is due."""
        self.done = done
        now = self.clock()
        if now - self._last < self.every:
            return
        self._last = now
        self._write(self.line(done, note))

    def finish(self, note: str = "") -> None:
        """The last line (always written)."""
        if self.closed:
            return
        self.closed = True
        self._write(self.line(self.done, note), end=True)

    def _write(self, text: str, end: bool = False) -> None:
        if self.tty:
            pad = " " * max(0, self._width - len(text))
            self._width = len(text)
            self.stream.write("\r" + text + pad + ("\n" if end else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _num(x: float) -> str:
    return f"{x:.0f}" if abs(x - round(x)) < 1e-9 or x >= 100 else f"{x:.1f}"


def _clock(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
