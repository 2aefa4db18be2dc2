"""The passive bus monitor: every frame decoded with the DBC, its health, into Rerun.

:class:`BusMonitor` takes frames (from a live bus or a frame log), never
sends one, and for each frame:

* looks its id up in the compiled protocol (unknown ids are counted);
* checks it with an :class:`~dyrac.dbc.e2e.E2EReceiver` of its own per message,
  exactly as a receiving node would (CRC and rolling counter);
* decodes the frames that pass into physical signal values, shown as
  :mod:`dyrac.telemetry.labels` says: quantities as plots, enumerated
  signals, a node's status and an identity as labels (never numbers).

Time. A frame gets ``capture_time``: its timestamp from the first frame on
(the kernel's or the adapter's on a live bus, the file's for a log). Once a
SYNC frame has been seen it also gets ``bench_time``: the last SYNC's cycle
times the cycle period, the same timeline the loop's own recording uses
(state frames sampled on SYNC k and commands of cycle k land at k * period).

Health, per batch: frames per second per message (over the batch's capture
time), and cumulative counts of CRC errors (E2E ERROR: corruption or wrong
data id), counter errors (REPEATED, WRONG_SEQUENCE), counter gaps (frames
lost, OK_SOME_LOST), timeouts and error frames, unknown ids. A timeout is an
outage of a cyclic message longer than :data:`TIMEOUT_PERIODS` cycle times,
counted once per outage: when the message comes back, or at a batch while
the rest of the bus goes on without it. Gaps are measured in bench time
while the SYNC counter advances (a lockstep run slower or faster than real
time is judged on its own clock), else in capture time (SYNC stopped), where
a period counts as at least :data:`CAPTURE_PERIOD_FLOOR` (a lockstep loop may
pause within one cycle for milliseconds of wall time). Node state changes
(the ``*_STATUS`` frames) are logged as events and on the node's state lane;
each message's E2E status is a label (``e2e/<MESSAGE>``) written where it
changes, and so is every enumerated signal.

On a real CAN bus a listening controller still acknowledges frames; put the
adapter in listen-only mode if even that must not happen (on SocketCAN:
``ip link set can0 type can ... listen-only on``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import can
import numpy as np
import rerun as rr

from dyrac.dbc import MessageCodec, NodeState, Protocol
from dyrac.dbc.e2e import APPLICABLE, E2EReceiver, E2EStatus
from dyrac.hal.devices import status_text

from . import paths
from .blueprint import monitor_guide
from .labels import E2E_COLORS, MessageView, message_view, state_color

TIMEOUT_PERIODS = 3.0  #: a cyclic message missing this many cycle times is a timeout
MIN_RATE_SPAN = 0.1  #: s of capture time at least behind a frames/s sample (shorter ones wait)
#: s: in capture time (SYNC not advancing) a period counts as at least this long, since a
#: lockstep loop may pause for milliseconds of wall time within one cycle
CAPTURE_PERIOD_FLOOR = 0.1


@dataclass
class MessageStats:
    """Counters of one message as the monitor saw it."""

    frames: int = 0
    valid: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    timeouts: int = 0


class _Track:
    """Per message: E2E state, pending rows, counters."""

    __slots__ = ("codec", "e2e", "decode", "cap", "bench", "status", "values", "stats",
                 "last_time", "last_bench", "is_status", "node", "last_state", "period_s",
                 "batch_frames", "out", "view", "last_e2e", "last_labels")

    def __init__(self, codec: MessageCodec, max_delta: int) -> None:
        self.codec = codec
        self.view: MessageView = message_view(codec)
        self.last_e2e = ""  #: the E2E label last written
        self.last_labels: dict[str, str] = {}  #: each label last written
        self.e2e = E2EReceiver(codec.length, codec.data_id, max_delta)
        self.decode = codec.decode
        self.cap: list[float] = []
        self.bench: list[float] = []
        self.status: list[int] = []
        self.values: list[tuple[Any, ...] | None] = []  # None: a frame refused by its E2E check
        self.stats = MessageStats()
        self.last_time: float | None = None
        self.last_bench: float | None = None
        self.is_status = codec.name.endswith("_STATUS") and codec.signal_names[:1] == ("State",)
        self.node = codec.name[: -len("_STATUS")].lower() if self.is_status else ""
        self.last_state: tuple | None = None
        self.period_s = codec.cycle_time_s
        self.batch_frames = 0
        self.out = False  #: an outage is going on, already counted


class BusMonitor:
    """Decodes frames into ``rec``; call :meth:`feed` per frame and :meth:`flush` now and then.

    :param protocol: the compiled DBC.
    :param rec: the recording (``None``: decode and count only).
    :param max_delta: largest counter jump accepted as frames lost (the bench's setting).
    """

    def __init__(self, protocol: Protocol, rec: rr.RecordingStream | None,
                 max_delta: int = 2) -> None:
        self.protocol = protocol
        self.rec = rec
        self.period = protocol.SYNC.cycle_time_s or 0.001
        self._period_ns = int(round(self.period * 1e9))
        self._tracks = {c.frame_id: _Track(c, max_delta) for c in protocol.messages}
        self._sync_id = protocol.SYNC.frame_id
        self._names = tuple(sorted(t.codec.name for t in self._tracks.values()))
        self.frames = 0
        self.unknown_ids = 0
        self.error_frames = 0
        self.cycle: int | None = None  #: cycle of the last valid SYNC
        self._t0: float | None = None
        self._batch_t0: float | None = None
        self._last_cap = 0.0
        self._events: list[tuple[float, float, str, str, str]] = []
        self._states_seen: dict[str, list[str]] = {}
        if rec is not None:
            self._static()

    # -- static --------------------------------------------------------------------------
    def _static(self) -> None:
        rec = self._stream
        colors = np.array(list(E2E_COLORS.values()), dtype=np.uint32)
        for t in self._tracks.values():
            sig = t.codec.signals
            for idx in t.view.quantities.values():
                for i in idx:
                    s = sig[i]
                    rec.log(paths.signal_path(t.codec.name, s.name),
                            rr.SeriesLines(names=[f"{s.name} ({s.unit.replace('.', ' ')})" if s.unit else s.name]),
                            static=True)
            rec.log(paths.e2e_path(t.codec.name), rr.StateConfiguration(values=list(E2E_COLORS), colors=colors),
                    static=True)
        rec.log(paths.BUS_RX_FPS, rr.SeriesLines(names=list(self._names)), static=True)
        rec.log(paths.BUS_ERRORS, rr.SeriesLines(names=list(paths.ERROR_SERIES)), static=True)
        rec.log(paths.GUIDE, rr.TextDocument(monitor_guide(self.views), media_type="text/markdown"), static=True)

    @property
    def views(self) -> list[MessageView]:
        """How every message's signals are shown, for the blueprint."""
        return [t.view for t in self._tracks.values()]

    @property
    def messages(self) -> list[tuple[str, tuple[str, ...]]]:
        """(message, signal names) of every message."""
        return [(t.codec.name, t.codec.signal_names) for t in self._tracks.values()]

    # -- per frame -----------------------------------------------------------------------
    def feed(self, msg: can.Message) -> None:
        """Take one frame (never sent anywhere)."""
        self.frames += 1
        if self._t0 is None:
            self._t0 = msg.timestamp
            self._batch_t0 = 0.0
        cap = msg.timestamp - self._t0
        self._last_cap = cap
        if msg.is_error_frame:
            self.error_frames += 1
            return
        track = self._tracks.get(msg.arbitration_id)
        if track is None or msg.is_extended_id or msg.is_remote_frame:
            self.unknown_ids += 1
            return
        data = msg.data
        status = track.e2e.check(data)
        st = track.stats
        st.frames += 1
        track.batch_frames += 1
        name = status.name
        st.statuses[name] = st.statuses.get(name, 0) + 1
        values = None
        if status in APPLICABLE:
            values = track.decode(data)
            st.valid += 1
            if msg.arbitration_id == self._sync_id:
                self.cycle = int(values[0])
        bench = self.cycle * self.period if self.cycle is not None else math.nan
        self._timeout_check(track, cap, bench)
        track.cap.append(cap)
        track.bench.append(bench)
        track.status.append(int(status))
        track.values.append(values)
        if values is not None and track.is_status and values != track.last_state:
            track.last_state = values
            self._state_event(track, cap, bench, values)

    @staticmethod
    def _late(track: _Track, cap: float, bench: float) -> bool:
        """The message's last frame is more than TIMEOUT_PERIODS periods ago.

        In bench time while SYNC advances; else in capture time, with the period
        at least CAPTURE_PERIOD_FLOOR.
        """
        if track.last_time is None or not track.period_s:
            return False
        lb = track.last_bench
        if lb is not None and not math.isnan(lb) and not math.isnan(bench) and bench > lb:
            return bench - lb > TIMEOUT_PERIODS * track.period_s + 1e-9
        return cap - track.last_time > TIMEOUT_PERIODS * max(track.period_s, CAPTURE_PERIOD_FLOOR)

    def _timeout_check(self, track: _Track, cap: float, bench: float) -> None:
        if not track.out and self._late(track, cap, bench):
            track.stats.timeouts += 1
        track.out = False
        track.last_time, track.last_bench = cap, bench

    def _outages(self) -> None:
        """Count cyclic messages silent for too long while the bus goes on (once per outage)."""
        bench = self.cycle * self.period if self.cycle is not None else math.nan
        for track in self._tracks.values():
            if not track.out and self._late(track, self._last_cap, bench):
                track.stats.timeouts += 1
                track.out = True

    def _state_event(self, track: _Track, cap: float, bench: float, values: tuple) -> None:
        state, faults = int(values[0]), int(values[1])
        text = status_text(state, faults, compact=True)
        level = "ERROR" if state == NodeState.FAULT else "INFO"
        self._events.append((cap, bench, track.node, text, level))

    # -- batches -------------------------------------------------------------------------
    def _index(self, cap: np.ndarray, bench: np.ndarray | None) -> list[rr.TimeColumn]:
        out = [rr.TimeColumn(paths.CAPTURE_TIMELINE,
                             duration=np.round(cap * 1e9).astype(np.int64).view("timedelta64[ns]"))]
        if bench is not None:
            out.append(rr.TimeColumn(paths.TIMELINE,
                                     duration=np.round(bench * 1e9).astype(np.int64).view("timedelta64[ns]")))
        return out

    @property
    def _stream(self) -> rr.RecordingStream:
        """The recording: what logs is reached only with one (:meth:`flush` without one drops)."""
        assert self.rec is not None
        return self.rec

    def flush(self) -> int:
        """Send the pending rows and a health sample; returns the frames sent."""
        if self.rec is None:
            self._outages()
            for track in self._tracks.values():
                for column in (track.cap, track.bench, track.status, track.values):
                    column.clear()
                track.batch_frames = 0
            self._events.clear()
            return 0
        rec = self._stream
        sent = 0
        self._outages()
        for track in self._tracks.values():
            n = len(track.cap)
            if not n:
                continue
            cap = np.asarray(track.cap)
            bench = np.asarray(track.bench)
            ok = np.array([v is not None for v in track.values])
            name = track.codec.name
            quantities = [i for idx in track.view.quantities.values() for i in idx]
            e2e_rows = self._changes(track, [E2EStatus(x).name for x in track.status])
            label_rows = self._label_changes(track)
            for has_bench in (True, False):
                sel = ~np.isnan(bench) if has_bench else np.isnan(bench)
                if not sel.any():
                    continue
                self._send_labels(paths.e2e_path(name), e2e_rows, sel, cap, bench, has_bench)
                for label, rows in label_rows.items():
                    self._send_labels(paths.signal_path(name, label), rows, sel, cap, bench, has_bench)
                good = sel & ok
                if good.any() and quantities:
                    values = np.array([v for v, g in zip(track.values, good) if g], dtype=float)
                    index = self._index(cap[good], bench[good] if has_bench else None)
                    for i in quantities:
                        rec.send_columns(paths.signal_path(name, track.codec.signals[i].name), indexes=index,
                                         columns=rr.Scalars.columns(scalars=values[:, i]))
            sent += n
            for column in (track.cap, track.bench, track.status, track.values):
                column.clear()
        self._health()
        for ev_cap, ev_bench, node, text, level in self._events:
            seen = self._states_seen.setdefault(node, [])
            if text not in seen:  # each status in its state's colour
                seen.append(text)
                rec.log(paths.state_path(node), rr.StateConfiguration(
                    values=list(seen), colors=np.array([state_color(x) for x in seen], dtype=np.uint32)),
                    static=True)
            self._time(ev_cap, ev_bench)
            rec.log(paths.EVENTS, rr.TextLog(f"{node} {text}", level=level))
            rec.log(paths.state_path(node), rr.StateChange(state=[text]))
        self._events.clear()
        return sent

    @staticmethod
    def _changes(track: _Track, labels: list[str], key: str | None = None) -> list[tuple[int, str]]:
        """(row, label) where ``labels`` differ from the one before (the last batch's included)."""
        last = track.last_e2e if key is None else track.last_labels.get(key, "")
        out = []
        for i, label in enumerate(labels):
            if label and label != last:
                out.append((i, label))
                last = label
        if key is None:
            track.last_e2e = last
        else:
            track.last_labels[key] = last
        return out

    def _label_changes(self, track: _Track) -> dict[str, list[tuple[int, str]]]:
        view = track.view
        names = view.label_names()
        if not names:
            return {}
        per: dict[str, list[str]] = {n: [] for n in names}
        for v in track.values:
            labels = view.labels(v) if v is not None else {}
            for n in names:
                per[n].append(labels.get(n, ""))
        return {n: self._changes(track, per[n], key=n) for n in names}

    def _send_labels(self, entity: str, rows: list[tuple[int, str]], sel: np.ndarray, cap: np.ndarray,
                     bench: np.ndarray, has_bench: bool) -> None:
        rows = [(i, text) for i, text in rows if sel[i]]
        if not rows:
            return
        if entity.endswith("/State"):  # a node's status: in its state's colour, as on the state lanes
            seen = self._states_seen.setdefault(entity, [])
            new = [text for _, text in rows if text not in seen]
            if new:
                seen.extend(dict.fromkeys(new))
                self._stream.log(entity, rr.StateConfiguration(
                    values=list(seen), colors=np.array([state_color(x) for x in seen], dtype=np.uint32)),
                    static=True)
        idx = np.array([i for i, _ in rows])
        self._stream.send_columns(entity, indexes=self._index(cap[idx], bench[idx] if has_bench else None),
                              columns=rr.StateChange.columns(state=[text for _, text in rows]))

    def _time(self, cap: float, bench: float) -> None:
        self._stream.set_time(paths.CAPTURE_TIMELINE, duration=np.timedelta64(int(round(cap * 1e9)), "ns"))
        if not math.isnan(bench):
            self._stream.set_time(paths.TIMELINE, duration=np.timedelta64(int(round(bench * 1e9)), "ns"))
        else:
            self._stream.disable_timeline(paths.TIMELINE)

    def errors(self) -> dict[str, int]:
        """The cumulative error counts, as in :data:`dyrac.telemetry.paths.ERROR_SERIES`."""
        st = [t.stats for t in self._tracks.values()]
        return {
            "crc_errors": sum(s.statuses.get(E2EStatus.ERROR.name, 0) for s in st),
            "counter_errors": sum(s.statuses.get(E2EStatus.REPEATED.name, 0)
                                  + s.statuses.get(E2EStatus.WRONG_SEQUENCE.name, 0) for s in st),
            "lost_frames": sum(s.statuses.get(E2EStatus.OK_SOME_LOST.name, 0) for s in st),
            "timeouts": sum(s.timeouts for s in st),
            "error_frames": self.error_frames,
            "unknown_ids": self.unknown_ids,
        }

    def _health(self) -> None:
        """A health sample: errors at every batch, frames/s over windows of MIN_RATE_SPAN s or more."""
        if self._batch_t0 is None:
            return
        span = self._last_cap - self._batch_t0
        bench = self.cycle * self.period if self.cycle is not None else math.nan
        index = self._index(np.array([self._last_cap]), None if math.isnan(bench) else np.array([bench]))
        errors = [float(v) for v in self.errors().values()]
        self._stream.send_columns(paths.BUS_ERRORS, indexes=index,
                              columns=rr.Scalars.columns(scalars=errors).partition([len(errors)]))
        if span >= MIN_RATE_SPAN:
            by_name = {t.codec.name: t for t in self._tracks.values()}
            fps = [by_name[n].batch_frames / span for n in self._names]
            self._stream.send_columns(paths.BUS_RX_FPS, indexes=index,
                                  columns=rr.Scalars.columns(scalars=fps).partition([len(fps)]))
            for t in self._tracks.values():
                t.batch_frames = 0
            self._batch_t0 = self._last_cap

    def summary(self) -> dict[str, object]:
        """What was seen: frames, per message counts and statuses, errors."""
        return {
            "frames": self.frames,
            "capture_time_s": round(self._last_cap, 6),
            "last_cycle": self.cycle,
            "errors": self.errors(),
            "messages": {t.codec.name: {"frames": t.stats.frames, "valid": t.stats.valid,
                                        "e2e": dict(sorted(t.stats.statuses.items())),
                                        "timeouts": t.stats.timeouts}
                         for t in sorted(self._tracks.values(), key=lambda t: t.codec.frame_id)
                         if t.stats.frames},
        }


def monitor_frames(monitor: BusMonitor, frames: Iterable[can.Message], interval: float = 0.25,
                   until: float | None = None, flush_every: int = 100_000) -> None:
    """Feed a finite source (a log) to ``monitor``, as fast as it reads.

    A batch (and a health sample) every ``interval`` s of capture time, or
    every ``flush_every`` frames; ``until`` limits the capture time (s).
    """
    n = 0
    next_flush = interval
    for msg in frames:
        if monitor._t0 is not None:
            cap = msg.timestamp - monitor._t0
            if until is not None and cap > until:
                break
            if cap >= next_flush:
                monitor.flush()
                next_flush = cap + interval
        monitor.feed(msg)
        n += 1
        if n % flush_every == 0:
            monitor.flush()
    monitor.flush()


def monitor_bus(monitor: BusMonitor, bus: can.BusABC, stop: Callable[[], bool], duration: float | None = None,
                interval: float = 0.25, poll: float = 0.05) -> None:
    """Feed a live bus to ``monitor`` until ``stop()`` or ``duration`` s of wall time.

    A reader thread does nothing but take frames off the bus into a queue, so
    that the kernel's (or the adapter's) receive buffer is emptied while this
    thread decodes and sends batches to Rerun; at 7 frames per millisecond a
    socket buffer of a few hundred frames would otherwise overflow during a
    batch. Only ``recv`` is ever called on ``bus``.
    """
    queue: deque[can.Message] = deque()
    done = threading.Event()
    errors: list[BaseException] = []

    def reader() -> None:
        recv = bus.recv
        try:
            while not done.is_set():
                msg = recv(poll)
                while msg is not None:
                    queue.append(msg)
                    msg = recv(0.0)
        except BaseException as exc:  # reported below, never lost
            errors.append(exc)

    th = threading.Thread(target=reader, name="dyrac-monitor-rx", daemon=True)
    th.start()
    feed = monitor.feed
    t_end = None if duration is None else time.monotonic() + duration
    next_flush = time.monotonic() + interval
    try:
        while not stop() and th.is_alive():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            n = len(queue)
            for _ in range(n):
                feed(queue.popleft())
            if time.monotonic() >= next_flush:
                monitor.flush()
                next_flush = time.monotonic() + interval
            elif not n:
                time.sleep(0.002)
    finally:
        done.set()
        th.join(2.0)
        while queue:
            feed(queue.popleft())
        monitor.flush()
    if errors:
        raise errors[0]


