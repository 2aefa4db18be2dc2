"""Telemetry and the frame log consumed in another process, fed through shared memory.

In a real-time run nothing that competes for the loop's interpreter lock may
run beside it: a Rerun batch or a log write in a thread of the loop's process
holds the lock for hundreds of microseconds, and the loop's next wake-up
waits for it. So the loop only *hands off*, at the end of each cycle, into a
bounded single-producer / single-consumer ring in
:mod:`multiprocessing.shared_memory`; a separate process
(:func:`_consume`) reads the ring and does the slow work: Rerun
(``--rrd``, ``--connect``, ``--viewer``) and the frame log (``--log``).

Hand-off, per cycle, in the loop's thread:

* the cycle's trace row (the :data:`~dyrac.loop.trace.COLUMNS`) plus the
  cycle's lateness: one slot;
* on in-process buses (``inproc``, ``virtual``), the frames of the cycle,
  taken from a listening bus of this process: one slot each. On SocketCAN the
  consumer opens its own socket on the channel and logs what the kernel gives
  it, so frames cost the loop nothing at all.

The ring never blocks the producer: when it is full (the consumer fell
behind: a slow viewer, network or disk) the record is dropped and counted
(``dropped_rows``, ``dropped_frames``) and the loop goes on. Each slot is
written whole before the head index that publishes it (x86 stores are not
reordered with later stores; the consumer reads the head, then the slots).

Ring layout (little-endian): a 64-byte header (u64 head, u64 tail, u64
closed, u64 capacity) then ``capacity`` slots of :data:`SLOT` bytes: u8 kind,
then a row (18 doubles) or a frame (f64 timestamp, u32 id, u8 flags, u8
length, 64 data bytes).
"""

from __future__ import annotations

import multiprocessing as mp
import struct
import time
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import Any

import can

from dyrac.hal.bus import BusConfig
from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import COLUMNS

HEADER = 64
SLOT = 152
KIND_ROW, KIND_FRAME = 1, 2
_ROW = struct.Struct(f"<B7x{len(COLUMNS) + 1}d")
_FRAME = struct.Struct("<B7xdIBB64s")
_U64 = struct.Struct("<Q")
F_EXT, F_FD, F_BRS, F_ERR = 1, 2, 4, 8
assert _ROW.size <= SLOT and _FRAME.size <= SLOT


class RingWriter:
    """The producer's end: never waits; a full ring drops the record and counts it."""

    def __init__(self, buf: memoryview, capacity: int) -> None:
        self.buf = buf
        self.capacity = capacity
        self.head = 0
        self._tail = 0
        self.rows = 0
        self.frames = 0
        self.dropped_rows = 0
        self.dropped_frames = 0

    def _room(self) -> bool:
        if self.head - self._tail < self.capacity:
            return True
        self._tail = _U64.unpack_from(self.buf, 8)[0]  # read the consumer's tail only when needed
        return self.head - self._tail < self.capacity

    def row(self, row: tuple[float, ...], lateness: float) -> None:
        if not self._room():
            self.dropped_rows += 1
            return
        _ROW.pack_into(self.buf, HEADER + (self.head % self.capacity) * SLOT, KIND_ROW, *row, lateness)
        self.head += 1
        _U64.pack_into(self.buf, 0, self.head)
        self.rows += 1

    def frame(self, msg: can.Message) -> None:
        if not self._room():
            self.dropped_frames += 1
            return
        flags = (F_EXT if msg.is_extended_id else 0) | (F_FD if msg.is_fd else 0) | \
            (F_BRS if msg.bitrate_switch else 0) | (F_ERR if msg.is_error_frame else 0)
        data = bytes(msg.data)
        _FRAME.pack_into(self.buf, HEADER + (self.head % self.capacity) * SLOT, KIND_FRAME,
                         msg.timestamp, msg.arbitration_id, flags, len(data), data)
        self.head += 1
        _U64.pack_into(self.buf, 0, self.head)
        self.frames += 1


@dataclass(frozen=True)
class OffloadTargets:
    """What the consumer process writes."""

    rrd: str | None = None
    connect: str | None = None
    viewer: bool = False
    log: str | None = None
    log_bus: BusConfig | None = None  #: the consumer listens on this bus itself (SocketCAN)
    interval: float = 0.25  #: s between Rerun batches
    slow: float = 0.0  #: s the consumer sleeps per batch (tests: a consumer that falls behind)
    app_id: str = "dyrac"


