"""Signals -> a stop flag -> the exit status: how every command ends on SIGINT/SIGTERM/SIGHUP.

The one place handlers for these signals are installed (``tests/test_structure.py``
holds every other module to it): it sits in the lowest layer that needs it, so the
command line and the runs below it (a lab session, a fit) share it.

A command wraps its work in :func:`stop_on_signals`. The first SIGINT,
SIGTERM or SIGHUP (the terminal or the ssh session went away: handled as
SIGTERM, the run halts and its files stay whole) sets the flag (``stop.is_set()``, polled by loops and readers) and,
with ``raise_=True``, raises :class:`KeyboardInterrupt` at once for code
that cannot poll (the simulated study: finished blocks are on disk). The
command finishes what it is writing, reports (``--json`` too, with its
``stop_reason``/``interrupted``) and returns ``stop.status``: 130 after
SIGINT, 143 after SIGTERM (128 + the signal's number, as a shell reports
it), 0 when no signal came.

A second signal while the first is being handled raises
:class:`KeyboardInterrupt` (a user pressing Ctrl-C twice means it).
Either waits while a file is being written whole
(:func:`raise_interrupt`): a signal never leaves a scrap.

Held interrupts: a handler that would raise :class:`KeyboardInterrupt` calls
:func:`raise_interrupt` instead; while the main thread is inside
:func:`holding_interrupts` (every whole-file write of :mod:`dyrac.hal.files`)
the interrupt is held and raised when the outermost such block ends;
elsewhere it is raised at once. Cheap to import: every command loads it at
start.
"""

from __future__ import annotations

import faulthandler
import signal
import threading
import time
from contextlib import contextmanager
from typing import Any, Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

_held = {"depth": 0, "pending": False}  # the main thread's whole-file writes; an interrupt held


def raise_interrupt() -> None:
    """Raise :class:`KeyboardInterrupt` now, or as soon as the file being written is whole.

    For signal handlers: inside a whole-file write of the main thread the
    interrupt is held (and raised when the outermost write ends); elsewhere
    it is raised at once.
    """
    if _held["depth"] and threading.current_thread() is threading.main_thread():
        _held["pending"] = True
        return
    raise KeyboardInterrupt


@contextmanager
def holding_interrupts() -> Iterator[None]:
    """The body writes a file that must land whole: a signal's interrupt waits for its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _held["depth"] += 1
    failed = True
    try:
        yield
        failed = False
    finally:
        _held["depth"] -= 1
        if not _held["depth"] and _held["pending"]:
            _held["pending"] = False
            if not failed:  # an error on its way out stays that error (the stop flag is set)
                raise KeyboardInterrupt


@contextmanager
def deferring_signals() -> Iterator[None]:
    """SIGINT/SIGTERM/SIGHUP held until the block ends, then handled as they would have been.

    For a write that must not be cut whatever handler is installed (a frame
    log's drain, also when the package is used as a library and Python's
    default handlers are in place): the handlers are swapped for the block,
    and each held signal goes to the handler that was there, or, where that
    was the default action, is raised again.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[tuple[int, Any]] = []
    old: dict[int, Any] = {}
    for s in SIGNALS:
        try:
            old[s] = signal.signal(s, lambda signum, frame: pending.append((signum, frame)))
        except (ValueError, OSError):
            pass
    try:
        yield
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
        for signum, frame in pending:
            handler = old.get(signum)
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


_last: list[int] = []  # the last signal any Stop saw (main's status for a KeyboardInterrupt)
_active: list["Stop"] = []  # the Stops whose handlers are installed, outermost first


class Stop:
    """The stop flag a signal sets; callable as ``stop.is_set``.

    Safe to set from a signal handler. A handler runs in the main thread,
    between two bytecodes of whatever that thread was doing, possibly inside
    :meth:`wait` itself; a :class:`threading.Event` there can deadlock (its
    lock is not reentrant, and ``Event.set`` in the handler waits for the lock
    ``Event.wait`` holds). The condition here takes a reentrant lock, and a wait
    re-reads the flag at least every :attr:`SLICE` s, so a wake-up lost to an
    ill-timed signal costs at most that much.
    """

    SLICE = 0.05  #: s a wait blocks at most before it reads the flag again

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.RLock())
        self._flag = False
        self.signum: int | None = None

    def is_set(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set or ``timeout`` s (as :meth:`threading.Event.wait`): the flag."""
        end = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._flag:
                left = self.SLICE if end is None else min(self.SLICE, end - time.monotonic())
                if left <= 0:
                    break
                self._cond.wait(left)
            return self._flag

    def set(self, signum: int | None = None) -> None:
        """Set the flag; with ``signum``, as that signal would (its status, its reason)."""
        if signum is not None:
            if self.signum is None:
                self.signum = int(signum)
            _last[:] = [int(signum)]
        with self._cond:
            self._flag = True
            self._cond.notify_all()

    @property
    def status(self) -> int:
        """130 (SIGINT), 143 (SIGTERM), 129 (SIGHUP), or 0 when not stopped by a signal."""
        return 0 if self.signum is None else 128 + self.signum

    @property
    def reason(self) -> str | None:
        """``"interrupted (SIGINT)"``, or None."""
        return None if self.signum is None else f"interrupted ({signal.Signals(self.signum).name})"


def interrupted_status(default: int = 130) -> int:
    """The exit status for a :class:`KeyboardInterrupt`: by the last signal seen."""
    return 128 + _last[0] if _last else default


def clear() -> None:
    """Forget the last signal (in-process callers of ``main`` running many commands)."""
    _last.clear()


@contextmanager
def stop_on_signals(raise_: bool = False, grace: float | None = None) -> Iterator[Stop]:
    """Install SIGINT/SIGTERM/SIGHUP handlers setting a :class:`Stop` for the ``with`` body.

    :param raise_: also raise :class:`KeyboardInterrupt` on the first signal.
    :param grace: s the body has to end after the first signal. Past it the
        process ends with status 1, after writing every thread's stack to
        stderr (:func:`faulthandler.dump_traceback_later`, a C thread that
        needs nothing of the stuck one): for a process that others stop by a
        signal and must never outlive it (``dyrac sim-ecu``). Cancelled when
        the body ends.
    Outside the main thread (no handlers can be installed) the flag is only
    set by hand. The previous handlers are put back on the way out.
    """
    if any(s.signum is not None for s in _active):
        # a signal came under an enclosing handler and its KeyboardInterrupt was swallowed on the
        # way (a C extension's import turns it into an ImportError that a library catches): stop
        raise KeyboardInterrupt
    stop = Stop()

    armed: list[bool] = []

    def on_signal(signum: int, frame: object) -> None:
        if grace is not None and not armed:
            faulthandler.dump_traceback_later(grace, exit=True)
            armed.append(True)
        again = stop.is_set()
        stop.set(signum)
        if raise_ or again:
            raise_interrupt()  # at once, or when the file being written is whole

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, on_signal) for s in SIGNALS}
        _active.append(stop)
    try:
        yield stop
    finally:
        if armed:
            faulthandler.cancel_dump_traceback_later()
        for s, h in old.items():
            signal.signal(s, h)
        if old:
            _active.remove(stop)


__all__ = ["SIGNALS", "Stop", "clear", "holding_interrupts", "interrupted_status", "raise_interrupt",
           "stop_on_signals"]
