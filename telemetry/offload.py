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
* every 50 ms of bench time a health sample (the endpoint's counters,
  :mod:`dyrac.telemetry.health`), and at once every node status change, the
  halt, the run's safety events and its end: short records of one or a few
  slots (:meth:`RingWriter.blob`);
* with a frame log on in-process buses (``inproc``, ``virtual``), the frames
  of the cycle, taken from a listening bus of this process: one slot each. On
  SocketCAN (and ``unixcan``) the consumer opens its own bus on the channel and
  logs what it hears there, so frames cost the loop nothing at all.

The consumer writes the recording through the same
:class:`~dyrac.telemetry.writer.RunWriter` as the in-process consumer: the
run's layout and name, the trace, period, lateness and overruns per cycle,
the bus health, node states, events; and the frame log through hal's writers
(the same formats, rotation, direction and channel as in-process).

The ring never blocks the producer: when it is full (the consumer fell
behind: a slow viewer, network or disk) the record is dropped and counted
(``dropped_rows``, ``dropped_frames``) and the loop goes on. Each slot is
written whole before the head index that publishes it (x86 stores are not
reordered with later stores; the consumer reads the head, then the slots).

Ring layout (little-endian): a 64-byte header (u64 head, u64 tail, u64
closed, u64 capacity) then ``capacity`` slots of :data:`SLOT` bytes: u8 kind,
then a row (18 doubles), a frame (f64 timestamp, u32 id, u8 flags, u8
length, 64 data bytes) or one part of a blob (u8 what, u8 part, u8 parts,
u16 length, 144 bytes). A blob's parts are written all or none.
"""

from __future__ import annotations

import multiprocessing as mp
import struct
import time
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import TYPE_CHECKING, Any

import can

from dyrac.hal.bus import BusConfig
from dyrac.hal.log import LogSpec
from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import COLUMNS

if TYPE_CHECKING:
    from pathlib import Path

HEADER = 64
#: header words (u64 each): head 0, tail 8, closed 16, slots 24; the consumer's frame log failed
#: to write at 32 (its errno at 40): the loop polls it every cycle and halts the run
_LOG_FAILED, _LOG_ERRNO = 32, 40
SLOT = 152
KIND_ROW, KIND_FRAME, KIND_BLOB = 1, 2, 3
#: what a blob holds: the run's start (JSON), a health sample (packed), a node's new status, the
#: halt, safety events and the run's end (JSON)
B_START, B_HEALTH, B_STATE, B_HALT, B_SAFETY, B_END = 1, 2, 3, 4, 5, 6
_ROW = struct.Struct(f"<B7x{len(COLUMNS) + 1}d")
_FRAME = struct.Struct("<B7xdIBB64s")
_BLOB = struct.Struct("<BBBBH2x144s")
BLOB_PART = 144
_U64 = struct.Struct("<Q")
F_EXT, F_FD, F_BRS, F_ERR = 1, 2, 4, 8
assert _ROW.size <= SLOT and _FRAME.size <= SLOT and _BLOB.size <= SLOT


class RingWriter:
    """The producer's end: never waits; a full ring drops the record and counts it."""

    def __init__(self, buf: memoryview, capacity: int) -> None:
        self.buf = buf
        self.capacity = capacity
        self.head = 0
        self._tail = 0
        self.rows = 0
        self.frames = 0
        self.blobs = 0
        self.dropped_rows = 0
        self.dropped_frames = 0
        self.dropped_blobs = 0

    def _room(self, n: int = 1) -> bool:
        if self.head - self._tail + n <= self.capacity:
            return True
        self._tail = _U64.unpack_from(self.buf, 8)[0]  # read the consumer's tail only when needed
        return self.head - self._tail + n <= self.capacity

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

    def blob(self, what: int, data: bytes) -> None:
        """A record of any length, in parts of :data:`BLOB_PART` bytes: all of them or none."""
        parts = max(1, -(-len(data) // BLOB_PART))
        if parts > 255 or not self._room(parts):
            self.dropped_blobs += 1
            return
        for i in range(parts):
            chunk = data[i * BLOB_PART:(i + 1) * BLOB_PART]
            _BLOB.pack_into(self.buf, HEADER + ((self.head + i) % self.capacity) * SLOT, KIND_BLOB,
                            what, i, parts, len(chunk), chunk)
        self.head += parts
        _U64.pack_into(self.buf, 0, self.head)  # published once the last part is written
        self.blobs += 1


@dataclass(frozen=True)
class OffloadTargets:
    """What the consumer process writes."""

    rrd: str | Path | None = None
    connect: str | None = None
    viewer: bool = False
    log: str | None = None
    log_bus: BusConfig | None = None  #: the consumer listens on this bus itself (SocketCAN)
    interval: float = 0.25  #: s between Rerun batches
    slow: float = 0.0  #: s the consumer sleeps per batch (tests: a consumer that falls behind)
    app_id: str = "dyrac"
    name: str | None = None  #: the recording's name (:func:`~dyrac.telemetry.sinks.recording_name`)
    log_max_bytes: int = 0  #: rotate the frame log after this many bytes (0: never)
    log_max_seconds: float = 0.0  #: rotate it after this much frame time (0: never)
    log_label: str = "can0"  #: the channel name of frames handed through the ring
    local_ids: frozenset[int] | None = None  #: ids of frames this machine sends (T), for ring frames


@dataclass
class OffloadStats:
    rows: int = 0
    frames: int = 0
    blobs: int = 0
    dropped_rows: int = 0
    dropped_frames: int = 0
    dropped_blobs: int = 0
    consumed_rows: int = 0
    consumed_frames: int = 0
    logged_frames: int = 0
    error: str = ""
    #: the frame log's or the recording's failed write in the consumer (the file, why), or ""
    log_error: str = ""
    log_errno: int = 0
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
        buf = _buffer(self.shm)
        buf[:HEADER] = bytes(HEADER)
        _U64.pack_into(buf, 24, slots)
        self.ring = RingWriter(buf, slots)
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
        import json

        from dyrac.loop.impedance import MODE_TEXT

        from .health import HealthSampler

        self._clock = loop.clock
        self._period = loop.master.period
        self._sampler = HealthSampler(loop.master.endpoint, loop.master.period)
        self._events = getattr(loop, "events", None)
        self._events_seen = 0
        mode = loop.controller.law.mode
        self.ring.blob(B_START, json.dumps({
            "period": self._period, "realtime": bool(loop.clock.realtime), "mode": mode,
            "mode_text": MODE_TEXT.get(mode, mode), "every": self._sampler.every,
            "layout": self._sampler.layout.as_dict()}).encode())

    def failed(self) -> str | None:
        """Why the consumer's frame log stopped being written (a full disk...), or None: the
        loop's stop check asks every cycle (one read of shared memory)."""
        buf = self.ring.buf
        if buf is None or not _U64.unpack_from(buf, _LOG_FAILED)[0]:
            return None
        import os

        return f"writing the frame log failed ({os.strerror(_U64.unpack_from(buf, _LOG_ERRNO)[0])})"

    def on_cycle(self, row: tuple[float, ...]) -> None:
        k = int(row[1])
        clock = self._clock
        n = getattr(clock, "_n", 0)
        late = float(clock._wake[k] - k * self._period) if k < n else 0.0
        ring = self.ring
        ring.row(row, late)
        if self._sampler.due(k):  # every 50 ms of bench time: the counters, and new safety events
            ring.blob(B_HEALTH, self._sampler.take_packed(k))
            self._safety()
        tap = self.tap
        if tap is not None:
            msg = tap.recv(0.0)
            while msg is not None:
                ring.frame(msg)
                msg = tap.recv(0.0)

    def _safety(self) -> None:
        log = self._events
        if log is None or len(log.events) == self._events_seen:
            return
        import json

        new = log.events[self._events_seen:]
        self._events_seen += len(new)
        self.ring.blob(B_SAFETY, json.dumps([[e.t, e.kind, e.node, e.detail] for e in new]).encode())

    def on_node_state(self, cycle: int, node: str, status: Any) -> None:
        import json

        from dyrac.dbc import NodeState

        self.ring.blob(B_STATE, json.dumps([cycle, node, status.text(compact=True),
                                            status.state == NodeState.FAULT]).encode())

    def on_halt(self, cycle: int, reason: str | None) -> None:
        if reason is not None:
            import json

            self.ring.blob(B_HALT, json.dumps([cycle, reason]).encode())

    def on_end(self, result: Any) -> None:
        import json

        self._safety()
        self.ring.blob(B_END, json.dumps([result.cycles, result.sim_time_s, result.stop_reason]).encode())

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
        _U64.pack_into(_buffer(self.shm), 16, 1)
        stats = OffloadStats(rows=r.rows, frames=r.frames, blobs=r.blobs, dropped_rows=r.dropped_rows,
                             dropped_frames=r.dropped_frames, dropped_blobs=r.dropped_blobs)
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
        stats.log_error = result.get("log_error", "")
        stats.log_errno = int(result.get("log_errno", 0))
        self._parent.close()
        self.ring.buf = None  # type: ignore[assignment]
        self.shm.close()
        self.shm.unlink()
        if self.tap is not None:
            self.tap.shutdown()
        self._finished = stats
        return stats


class _Consumer:
    """The consumer process's side: rows, blobs and frames into the recording and the log."""

    def __init__(self, targets: OffloadTargets) -> None:
        self.targets = targets
        self.rec: Any = None
        self.writer: Any = None
        self.rows: list[tuple[float, ...]] = []
        self.samples: list[Any] = []
        self.later: list[tuple[int, Any]] = []  #: node states, halt, safety, end: after the rows
        self.parts: list[bytes] = []
        self.log_writer: can.Listener | None = None
        self.recorder: Any = None
        self.logged = 0
        self.log_error: OSError | None = None  #: the log writer's failed write (no frame written after)
        self.task = None

    def open(self) -> None:
        t = self.targets
        if t.rrd or t.connect or t.viewer:
            from .blueprint import run_blueprint
            from .recording import open_recording  # the same sinks and checks as in-process
            from .sinks import Sinks

            self.rec = open_recording(Sinks(rrd=t.rrd, viewer=t.viewer, connect=t.connect),
                                      run_blueprint(realtime=True), app_id=t.app_id, name=t.name)
        if t.log and t.log_bus is not None:  # a bus of its own: SocketCAN (the kernel's times), unixcan
            from dyrac.hal.log import FrameRecorder

            # SocketCAN's kernel knows each frame's direction; on unixcan the loop's frames are T
            local = None if t.log_bus.interface == "socketcan" else t.local_ids
            self.recorder = FrameRecorder(t.log, t.log_bus, threaded=False, max_bytes=t.log_max_bytes,
                                          max_seconds=t.log_max_seconds, local_ids=local)
        elif t.log:
            from dyrac.hal.log import RotatingWriter, open_writer

            self.log_writer = RotatingWriter(t.log, t.log_label, t.log_max_bytes, t.log_max_seconds) \
                if (t.log_max_bytes or t.log_max_seconds) else open_writer(t.log, t.log_label)

    def frame(self, ts: float, fid: int, flags: int, data: bytes) -> None:
        if self.log_writer is None or self.log_error is not None:
            return
        ids = self.targets.local_ids
        try:
            self.log_writer.on_message_received(can.Message(
                timestamp=ts, arbitration_id=fid, is_extended_id=bool(flags & F_EXT),
                is_fd=bool(flags & F_FD), bitrate_switch=bool(flags & F_BRS),
                is_error_frame=bool(flags & F_ERR), data=data, channel=self.targets.log_label,
                is_rx=ids is None or fid not in ids))
        except OSError as exc:  # a full disk...: the loop is told through the ring's header
            self.log_error = exc
            return
        self.logged += 1

    def log_failed(self) -> OSError | None:
        """The frame log's first failed write, from either way of writing it."""
        if self.recorder is not None and self.recorder.error is not None:
            return self.recorder.error
        return self.log_error

    def part(self, what: int, part: int, parts: int, chunk: bytes) -> None:
        if part == 0:
            self.parts = []
        self.parts.append(chunk)
        if part == parts - 1 and len(self.parts) == parts:
            self.blob(what, b"".join(self.parts))
            self.parts = []

    def blob(self, what: int, data: bytes) -> None:
        import json

        if what == B_HEALTH:
            if self.writer is not None:
                from .health import HealthSample

                self.samples.append(HealthSample.unpack(data, self.writer.layout))
            return
        value = json.loads(data)
        if what == B_START:
            if self.rec is not None:
                from .health import HealthLayout
                from .writer import RunWriter

                self.writer = RunWriter(self.rec, value["period"], value["realtime"],
                                        HealthLayout.from_dict(value["layout"]))
                self.writer.start(value["mode"], value["mode_text"], value["every"])
            return
        self.later.append((what, value))

    def drain_socket(self, wait: float = 0.0) -> None:
        if self.recorder is not None:
            self.recorder.drain(wait)

    def send(self) -> None:
        """What came since the last batch: rows first (health samples count their missing inputs)."""
        w = self.writer
        rows, self.rows = self.rows, []
        samples, self.samples = self.samples, []
        later, self.later = self.later, []
        if w is None:
            return
        import numpy as np

        from dyrac.loop.trace import CycleRow

        if rows:
            a = np.asarray(rows)
            w.rows(CycleRow._make(a[:, i] for i in range(len(COLUMNS))))
            if w.realtime:
                w.timing(a[:, 1].astype(np.int64), a[:, len(COLUMNS)])
        w.health(samples)
        for what, v in later:
            if what == B_STATE:
                w.node_state(v[0] * w.period, v[1], v[2], v[3])
            elif what == B_HALT:
                w.halt(v[0], v[1])
            elif what == B_SAFETY:
                for t, kind, node, detail in v:
                    w.safety(t, kind, node, detail)
            elif what == B_END:
                w.end(v[0], v[1], v[2])

    def close(self) -> str:
        """Close the outputs; the frame log's (else the recording's) write error as the run
        reports it, or ""."""
        from dyrac.hal.files import WriteError

        text = ""
        try:
            if self.log_writer is not None:
                try:
                    self.log_writer.stop()
                except OSError as exc:
                    self.log_error = self.log_error or exc
                if self.log_error is not None:
                    e = self.log_error
                    text = f"{self.targets.log}: writing the frame log failed ({e.strerror or e})"
            if self.recorder is not None:
                try:
                    self.recorder.close()
                except WriteError as exc:
                    text = str(exc.strerror)
                self.logged = self.recorder.frames
        finally:
            if self.rec is not None:
                from .recording import close_recording

                try:
                    close_recording(self.rec, self.targets.rrd)
                except WriteError as exc:  # the recording's file: reported as the log's is
                    text = text or str(exc.strerror)
        return text


def _buffer(shm: shared_memory.SharedMemory) -> memoryview:
    """The shared memory's bytes (``buf`` is None only once it is closed)."""
    buf = shm.buf
    assert buf is not None
    return buf


def _consume(name: str, capacity: int, targets: OffloadTargets, conn: Any) -> None:
    """The consumer process: drain the ring into Rerun and the frame log until it is closed."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when it ends
    shm = shared_memory.SharedMemory(name=name)
    buf = _buffer(shm)
    c = _Consumer(targets)
    n_rows = n_frames = 0
    error = log_error = ""
    flagged = False
    try:
        c.open()
        conn.send({"ready": True})
    except Exception as exc:  # reported to the parent, which says it in one line
        from dyrac.hal.bus import BusError

        from . import TelemetryError

        text = str(exc) if isinstance(exc, (TelemetryError, BusError)) else \
            f"telemetry process: {type(exc).__name__}: {exc}"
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
                    c.rows.append(_ROW.unpack_from(buf, off)[1:])
                    n_rows += 1
                elif kind == KIND_FRAME:
                    _, ts, fid, flags, length, data = _FRAME.unpack_from(buf, off)
                    n_frames += 1
                    c.frame(ts, fid, flags, data[:length])
                elif kind == KIND_BLOB:
                    _, what, part, parts, length, chunk = _BLOB.unpack_from(buf, off)
                    c.part(what, part, parts, chunk[:length])
                tail += 1
            _U64.pack_into(buf, 8, tail)
            c.drain_socket()
            if not flagged and (failed := c.log_failed()) is not None:  # the loop halts on it
                _U64.pack_into(buf, _LOG_ERRNO, failed.errno or 5)  # EIO when it has none
                _U64.pack_into(buf, _LOG_FAILED, 1)
                flagged = True
            now = time.monotonic()
            if (c.rows or c.later or c.samples) and (now - last_send >= targets.interval or closed):
                c.send()
                last_send = now
                if targets.slow:
                    time.sleep(targets.slow)
            if closed and tail >= _U64.unpack_from(buf, 0)[0]:
                if c.recorder is not None:  # frames still in the socket
                    c.recorder.settle()
                break
            if tail >= head:
                # a sleep, not a wait on the bus: frames queue in the socket meanwhile and
                # their senders (the loop) wake nobody here (drained once per pass above)
                time.sleep(0.002)
    except Exception as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    finally:
        try:
            log_error = c.close()
        except Exception as exc:
            error = error or f"{type(exc).__name__}: {exc}"
        failed = c.log_failed()
        del buf
        shm.close()
        conn.send({"done": True, "rows": n_rows, "frames": n_frames, "logged": c.logged, "error": error,
                   "log_error": log_error, "log_errno": (failed.errno or 5) if failed is not None else 0})
        conn.close()


def start_offload(cfg: dict[str, Any], rrd: str | Path | None, connect: str | None, viewer: bool,
                  log: "str | LogSpec | None", interval: float | None = None,
                  name: str | None = None) -> Offload | None:
    """The run's consumer process for these outputs (None when there is nothing to consume).

    On SocketCAN and ``unixcan`` the consumer logs frames from a bus of its own;
    on any other interface the loop's process opens a listening bus (drained once
    a cycle into the ring): python-can's in-process interfaces cannot be shared
    across processes, and an adapter may not allow a second handle.

    :param log: the frame log (a path, or a :class:`~dyrac.hal.log.LogSpec` with rotation).
    :param name: the recording's name.
    """
    from dyrac.hal.bus import open_bus
    from dyrac.hal.log import LogSpec, check_log_path
    from dyrac.harness.parts import bus_config, protocol_from

    from . import TelemetryError

    if not (rrd or connect or viewer or log):
        return None
    spec = LogSpec.of(log)
    if spec is not None:
        check_log_path(spec)
    protocol = protocol_from(cfg)
    bc = bus_config(cfg, protocol)
    own = bc.interface in ("socketcan", "unixcan")  # buses another process can open on the channel
    tap = open_bus(bc) if spec is not None and not own else None
    loop_ids = frozenset(m.frame_id for m in protocol.messages if "MASTER" in m.senders)
    targets = OffloadTargets(rrd=rrd, connect=connect, viewer=viewer,
                             log=str(spec.path) if spec is not None else None,
                             log_bus=bc if (spec is not None and own) else None,
                             interval=interval or 0.25, name=name,
                             log_max_bytes=spec.max_bytes if spec else 0,
                             log_max_seconds=spec.max_seconds if spec else 0.0,
                             log_label=str(cfg["bus"]["channel"]), local_ids=loop_ids)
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
