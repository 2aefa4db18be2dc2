"""SIGINT and SIGTERM as a request to stop: the run halts, files are closed, the status says so.

A command that runs the loop installs :class:`Interrupts` around its run and
passes it as the run's ``stop``: the first signal makes ``stop()`` return
``"interrupted (SIGINT)"`` (or SIGTERM), so the loop halts through its one
halt path into the safe state, with that reason; the command then closes
every file as after any run, reports as usual (``--json`` too) and exits
with :meth:`exit_status` (128 + the signal: 130 for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import signal
import threading
from typing import Any

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupts:
    """Catches SIGINT/SIGTERM while active (a context manager); ``self()`` is the run's ``stop``."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._event = threading.Event()
        self._old: dict[int, Any] = {}

    def _on_signal(self, signum: int, frame: object) -> None:
        if self.signum is None:
            self.signum = signum
        self._event.set()

    def __enter__(self) -> "Interrupts":
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._on_signal) for s in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def __call__(self) -> str | bool:
        """The halt reason once a signal came, else False."""
        if not self._event.is_set():
            return False
        return f"interrupted ({signal.Signals(self.signum).name})"

    @property
    def reason(self) -> str | None:
        return self() or None  # type: ignore[return-value]

    def exit_status(self, otherwise: int) -> int:
        """128 + the signal's number if one came, else ``otherwise``."""
        return 128 + self.signum if self.signum is not None else otherwise
