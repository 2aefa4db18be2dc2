"""The telemetry consumer of a running loop: batches into Rerun, off the loop's path.

:class:`LoopTelemetry` is one of the loop's listeners
(:class:`~dyrac.loop.listener.LoopListener`), given to it when it is built.
In the cycle it only appends the cycle's row to a list, a tuple when hal
reports a node's state change, and every 50 ms of bench time a health sample
(:class:`~dyrac.telemetry.health.HealthSampler`: copies of the endpoint's
counters); a batch takes what is new and writes it through
:class:`~dyrac.telemetry.writer.RunWriter` (each column with one
``send_columns`` call). It also reads, per batch, the real-time clock's wake
times (period and lateness per cycle) and the run's safety events.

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

The health series have the samples' resolution (50 ms of bench time)
whichever way the batches go.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
import rerun as rr

from dyrac.dbc import NodeState
from dyrac.hal.devices import NodeStatus
from dyrac.loop.listener import LoopListener
from dyrac.loop.clock import RealTimeClock
from dyrac.loop.impedance import MODE_TEXT
from dyrac.loop.runner import RunResult, TeleopLoop
from dyrac.loop.trace import CycleRow, columns_of

from .health import HealthSample, HealthSampler
from .taskview import TaskView
from .writer import RunWriter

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
        self._samples: deque[HealthSample] = deque()  # appended by the loop, taken by a batch
        self._stop_logged = False
        self._wake_sent = 0
        self._safety_seen = 0
        self._finished = False
        self.writer: RunWriter | None = None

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
        self._sampler = HealthSampler(loop.master.endpoint, loop.period)
        self._sample_due = self._sampler.due
        self.writer = RunWriter(self.rec, loop.period, loop.clock.realtime, self._sampler.layout,
                                self.screen_rate)
        mode = loop.controller.law.mode
        self.writer.start(mode, MODE_TEXT.get(mode, mode), self._sampler.every)
        self._events_log = getattr(loop, "events", None)
        if self.interval is not None:
            self._thread = threading.Thread(target=self._run, name="dyrac-telemetry", daemon=True)
            self._thread.start()

    def on_cycle(self, row: CycleRow) -> None:
        rows = self._rows
        rows.append(row)
        cycle = row[1]
        if self._sample_due(cycle):  # every 50 ms of bench time: copies of a few counters
            self._samples.append(self._sampler.take(cycle))
        if self._thread is None and len(rows) >= INLINE_BATCH:
            self.pump()

    def on_node_state(self, cycle: int, node: str, status: NodeStatus) -> None:
        self._state_events.append((cycle, node, status))

    def on_halt(self, cycle: int, reason: str | None) -> None:
        if reason is not None:
            self._halt = (cycle, reason)

    # -- the consumer ----------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.wait(self.interval):
                self.pump()
        except BaseException as exc:  # reported by finish(), never kills the loop
            self.error = exc

    def pump(self) -> int:
        """Send everything new since the last batch; returns the rows sent."""
        with self._lock:
            return self._pump()

    @property
    def _out(self) -> RunWriter:
        """The run's writer (made by :meth:`start`, before anything is sent)."""
        assert self.writer is not None
        return self.writer

    @property
    def _loop(self) -> TeleopLoop:
        """The loop being watched (given to :meth:`start`)."""
        assert self.loop is not None
        return self.loop

    def _pump(self) -> int:
        c0 = time.thread_time()
        try:
            return self._send()
        finally:
            self.cpu_s += time.thread_time() - c0

    def _send(self) -> int:
        writer = self._out
        # samples first: each sample's row was appended before it, so it is in the rows taken
        samples: list[HealthSample] = []
        while self._samples:  # deque.popleft is atomic: the loop may append meanwhile
            samples.append(self._samples.popleft())
        buf = self._rows
        end = len(buf)
        taken = buf[:end]
        del buf[:end]  # the loop may append meanwhile: only the rows taken go
        n = len(taken)
        if n:
            cols = columns_of(taken)  # one array per column, by name
            writer.rows(cols, pause=_yield)
            self.rows_sent += n
            if self._loop.clock.realtime:
                self._timing()
            for fn in self.on_batch:
                fn(cols)
        writer.health(samples)
        self._events()
        if self._halt is not None and not self._stop_logged:
            self._stop_logged = True
            writer.halt(*self._halt)
        self.batches += 1
        return n

    def _timing(self) -> None:
        traced = self.rows_sent  # cycles of this run sent
        clock = self._loop.clock
        assert isinstance(clock, RealTimeClock)  # asked for in real time only
        wake = clock.wake_times(self._wake_sent)[: traced - self._wake_sent]
        if not len(wake):
            return
        k = np.arange(self._wake_sent, self._wake_sent + len(wake))
        self._out.timing(k, wake - k * self._period)
        self._wake_sent += len(wake)

    def _events(self) -> None:
        events = self._state_events
        taken = []
        while events:  # deque.popleft is atomic: the loop may append meanwhile
            taken.append(events.popleft())
        for cycle, node, status in taken:
            self._out.node_state(cycle * self._period, node, status.text(compact=True),
                                   status.state == NodeState.FAULT)
        log = self._events_log
        if log is not None:
            new = log.events[self._safety_seen:]  # appended only: a slice is a consistent copy
            self._safety_seen += len(new)
            for ev in sorted(new, key=lambda e: e.t):
                self._out.safety(ev.t, ev.kind, ev.node, ev.detail)
        self._out.task(self.task.drain())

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
                if result.stop_reason and not self._stop_logged:
                    self._out.halt(result.cycles, result.stop_reason)
                self._out.end(result.cycles, result.sim_time_s, result.stop_reason)
        if self.error is not None:
            raise RuntimeError(f"telemetry consumer failed: {self.error}") from self.error


def _yield() -> None:
    time.sleep(0)  # let a waiting loop thread have the GIL between columns
