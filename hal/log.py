"""Recording every frame on the bus in the CAN world's log formats, and replaying them.

Writing goes through python-can's writers, chosen by the file's extension:
``.blf`` (Vector binary logging), ``.asc`` (Vector ASCII), ``.log``
(SocketCAN ``candump -l``), ``.csv`` and ``.trc`` (PEAK). The recorder is a
listener that never sends: its own bus connection hears every frame any
node puts on the wire.

* On the in-process bus the listener's queue is drained into the writer by
  the bench between cycles (:meth:`FrameRecorder.drain`), so a lockstep run
  logs every frame with its bench-time timestamp and no thread.
* On any other bus a :class:`can.Notifier` thread writes as frames arrive.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterator

import can

from .bus import BusConfig, BusError, enlarge_receive_buffer, open_bus

FORMATS = (".blf", ".asc", ".log", ".csv", ".trc")


def check_log_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise BusError(f"{p}: unknown log format {p.suffix or '(none)'!r} "
                       f"(use one of {', '.join(FORMATS)})")
    if not p.parent.exists():
        raise BusError(f"{p}: folder {p.parent} does not exist")
    return p


class FrameRecorder:
    """Every frame on the bus ``config`` names, into the log file ``path``.

    :param threaded: write from a notifier thread (any bus); otherwise the owner
        calls :meth:`drain` (the in-process bench does, between cycles).
    """

    def __init__(self, path: str | Path, config: BusConfig, threaded: bool, **bus_kwargs: object) -> None:
        self.path = check_log_path(path)
        self.bus = open_bus(config, **bus_kwargs)
        enlarge_receive_buffer(self.bus)  # a kernel socket must not drop frames while we write
        try:
            self.writer: can.Listener | None = can.Logger(str(self.path))
        except Exception as exc:
            self.bus.shutdown()
            raise BusError(f"{self.path}: cannot write log: {exc}") from None
        self.frames = 0
        self._notifier: can.Notifier | None = None
        if threaded:
            self._counter = _Counter(self)
            self._notifier = can.Notifier(self.bus, [self.writer, self._counter], timeout=0.05)

    def drain(self) -> int:
        """Write every frame waiting on the listener (non-threaded use)."""
        if self.writer is None:
            return 0
        n = 0
        recv = self.bus.recv
        on_message = self.writer.on_message_received
        msg = recv(0.0)
        while msg is not None:
            on_message(msg)
            n += 1
            msg = recv(0.0)
        self.frames += n
        return n

    def settle(self, quiet: float = 0.05, limit: float = 2.0) -> int:
        """Wait until every frame already on the bus is written; the count so far.

        Threaded: frames still in the socket are part of the run, so wait until
        the notifier has been quiet for ``quiet`` s (at most ``limit`` s).
        Otherwise: drain.
        """
        if self._notifier is None:
            self.drain()
            return self.frames
        t_end = time.monotonic() + limit
        seen = -1
        while self.frames != seen and time.monotonic() < t_end:
            seen = self.frames
            time.sleep(quiet)
        return self.frames

    def close(self) -> None:
        """Write what is left and close the file (idempotent)."""
        if self._notifier is not None:
            self.settle()
            self._notifier.stop()  # stops its listeners too: the writer is closed
            self._notifier = None
        elif self.writer is not None:
            self.drain()
            self.writer.stop()
        self.writer = None
        self.bus.shutdown()


class _Counter(can.Listener):
    def __init__(self, rec: FrameRecorder) -> None:
        self.rec = rec

    def on_message_received(self, msg: can.Message) -> None:
        self.rec.frames += 1


def read_log(path: str | Path) -> Iterator[can.Message]:
    """The frames of a log file, in order (python-can's readers, by extension)."""
    p = Path(path)
    if not p.exists():
        raise BusError(f"{p}: no such log file")
    if p.suffix.lower() not in FORMATS:
        raise BusError(f"{p}: unknown log format {p.suffix!r} (use one of {', '.join(FORMATS)})")
    try:
        yield from can.LogReader(str(p))
    except Exception as exc:  # python-can's readers raise what their parsers raise (struct, zlib, ...)
        raise BusError(f"{p}: cannot read log: {type(exc).__name__}: {exc}") from None
