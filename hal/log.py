"""Recording every frame on the bus in the CAN world's log formats, and reading them back.

Formats, chosen by the file's extension (each keeps every CAN FD flag: FD,
bit-rate switch, error state indicator, the direction and the length):

========== ==================================================================================
``.log``   SocketCAN, exactly as ``candump -l -x`` writes it (:class:`CandumpWriter`):
           ``(1700000000.123456) can0 123##5AABBCC R``: epoch time, the interface's name,
           ``##`` and the FD flags nibble (4 = FDF, + 1 = BRS, + 2 = ESI) for CAN FD, R/T for the
           direction. ``canplayer``, ``log2asc`` and python-can read it.
``.blf``   Vector binary logging (python-can's writer)
``.asc``   Vector ASCII (python-can's writer)
``.mf4``   ASAM MDF 4 (python-can's writer; needs the ``mf4`` extra: asammdf)
``.log.gz`` ``.asc.gz``: the same, gzip-compressed as they are written (python-can's
           convention; ``zcat`` gives the plain file). BLF is compressed already.
========== ==================================================================================

Refused, with one line naming the formats above: ``.csv`` (python-can's CSV has
no CAN FD flags: a replay would send classic frames) and ``.trc`` (python-can's
TRC writer writes no CAN FD frames at all). BLF, ASC and MF4 keep channel
*numbers* (``can1`` is channel 1): that is what those formats hold; ``.log``
keeps the name.

Direction (R/T) as ``candump -x`` reports it on the machine that writes the log:
T for frames that machine sent, R for frames from other nodes. On SocketCAN
the kernel says (``MSG_DONTROUTE``); on the other buses the recorder is told
which frame ids its own node sends (``local_ids``: the loop's frames on the
bench, the loop being the node the log is written beside).

A recorder may rotate (``max_bytes``, ``max_seconds`` of frame time per file):
the files are then ``NAME_000.EXT``, ``NAME_001.EXT``, ... in order, each whole
once the next one is started.

* On the in-process bus the listener's queue is drained into the writer by
  the bench between cycles (:meth:`FrameRecorder.drain`), so a lockstep run
  logs every frame with its bench-time timestamp (from the run's start, in
  epoch seconds) and no thread.
* On any other bus a :class:`can.Notifier` thread writes as frames arrive.

Reading (:func:`read_log`) goes through python-can's readers; a file that
ends in the middle of a frame, a BLF whose header promises more than it holds
or was never closed, or a corrupt gzip stream gives one warning naming how
many frames were read, and the frames before the damage.
"""

from __future__ import annotations

import gzip
import importlib.util
import logging
import math
import os
import socket
import struct
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator, TextIO

import can
from can.io.generic import TextIOMessageWriter

from . import files
from .files import WriteError
from .interrupts import deferring_signals
from .bus import BusConfig, BusError, enlarge_receive_buffer, open_bus

#: extensions a frame log may have (``.mf4`` only with asammdf installed)
FORMATS = (".blf", ".asc", ".log", ".mf4", ".asc.gz", ".log.gz")
FORMATS_HELP = ".log (candump), .blf, .asc, .mf4, .log.gz, .asc.gz"
_REFUSED = {
    ".csv": "python-can's CSV format has no CAN FD flags (FD, BRS, ESI)",
    ".csv.gz": "python-can's CSV format has no CAN FD flags (FD, BRS, ESI)",
    ".trc": "python-can's TRC writer writes no CAN FD frames",
    ".trc.gz": "python-can's TRC writer writes no CAN FD frames",
    ".blf.gz": "BLF is compressed already",
}
_log = logging.getLogger(__name__)
#: CANFD_FDF: the kernel (Linux 6.x) marks every CAN FD frame with it, and candump prints the
#: flags as they come (can-utils 2025.01 on also sets it itself): ``##5`` is FD with BRS
_FDF = 0x04


