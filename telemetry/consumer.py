"""The telemetry consumer of a running loop: batches into Rerun, off the loop's path.

:class:`LoopTelemetry` is one of the loop's listeners
(:class:`~dyrac.loop.listener.LoopListener`), given to it when it is built.
In the cycle it only appends the cycle's row to a list, and a tuple when hal
reports a node's state change; a batch takes the rows not sent yet and sends
each column with one ``send_columns`` call. It also samples, per batch, what
only counters hold (frames per message, E2E outcomes, overruns) and the
real-time clock's wake times (period and lateness per cycle).

The GIL. The consumer's Python work holds the interpreter lock, which the
loop needs too. Between two columns it gives the lock up (``sleep(0)``), so
a loop thread waking for its next deadline waits at most one column's send
(a few hundred microseconds) instead of CPython's 5 ms switch interval.

When it runs:

* ``interval`` seconds of wall time (default :data:`DEFAULT_INTERVAL`): a
  thread wakes, sends what is new, sleeps. That is what a live viewer
  needs, on the bench (real time) and in simulation.
* ``interval=None``: no thread; rows are sent from the loop's thread each
  time :data:`INLINE_BATCH` of them are waiting, and the rest by
  :meth:`finish`. In lockstep with only a file to write this costs the loop
  no second thread (``benchmarks/bench_telemetry.py`` measures both), and
  memory stays bounded however long the run.

Bench health series are computed over each batch's span of bench time, so
their resolution is the batch: ``interval`` s in real time, ``interval``
times the real-time factor in lockstep.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
import rerun as rr

from dyrac.dbc import NodeState
from dyrac.dbc.e2e import E2EStatus
from dyrac.hal.devices import NodeStatus
from dyrac.loop.listener import LoopListener
from dyrac.loop.impedance import MODE_TEXT
from dyrac.loop.runner import RunResult, TeleopLoop
from dyrac.loop.trace import COLUMNS, CycleRow, columns_of

from . import paths
from .taskview import TaskView, draw, draw_static, send_cursor

DEFAULT_INTERVAL = 0.25  #: s of wall time between batches
DEFAULT_SCREEN_RATE = 100.0  #: Hz, rate of the task view's cursor (a screen's refresh)
INLINE_BATCH = 1 << 13  #: rows kept before a batch is sent from the loop's thread (no consumer thread)


class LoopTelemetry(LoopListener):
    """Sends a loop's trace, events, timing and bus health to a recording.

    :param rec: the recording (see :func:`dyrac.telemetry.recording.open_recording`).
    :param interval: s of wall time between batches, or None for one batch at the end.
    :param screen_rate: Hz of the task view's cursor.
    :param task: the task view to draw (a task runner drives it); a new one by default.
    """

    def __init__(self, rec: rr.RecordingStream, interval: float | None = DEFAULT_INTERVAL,
                 screen_rate: float = DEFAULT_SCREEN_RATE, task: TaskView | None = None) -> None:
        if interval is not None and not interval > 0:
            raise ValueError("interval must be positive or None")
        if not screen_rate > 0:
            raise ValueError("screen_rate must be positive")
        self.rec = rec
        self.interval = interval
        self.screen_rate = screen_rate
        self.task = task if task is not None else TaskView()
        self.loop: TeleopLoop | None = None
        self.batches = 0
        self.rows_sent = 0
        self.cpu_s = 0.0  #: CPU time spent sending batches (in whichever thread did)
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._state_events: deque[tuple[int, str, NodeStatus]] = deque()  # appended by the loop
        self._rows: list[CycleRow] = []  # appended by the loop, taken by a batch
        self._halt: tuple[int, str] | None = None
        self.on_batch: list[Any] = []  #: called with each batch's columns (a CycleRow of arrays)
        self._stop_logged = False
        self._wake_sent = 0
        self._last_wake: float | None = None
        self._last_counts: tuple[int, dict[str, int], dict[str, int]] | None = None
        self._last_wall = 0.0
        self._missing_total = 0
        self._finished = False

    @property
    def period(self) -> float:
        """The loop's cycle period, s (known once attached)."""
        return self._period

    # -- the loop's listener ----------------------------------------------------------
    def on_start(self, loop: TeleopLoop) -> None:
        """The loop is about to run: lay out the recording, start the consumer thread."""
        if self.loop is not None:
            raise RuntimeError("telemetry is already attached to a loop")
        self.loop = loop
        self._period = loop.period
        self._period_ns = int(round(self._period * 1e9))
        self._decimate = max(1, int(round(1.0 / (self.screen_rate * self._period))))
        ep = loop.master.endpoint
        self._rx_names = tuple(sorted(ep.e2e_counts()))
        self._tx_names = tuple(sorted(ep.tx_counts()))
        self._static()
        mode = loop.controller.law.mode
        self._log_text(0.0, f"mode {MODE_TEXT.get(mode, mode)}, "
                       f"{'real-time' if loop.clock.realtime else 'lockstep'} clock", "INFO")
        self._state(0.0, "mode", mode)
        self._last_counts = (0, self._rx_counts(), ep.tx_counts())
        self._last_wall = time.perf_counter()
        if self.interval is not None:
            self._thread = threading.Thread(target=self._run, name="dyrac-telemetry", daemon=True)
            self._thread.start()

    def on_cycle(self, row: CycleRow) -> None:
        rows = self._rows
        rows.append(row)
        if self._thread is None and len(rows) >= INLINE_BATCH:
            self.pump()

    def on_node_state(self, cycle: int, node: str, status: NodeStatus) -> None:
        self._state_events.append((cycle, node, status))

    def on_halt(self, cycle: int, reason: str | None) -> None:
        if reason is not None:
            self._halt = (cycle, reason)

    def _static(self) -> None:
        rec = self.rec
        for column in COLUMNS:
            if column != "t":
                rec.log(paths.trace_path(column), rr.SeriesLines(names=[column]), static=True)
        rec.log(paths.TIMING_PERIOD, rr.SeriesLines(names=["period"]), static=True)
        rec.log(paths.TIMING_LATENESS, rr.SeriesLines(names=["lateness"]), static=True)
        rec.log(paths.TIMING_OVERRUNS, rr.SeriesLines(names=["overruns"]), static=True)
        rec.log(paths.TIMING_WALL, rr.SeriesLines(names=["wall time per cycle"]), static=True)
        rec.log(paths.BUS_RX_FPS, rr.SeriesLines(names=list(self._rx_names)), static=True)
        rec.log(paths.BUS_TX_FPS, rr.SeriesLines(names=list(self._tx_names)), static=True)
        rec.log(paths.BUS_ERRORS, rr.SeriesLines(names=list(paths.ERROR_SERIES)), static=True)
        draw_static(rec)

    # -- the consumer ----------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.wait(self.interval):
                self.pump()
        except BaseException as exc:  # reported by finish(), never kills the loop
            self.error = exc

    def _t(self, cycle: int) -> float:
        return cycle * self._period

    def _index(self, cycles: np.ndarray) -> rr.TimeColumn:
        ns = cycles.astype(np.int64) * self._period_ns
        return rr.TimeColumn(paths.TIMELINE, duration=ns.view("timedelta64[ns]"))

    def _rx_counts(self) -> dict[str, int]:
        return {name: sum(c.values()) for name, c in self.loop.master.endpoint.e2e_counts().items()}

    def pump(self) -> int:
        """Send everything new since the last batch; returns the rows sent."""
        with self._lock:
            return self._pump()

    def _pump(self) -> int:
        c0 = time.thread_time()
        try:
            return self._send()
        finally:
            self.cpu_s += time.thread_time() - c0

    def _send(self) -> int:
        loop = self.loop
        rec = self.rec
        # one snapshot: the rows done and the counters that go with them
        buf = self._rows
        end = len(buf)
        counters = (self._rx_counts(), loop.master.endpoint.tx_counts(),
                    loop.master.endpoint.e2e_counts())
        taken = buf[:end]
        del buf[:end]  # the loop may append meanwhile: only the rows taken go
        n = len(taken)
        if n:
            cols = columns_of(taken)  # one array per column, by name
            cycles = cols.cycle
            index = self._index(cycles)
            for column, values in zip(COLUMNS, cols):
                if column != "t":
                    rec.send_columns(paths.trace_path(column), indexes=[index],
                                     columns=rr.Scalars.columns(scalars=values))
                    time.sleep(0)  # let a waiting loop thread have the GIL between columns
            keep = (cycles.astype(np.int64) % self._decimate) == 0
            send_cursor(rec, cycles[keep].astype(np.int64) * self._period_ns, cols.tool_pos[keep])
            self._missing_total += int(cols.missing.sum())
            self.rows_sent += n
            last_cycle = int(cycles[-1])
            self._timing(last_cycle, n)
            self._bus(last_cycle, *counters)
            for fn in self.on_batch:
                fn(cols)
        self._events()
        if self._halt is not None and not self._stop_logged:
            self._stop_logged = True
            self._log_text(self._t(self._halt[0]), f"halt: {self._halt[1]}", "ERROR")
        self.batches += 1
        return n

    def _timing(self, last_cycle: int, n: int) -> None:
        rec, loop = self.rec, self.loop
        now = time.perf_counter()
        t_ns = np.array([last_cycle * self._period_ns], dtype=np.int64).view("timedelta64[ns]")
        index = rr.TimeColumn(paths.TIMELINE, duration=t_ns)
        rec.send_columns(paths.TIMING_WALL, indexes=[index],
                         columns=rr.Scalars.columns(scalars=[(now - self._last_wall) / n * 1e6]))
        self._last_wall = now
        rec.send_columns(paths.TIMING_OVERRUNS, indexes=[index],
                         columns=rr.Scalars.columns(scalars=[float(loop.clock.overruns)]))
        if not loop.clock.realtime:
            return
        traced = self.rows_sent  # cycles of this run sent
        wake = loop.clock.wake_times(self._wake_sent)[: traced - self._wake_sent]
        if not len(wake):
            return
        k = np.arange(self._wake_sent, self._wake_sent + len(wake))
        lateness = (wake - k * self._period) * 1e6
        prev = self._last_wake if self._last_wake is not None else wake[0] - self._period
        period = np.diff(np.concatenate([[prev], wake])) * 1e6
        index = self._index(k)
        rec.send_columns(paths.TIMING_LATENESS, indexes=[index], columns=rr.Scalars.columns(scalars=lateness))
        rec.send_columns(paths.TIMING_PERIOD, indexes=[index], columns=rr.Scalars.columns(scalars=period))
        self._last_wake = float(wake[-1])
        self._wake_sent += len(wake)

    def _bus(self, last_cycle: int, rx: dict[str, int], tx: dict[str, int],
             counts: dict[str, dict[str, int]]) -> None:
        rec, ep = self.rec, self.loop.master.endpoint
        c0, rx0, tx0 = self._last_counts
        span = (last_cycle + 1 - c0) * self._period
        self._last_counts = (last_cycle + 1, rx, tx)
        if span <= 0:
            return
        t_ns = np.array([last_cycle * self._period_ns], dtype=np.int64).view("timedelta64[ns]")
        index = rr.TimeColumn(paths.TIMELINE, duration=t_ns)
        rx_fps = [(rx.get(m, 0) - rx0.get(m, 0)) / span for m in self._rx_names]
        tx_fps = [(tx.get(m, 0) - tx0.get(m, 0)) / span for m in self._tx_names]
        rec.send_columns(paths.BUS_RX_FPS, indexes=[index],
                         columns=rr.Scalars.columns(scalars=rx_fps).partition([len(rx_fps)]))
        rec.send_columns(paths.BUS_TX_FPS, indexes=[index],
                         columns=rr.Scalars.columns(scalars=tx_fps).partition([len(tx_fps)]))
        crc = sum(c.get(E2EStatus.ERROR.name, 0) for c in counts.values())
        counter = sum(c.get(E2EStatus.REPEATED.name, 0) + c.get(E2EStatus.WRONG_SEQUENCE.name, 0)
                      for c in counts.values())
        gaps = sum(c.get(E2EStatus.OK_SOME_LOST.name, 0) for c in counts.values())
        errors = [crc, counter, gaps, self._missing_total, ep.stats.error_frames, ep.stats.unknown_ids]
        rec.send_columns(paths.BUS_ERRORS, indexes=[index],
                         columns=rr.Scalars.columns(scalars=[float(e) for e in errors])
                         .partition([len(errors)]))

    def _events(self) -> None:
        events = self._state_events
        taken = []
        while events:  # deque.popleft is atomic: the loop may append meanwhile
            taken.append(events.popleft())
        for cycle, node, status in taken:
            text = status.text(compact=True)
            t = self._t(cycle)
            self._state(t, node, text)
            level = "ERROR" if status.state == NodeState.FAULT else "INFO"
            self._log_text(t, f"{node} {text}", level)
        for ev in self.task.drain():
            draw(self.rec, ev)

    def _time(self, t: float) -> None:
        self.rec.set_time(paths.TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))

    def _log_text(self, t: float, text: str, level: str) -> None:
        self._time(t)
        self.rec.log(paths.EVENTS, rr.TextLog(text, level=level))

    def _state(self, t: float, node: str, text: str) -> None:
        self._time(t)
        self.rec.log(paths.state_path(node), rr.StateChange(state=[text]))

    # -- the end -----------------------------------------------------------------------
    def finish(self, result: RunResult | None = None) -> None:
        """Stop the thread, send what is left, log how the run ended. Idempotent."""
        if self._finished or self.loop is None:
            return
        self._finished = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self._pump()
            if result is not None:
                t = self._t(result.cycles)
                if result.stop_reason:
                    if not self._stop_logged:
                        self._log_text(t, f"halt: {result.stop_reason}", "ERROR")
                    self._log_text(t, f"run stopped after {result.cycles} cycles: "
                                      f"{result.stop_reason}", "ERROR")
                else:
                    self._log_text(t, f"run ended after {result.cycles} cycles "
                                      f"({result.sim_time_s:g} s of bench time)", "INFO")
        if self.error is not None:
            raise RuntimeError(f"telemetry consumer failed: {self.error}") from self.error