@dataclass
class OffloadStats:
    rows: int = 0
    frames: int = 0
    dropped_rows: int = 0
    dropped_frames: int = 0
    consumed_rows: int = 0
    consumed_frames: int = 0
    logged_frames: int = 0
    error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class Offload(LoopListener):
    """The hand-off: a ring in shared memory and the process that consumes it.

    Start it before any real-time setting is applied (the consumer must not
    inherit them). It is a :class:`~dyrac.loop.listener.LoopListener`: give
    it to the loop (``listeners=``); its ``on_cycle`` hands the cycle off.
    :meth:`finish` closes the ring, lets the consumer drain it, and returns
    the counts.

    :param tap: a bus of this process that hears every frame (in-process buses
        only), drained into the ring once per cycle.
    """

    def __init__(self, targets: OffloadTargets, slots: int = 65536, tap: can.BusABC | None = None) -> None:
        self.targets = targets
        self.tap = tap
        self.shm = shared_memory.SharedMemory(create=True, size=HEADER + slots * SLOT)
        self.shm.buf[:HEADER] = bytes(HEADER)
        _U64.pack_into(self.shm.buf, 24, slots)
        self.ring = RingWriter(self.shm.buf, slots)
        ctx = mp.get_context("spawn")  # a fresh interpreter: no copy of the loop's threads or locks
        self._parent, child = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_consume, args=(self.shm.name, slots, targets, child),
                                name="dyrac-telemetry", daemon=True)
        self.proc.start()
        child.close()
        self._clock: Any = None
        self._finished: OffloadStats | None = None

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Wait until the consumer has opened its outputs (its first message)."""
        if self._parent.poll(timeout):
            msg = self._parent.recv()
            if msg.get("error"):
                raise RuntimeError(msg["error"])

    def on_start(self, loop: Any) -> None:
        self._clock = loop.clock
        self._period = loop.master.period

    def on_cycle(self, row: tuple[float, ...]) -> None:
        k = int(row[1])
        clock = self._clock
        n = getattr(clock, "_n", 0)
        late = float(clock._wake[k] - k * self._period) if k < n else 0.0
        ring = self.ring
        ring.row(row, late)
        tap = self.tap
        if tap is not None:
            msg = tap.recv(0.0)
            while msg is not None:
                ring.frame(msg)
                msg = tap.recv(0.0)

    def finish(self, timeout: float = 60.0) -> OffloadStats:
        """Close the ring, wait for the consumer to drain it, return the counts."""
        if self._finished is not None:
            return self._finished
        r = self.ring
        if self.tap is not None:  # what the tap still holds (the run's last cycles)
            msg = self.tap.recv(0.0)
            while msg is not None:
                r.frame(msg)
                msg = self.tap.recv(0.0)
        _U64.pack_into(self.shm.buf, 16, 1)
        stats = OffloadStats(rows=r.rows, frames=r.frames, dropped_rows=r.dropped_rows,
                             dropped_frames=r.dropped_frames)
        deadline = time.monotonic() + timeout
        result: dict[str, Any] = {}
        while time.monotonic() < deadline and self.proc.is_alive():
            if self._parent.poll(0.1):
                try:
                    msg = self._parent.recv()
                except EOFError:
                    break
                if "done" in msg:
                    result = msg
                    break
                if msg.get("error"):
                    result = msg
        self.proc.join(timeout=max(0.0, deadline - time.monotonic()))
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)
            stats.error = stats.error or "the telemetry process did not finish in time"
        stats.consumed_rows = result.get("rows", 0)
        stats.consumed_frames = result.get("frames", 0)
        stats.logged_frames = result.get("logged", 0)
        stats.error = stats.error or result.get("error", "")
        self._parent.close()
        self.ring.buf = None  # type: ignore[assignment]
        self.shm.close()
        self.shm.unlink()
        if self.tap is not None:
            self.tap.shutdown()
        self._finished = stats
        return stats


def _consume(name: str, capacity: int, targets: OffloadTargets, conn: Any) -> None:
    """The consumer process: drain the ring into Rerun and the frame log until it is closed."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when it ends
    shm = shared_memory.SharedMemory(name=name)
    buf = shm.buf
    rows: list[tuple[float, ...]] = []
    n_rows = n_frames = logged = 0
    rec = writer = bus = None
    error = ""
    try:
        if targets.rrd or targets.connect or targets.viewer:
            from .recording import open_recording  # the same sinks and checks as in-process
            from .sinks import Sinks

            rec = open_recording(Sinks(rrd=targets.rrd, viewer=targets.viewer, connect=targets.connect))
        if targets.log:
            writer = can.Logger(targets.log)
        if targets.log_bus is not None:
            from dyrac.hal.bus import enlarge_receive_buffer, open_bus

            bus = open_bus(targets.log_bus)
            enlarge_receive_buffer(bus)
        conn.send({"ready": True})
    except Exception as exc:  # reported to the parent, which says it in one line
        from . import TelemetryError

        text = str(exc) if isinstance(exc, TelemetryError) else f"telemetry process: {type(exc).__name__}: {exc}"
        conn.send({"error": text})
        error = text
    tail = _U64.unpack_from(buf, 8)[0]
    last_send = time.monotonic()
    try:
        while True:
            head = _U64.unpack_from(buf, 0)[0]
            closed = _U64.unpack_from(buf, 16)[0]
            while tail < head:
                off = HEADER + (tail % capacity) * SLOT
                kind = buf[off]
                if kind == KIND_ROW:
                    rows.append(_ROW.unpack_from(buf, off)[1:])
                    n_rows += 1
                elif kind == KIND_FRAME:
                    _, ts, fid, flags, length, data = _FRAME.unpack_from(buf, off)
                    n_frames += 1
                    if writer is not None:
                        writer.on_message_received(can.Message(
                            timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & F_EXT),
                            is_fd=bool(flags & F_FD), bitrate_switch=bool(flags & F_BRS),
                            is_error_frame=bool(flags & F_ERR), data=data[:length]))
                        logged += 1
                tail += 1
            _U64.pack_into(buf, 8, tail)
            if bus is not None and writer is not None:
                msg = bus.recv(0.0)
                while msg is not None:
                    writer.on_message_received(msg)
                    logged += 1
                    msg = bus.recv(0.0)
            now = time.monotonic()
            if rows and (now - last_send >= targets.interval or closed):
                if rec is not None:
                    _send_rows(rec, rows)
                rows = []
                last_send = now
                if targets.slow:
                    time.sleep(targets.slow)
            if closed and tail >= _U64.unpack_from(buf, 0)[0]:
                if bus is not None and writer is not None:  # frames still in the socket
                    end = time.monotonic() + 0.1
                    while time.monotonic() < end:
                        msg = bus.recv(0.02)
                        if msg is None:
                            break
                        writer.on_message_received(msg)
                        logged += 1
                break
            if tail >= head:
                if bus is not None:
                    msg = bus.recv(0.002)
                    if msg is not None and writer is not None:
                        writer.on_message_received(msg)
                        logged += 1
                else:
                    time.sleep(0.002)
    except Exception as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    finally:
        if writer is not None:
            writer.stop()
        if bus is not None:
            bus.shutdown()
        if rec is not None:
            from .recording import close_recording

            close_recording(rec)
        del buf
        shm.close()
        conn.send({"done": True, "rows": n_rows, "frames": n_frames, "logged": logged, "error": error})
        conn.close()