def log_suffix(path: str | Path) -> str:
    """The format part of a log file's name: ``.blf``, ``.log.gz``, ..."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if len(suffixes) >= 2 and suffixes[-1] == ".gz":
        return "".join(suffixes[-2:])
    return suffixes[-1] if suffixes else ""


def mf4_available() -> bool:
    return importlib.util.find_spec("asammdf") is not None


def check_log_path(path: "str | Path | LogSpec") -> Path:
    """``path`` (or a :class:`LogSpec`'s) as a log to write, or :class:`BusError` (one line)."""
    p = Path(path.path if isinstance(path, LogSpec) else path)
    suffix = log_suffix(p)
    if suffix in _REFUSED:
        raise BusError(f"{p}: {suffix} is refused: {_REFUSED[suffix]} (use one of {FORMATS_HELP})")
    if suffix not in FORMATS:
        raise BusError(f"{p}: unknown log format {suffix or '(none)'!r} (use one of {FORMATS_HELP})")
    if suffix == ".mf4" and not mf4_available():
        raise BusError(f"{p}: .mf4 needs the optional asammdf package: pip install 'dyrac-bench[mf4]'")
    if p.is_dir():
        raise BusError(f"{p}: is a folder, not a log file")
    if not p.parent.exists():
        raise BusError(f"{p}: folder {p.parent} does not exist")
    return p


@dataclass(frozen=True)
class LogSpec:
    """A frame log to write: its path and rotation limits (0: none)."""

    path: str | Path
    max_bytes: int = 0
    max_seconds: float = 0.0

    @staticmethod
    def of(log: "str | Path | LogSpec | None") -> "LogSpec | None":
        return log if isinstance(log, LogSpec) or log is None else LogSpec(log)


class CandumpWriter(TextIOMessageWriter):
    """A ``.log`` file exactly as ``candump -l -x`` writes it (can-utils' lib.c format).

    One line per frame: ``(SSSSSSSSSS.UUUUUU) IFACE FRAME DIR``, seconds zero
    padded to ten digits and microseconds truncated as candump prints a
    ``timeval``; FRAME as can-utils' ``snprintf_canframe`` (``123#AABB``,
    ``12345678#AABB`` extended, ``123##5AABB`` CAN FD with the flags nibble (FDF, BRS, ESI),
    ``123#R`` remote, error frames with the error flag in the id); DIR ``R``
    or ``T``. Frames without a channel get ``channel``.

    :param file: a path, or a text file object (a gzip stream, say).
    """

    def __init__(self, file: str | Path | TextIO, channel: str = "can0", **kwargs: Any) -> None:
        super().__init__(file, mode="w")
        self.channel = channel

    def on_message_received(self, msg: can.Message) -> None:
        self.file.write(candump_line(msg, self.channel))


def candump_line(msg: can.Message, channel: str = "can0") -> str:
    """One ``candump -l -x`` line for ``msg`` (with its newline).

    The time is ``msg.timestamp`` to the nearest microsecond. What candump prints is
    the kernel's receive time truncated to whole microseconds (a ``timeval``); a
    :class:`FrameRecorder` on SocketCAN hands its frames over with exactly that time
    (:class:`KernelMicroseconds`), so its lines equal candump's.
    """
    us = int(round((msg.timestamp or 0.0) * 1e6))
    ch = msg.channel if isinstance(msg.channel, str) and msg.channel else channel
    if isinstance(msg.channel, int):
        ch = f"can{msg.channel}"
    direction = "R" if msg.is_rx else "T"
    if msg.is_error_frame:
        frame = f"{0x20000000 | (msg.arbitration_id & 0x1FFFFFFF):08X}#{bytes(msg.data).hex().upper()}"
    else:
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        if msg.is_remote_frame and not msg.is_fd:
            frame = f"{ident}#R" + (f"{msg.dlc:X}" if msg.dlc else "")
        elif msg.is_fd:
            flags = _FDF | (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
            frame = f"{ident}##{flags:X}{bytes(msg.data).hex().upper()}"
        else:
            frame = f"{ident}#{bytes(msg.data).hex().upper()}"
    return f"({us // 1_000_000:010d}.{us % 1_000_000:06d}) {ch} {frame} {direction}\n"


_DAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def asc_date(t: float) -> str:
    """``t`` (epoch s) as Vector's English ASC header writes a date, local time, whole ms:
    ``Mon Dec 21 07:20:49.656 pm 2026`` (the form can-utils' ``asc2log`` and python-can read;
    names in English whatever the locale)."""
    dt = datetime.fromtimestamp(t)
    hour = dt.hour % 12 or 12
    return (f"{_DAYS[dt.weekday()]} {_MONTHS[dt.month - 1]} {dt.day:02d} {hour:02d}:{dt.minute:02d}:"
            f"{dt.second:02d}.{dt.microsecond // 1000:03d} {'pm' if dt.hour >= 12 else 'am'} {dt.year}")


class AscWriter(can.Listener):
    """An ``.asc`` file as python-can's :class:`can.ASCWriter` writes it, dated by its first frame.

    python-can dates the file's ``date`` line when the writer opens and counts frame
    times from the first frame, so the two disagree (by the time before the first
    frame, or more: a lockstep log's frames carry bench time from the run's start).
    ``asc2log`` adds the frames' times to the ``date`` line. Here both are the first
    frame's time to the millisecond (the ``date`` line's resolution), in the English
    form with am/pm that ``asc2log`` parses, so the absolute times it gives are the
    frames' own. A file without frames is dated when it is closed.
    """

    def __init__(self, file: str | Path | TextIO, channel: int = 1) -> None:
        self._file: TextIO = open(file, "w", encoding="ascii", newline="\n") \
            if isinstance(file, (str, Path)) else file
        self._channel = channel
        self._writer: can.ASCWriter | None = None

    def _open(self, t: float) -> can.ASCWriter:
        self._writer = _DatedAscWriter(self._file, math.floor(t * 1000) / 1000, channel=self._channel)
        return self._writer

    def on_message_received(self, msg: can.Message) -> None:
        (self._writer or self._open(msg.timestamp or 0.0)).on_message_received(msg)

    def file_size(self) -> int:
        return self._file.tell()

    def stop(self) -> None:
        (self._writer or self._open(time.time())).stop()


class _DatedAscWriter(can.ASCWriter):
    """python-can's writer with the ``date`` line, the trigger block and the frame times all
    counted from ``t0`` (epoch s, whole ms)."""

    def __init__(self, file: TextIO, t0: float, channel: int = 1) -> None:
        self._t0 = t0
        super().__init__(file, channel=channel)

    def _format_header_datetime(self, dt: datetime) -> str:
        return asc_date(self._t0)

    def log_event(self, message: str, timestamp: float | None = None) -> None:
        if not self.header_written:  # python-can would count from this frame's own time
            self.started = self.last_timestamp = self._t0
            self.file.write(f"Begin Triggerblock {asc_date(self._t0)}\n")
            self.header_written = True
            super().log_event("Start of measurement", self._t0)
        super().log_event(message, timestamp)


def _mf4_writer(path: Path) -> can.Listener:
    from can.io.mf4 import MF4Writer

    class Mf4Writer(MF4Writer):
        """python-can's MF4 writer whose measurement starts at the first frame.

        python-can sets the header's start time when the writer opens and stores
        frame times relative to it, so the frames of a log begin at a negative time
        in asammdf when their timestamps are older (a lockstep log's bench time from
        the run's start). Here the start time is the first frame's (to the
        microsecond, the header's resolution), and the first frame is at 0.
        """

        _first = True

        def on_message_received(self, msg: can.Message) -> None:
            if self._first and msg.timestamp is not None:
                self._first = False
                start = datetime.fromtimestamp(math.floor(msg.timestamp * 1e6) / 1e6, timezone.utc)
                self._mdf.header.start_time = start
                self._start_time = self.last_timestamp = start.timestamp()
            super().on_message_received(msg)

    return Mf4Writer(str(path))


def open_writer(path: str | Path, channel: str) -> can.Listener:
    """The writer for ``path``'s format (``channel``: the name a ``.log`` line gets).

    The file is locked first (:func:`dyrac.hal.files.lock`, before the writer
    truncates it) and stays locked until the writer's ``stop()``: a second
    run writing the same log is refused instead of interleaving its frames.
    """
    fd = files.lock(path, "--log")
    try:
        writer = _writer_for(Path(path), channel)
    except BaseException:
        os.close(fd)
        raise
    stop = writer.stop
    held = [fd]

    def stop_then_unlock() -> None:
        try:
            stop()
        finally:
            while held:
                os.close(held.pop())

    writer.stop = stop_then_unlock  # type: ignore[method-assign]
    return writer


def _writer_for(p: Path, channel: str) -> can.Listener:
    suffix = log_suffix(p)
    if suffix == ".log":
        return CandumpWriter(p, channel=channel)
    if suffix == ".log.gz":
        return CandumpWriter(gzip.open(p, "wt", encoding="ascii"), channel=channel)
    if suffix == ".asc":
        return AscWriter(p)
    if suffix == ".asc.gz":
        return AscWriter(gzip.open(p, "wt", encoding="ascii", newline="\n"))
    if suffix == ".mf4":
        return _mf4_writer(p)
    return can.Logger(str(p))


class KernelMicroseconds:
    """A SocketCAN socket whose frames carry the receive time candump prints.

    python-can asks the kernel for nanosecond receive times (``SO_TIMESTAMPNS``) and
    turns them into float seconds, which at epoch magnitudes cannot hold the
    nanoseconds; ``candump`` asks for a ``timeval`` (``SO_TIMESTAMP``), which the
    kernel fills with the same time truncated to whole microseconds. This wrapper
    truncates the nanoseconds python-can receives in the same way, so a frame's
    float timestamp is the kernel's microsecond (within a fraction of one) and a
    ``.log`` line's time equals candump's. Everything else is the socket's own.
    """

    _TIMESPEC = struct.Struct("@ll")

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sock, name)

    def fileno(self) -> int:
        return self._sock.fileno()

    def recvmsg(self, *args: Any) -> tuple[bytes, list[tuple[int, int, bytes]], int, Any]:
        data, ancillary, flags, address = self._sock.recvmsg(*args)
        out = []
        for level, kind, cdata in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(cdata) >= self._TIMESPEC.size:
                seconds, nanoseconds = self._TIMESPEC.unpack_from(cdata)
                cdata = self._TIMESPEC.pack(seconds, nanoseconds - nanoseconds % 1000)
            out.append((level, kind, cdata))
        return data, out, flags, address


_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux's value; python-can asks for it


def kernel_microseconds(bus: can.BusABC) -> can.BusABC:
    """``bus`` with :class:`KernelMicroseconds` receive times, when it is a SocketCAN bus."""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:  # not on Linux
        return bus
    sock = getattr(bus, "socket", None)
    if isinstance(bus, SocketcanBus) and isinstance(sock, socket.socket):
        bus.socket = KernelMicroseconds(sock)  # type: ignore[assignment]
    return bus


class RotatingWriter(can.Listener):
    """Frames into ``NAME_000.EXT``, ``NAME_001.EXT``, ...: a new file after
    ``max_bytes`` bytes or ``max_seconds`` of frame time (0: no limit).

    Sizes are what the writer has handed to the file so far (BLF compresses in
    blocks, gzip streams buffer, so a file may end a little beyond the limit).
    """

    def __init__(self, path: str | Path, channel: str, max_bytes: int = 0,
                 max_seconds: float = 0.0) -> None:
        self.base = Path(path)
        self.suffix = log_suffix(self.base)
        self.stem = self.base.name[: len(self.base.name) - len(self.suffix)]
        self.channel = channel
        self.max_bytes = max_bytes
        self.max_seconds = max_seconds
        self.files: list[Path] = []
        self._t0: float | None = None
        self.writer = self._open()

    def _open(self) -> can.Listener:
        p = self.base.with_name(f"{self.stem}_{len(self.files):03d}{self.suffix}")
        self.files.append(p)
        self._t0 = None
        return open_writer(p, self.channel)

    def _due(self, msg: can.Message) -> bool:
        if self._t0 is None:
            self._t0 = msg.timestamp
            return False
        if self.max_seconds and msg.timestamp - self._t0 >= self.max_seconds:
            return True
        if self.max_bytes:
            size = getattr(self.writer, "file_size", None)
            return size is not None and size() >= self.max_bytes
        return False

    def on_message_received(self, msg: can.Message) -> None:
        if self._due(msg):
            self.writer.stop()
            self.writer = self._open()
            self._t0 = msg.timestamp
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        self.writer.stop()


class FrameRecorder:
    """Every frame on the bus ``config`` names, into the log file ``path``.

    :param threaded: write from a notifier thread (any bus); otherwise the owner
        calls :meth:`drain` (the in-process bench does, between cycles).
    :param local_ids: frame ids sent by the node this log is written beside
        (written T, the others R); None keeps what the bus says (SocketCAN's
        kernel knows).
    :param label: the channel name frames get in the log (default: the bus's own).
    :param max_bytes: rotate to a new file after this many bytes (0: never).
    :param max_seconds: rotate after this much frame time in seconds (0: never).
    """

    def __init__(self, path: str | Path, config: BusConfig, threaded: bool,
                 local_ids: frozenset[int] | None = None, label: str | None = None,
                 max_bytes: int = 0, max_seconds: float = 0.0, **bus_kwargs: object) -> None:
        self.path = check_log_path(path)
        if max_bytes < 0 or not (max_seconds >= 0) or max_seconds == float("inf"):
            raise BusError("log rotation: the size and duration limits must be finite and >= 0")
        self.local_ids = local_ids
        self.label = label
        self._lock = threading.Lock()
        self.bus = open_bus(config, **bus_kwargs)
        enlarge_receive_buffer(self.bus)  # a kernel socket must not drop frames while we write
        kernel_microseconds(self.bus)  # a .log line's time as candump prints it
        channel = label or str(config.channel)
        try:
            if max_bytes or max_seconds:
                self.writer: can.Listener | None = RotatingWriter(self.path, channel, max_bytes, max_seconds)
            else:
                self.writer = open_writer(self.path, channel)
        except Exception as exc:
            self.bus.shutdown()
            raise BusError(f"{self.path}: cannot write log: {exc}") from None
        self.frames = 0
        #: the write that failed (the first); from then on no frame is written
        self.error: OSError | None = None
        self._notifier: can.Notifier | None = None
        if threaded:
            self._notifier = can.Notifier(self.bus, [_Tagger(self)], timeout=0.05)

    @property
    def files(self) -> list[Path]:
        """The files written (one, or the rotated ones in order)."""
        w = self.writer
        return list(w.files) if isinstance(w, RotatingWriter) else [self.path]

    def _write(self, msg: can.Message) -> None:
        self._deliver(self.writer, msg)  # type: ignore[arg-type]

    def _deliver(self, writer: can.Listener, msg: can.Message) -> None:
        """Tag ``msg`` and hand it to ``writer``; after a failed write, frames are dropped."""
        if self.error is not None:
            return
        ids = self.local_ids
        if ids is not None:
            msg.is_rx = msg.arbitration_id not in ids
        if self.label is not None:
            msg.channel = self.label
        try:
            writer.on_message_received(msg)
        except OSError as exc:  # a full disk, a file size limit, an I/O error: the run is told
            self.error = exc
            return
        self.frames += 1

    def failed(self) -> str | None:
        """Why writing the log stopped (a full disk...), or None: the loop's stop check asks."""
        if self.error is None:
            return None
        return f"writing the frame log failed ({self.error.strerror or self.error})"

    def drain(self, wait: float = 0.0) -> int:
        """Write every frame waiting on the listener (non-threaded use).

        :param wait: s to wait for a first frame when none is waiting.

        SIGINT and SIGTERM wait until the frames taken are written: an interrupt
        in the middle of a writer's block would leave a broken record in the file.
        """
        if self.writer is None:
            return 0
        n = 0
        recv = self.bus.recv
        write = self._write
        with deferring_signals():
            msg = recv(wait)
            while msg is not None:
                write(msg)
                n += 1
                msg = recv(0.0)
        return n

    def settle(self, quiet: float = 0.05, limit: float = 2.0, at_least: int = 0) -> int:
        """Wait until every frame already on the bus is written; the count so far.

        Threaded: frames still in the socket are part of the run, so wait until
        at least ``at_least`` frames are written (the frames the caller knows were
        on the bus: however loaded the machine, they are waited for, up to 60 s),
        then until the notifier has been quiet for ``quiet`` s (at most ``limit`` s).
        Otherwise: drain.
        """
        if self._notifier is None:
            self.drain()
            return self.frames
        t_end = time.monotonic() + 60.0
        while self.frames < at_least and time.monotonic() < t_end:
            time.sleep(0.005)
        t_end = time.monotonic() + limit
        seen = -1
        while self.frames != seen and time.monotonic() < t_end:
            seen = self.frames
            time.sleep(quiet)
        return self.frames

    def close(self) -> None:
        """Write what is left and close the file: whole and readable (idempotent).

        Safe after an interrupt and from another thread: the first call closes,
        later ones return; whatever fails on the way (the bus, a last frame),
        the file is still closed.
        """
        with self._lock:
            writer, self.writer = self.writer, None
            notifier, self._notifier = self._notifier, None
        if writer is None:
            return
        try:
            if notifier is not None:
                try:
                    t_end = time.monotonic() + 2.0
                    seen = -1
                    while self.frames != seen and time.monotonic() < t_end:
                        seen = self.frames
                        time.sleep(0.05)
                finally:
                    notifier.stop()  # its listener (the tagger) does not own the file
            else:
                try:
                    self.writer = writer
                    self.drain()
                except Exception as exc:  # a broken bus must not keep the file open
                    _log.warning("%s: last frames not written: %s", self.path, exc)
                finally:
                    self.writer = None
        finally:
            try:
                try:
                    writer.stop()
                except OSError as exc:  # the last buffered frames could not be written either
                    if self.error is None:
                        self.error = exc
            finally:
                self.bus.shutdown()
        if self.error is not None:
            raise self._write_error(writer)

    def _write_error(self, writer: can.Listener) -> WriteError:
        """The failed write as the run reports it; a text log is cut back to its last whole line."""
        exc = self.error
        assert exc is not None
        last = writer.files[-1] if isinstance(writer, RotatingWriter) else self.path
        what = "it ends where the write failed"
        if log_suffix(last) in (".log", ".asc"):
            try:
                data = last.read_bytes()
                keep = data.rfind(b"\n") + 1
                with last.open("r+b") as f:
                    f.truncate(keep)
                lines = data.count(b"\n", 0, keep)
                what = f"it ends at its last whole line ({lines} lines)"
            except OSError:
                pass
        return WriteError(exc.errno or 0, f"{last}: writing the frame log failed "
                                f"({exc.strerror or exc}); {what}")


class _Tagger(can.Listener):
    """The notifier's listener: tags and writes each frame (the writer is stopped by close)."""

    def __init__(self, rec: FrameRecorder) -> None:
        self.rec = rec
        self.writer = rec.writer

    def on_message_received(self, msg: can.Message) -> None:
        self.rec._deliver(self.writer, msg)  # type: ignore[arg-type]


def read_log(path: str | Path, warn: Callable[[str], None] | None = None) -> Iterator[can.Message]:
    """The frames of a log file, in order (python-can's readers, by extension).

    A file cut short or damaged yields the frames before the damage and calls
    ``warn`` once with one line (default: this module's logger).
    """
    p = Path(path)
    say = warn or _log.warning
    if not p.exists():
        raise BusError(f"{p}: no such log file")
    if p.is_dir():
        raise BusError(f"{p}: is a folder, not a log file")
    suffix = log_suffix(p)
    if suffix not in FORMATS:
        raise BusError(f"{p}: unknown log format {suffix or '(none)'!r} (use one of {FORMATS_HELP})")
    if suffix == ".mf4" and not mf4_available():
        raise BusError(f"{p}: .mf4 needs the optional asammdf package: pip install 'dyrac-bench[mf4]'")
    n = 0
    try:
        reader = can.LogReader(str(p))
    except Exception as exc:
        raise BusError(f"{p}: cannot read log: {_reason(exc)}") from None
    try:
        for msg in reader:
            yield msg
            n += 1
    except GeneratorExit:
        raise
    except Exception as exc:  # each reader fails its own way on a damaged file
        say(f"{p}: cut short or corrupt after {n} frames ({_reason(exc)}); read {n} frames")
        return
    finally:
        try:
            reader.stop()
        except Exception:
            pass
    problem = _incomplete(p, suffix, reader, n)
    if problem:
        say(f"{p}: {problem}; read {n} frames")


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _incomplete(p: Path, suffix: str, reader: Any, n: int) -> str | None:
    """Why a log read without error is still not whole, if it is not."""
    if suffix == ".blf":
        promised = getattr(reader, "object_count", 0)
        if promised == 0 and n > 0 or getattr(reader, "file_size", 0) in (0, 144) and n > 0:
            return "was never closed (the writer was killed?): its header holds no count"
        if promised and n < promised:
            return f"cut short: its header promises {promised} frames"
        if getattr(reader, "file_size", 0) > os.path.getsize(p):
            return "cut short: smaller than its header says"
    elif suffix in (".log", ".asc"):
        with p.open("rb") as f:
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 200))
            tail = f.read()
        if tail and tail[-1:] not in (b"\n", b"\r"):
            return "cut short: the last line is incomplete"
        if suffix == ".asc" and b"End TriggerBlock" not in tail:
            return "cut short: no End TriggerBlock at its end"
    return None