def _send_rows(rec: Any, rows: list[tuple[float, ...]]) -> None:
    import numpy as np
    import rerun as rr

    from .paths import TIMELINE, trace_path

    a = np.asarray(rows)
    t = rr.TimeColumn(TIMELINE, duration=a[:, 0])
    for i, col in enumerate(COLUMNS):
        if col == "t":
            continue
        rr.send_columns(trace_path(col), indexes=[t], columns=rr.Scalars.columns(scalars=a[:, i]),
                        recording=rec)
    rr.send_columns("timing/lateness_us", indexes=[t],
                    columns=rr.Scalars.columns(scalars=a[:, len(COLUMNS)] * 1e6), recording=rec)


def start_offload(cfg: dict[str, Any], rrd: str | None, connect: str | None, viewer: bool,
                  log: str | None, interval: float | None = None) -> Offload | None:
    """The run's consumer process for these outputs (None when there is nothing to consume).

    On SocketCAN the consumer logs frames from its own socket; on any other
    interface the loop's process opens a listening bus (drained once a cycle
    into the ring): python-can's in-process interfaces cannot be shared
    across processes, and an adapter may not allow a second handle.
    """
    from dyrac.hal.bus import open_bus
    from dyrac.hal.log import check_log_path
    from dyrac.harness.parts import bus_config, protocol_from

    from . import TelemetryError

    if not (rrd or connect or viewer or log):
        return None
    if log is not None:
        check_log_path(log)
    bc = bus_config(cfg, protocol_from(cfg))
    own = bc.interface == "socketcan"
    tap = open_bus(bc) if log is not None and not own else None
    targets = OffloadTargets(rrd=rrd, connect=connect, viewer=viewer, log=log,
                             log_bus=bc if (log is not None and own) else None,
                             interval=interval or 0.25)
    try:
        off = Offload(targets, slots=cfg["realtime"]["ring_slots"], tap=tap)
    except BaseException:
        if tap is not None:
            tap.shutdown()
        raise
    try:
        off.wait_ready()
    except RuntimeError as exc:
        off.finish(timeout=5)
        raise TelemetryError(str(exc)) from None
    return off
