"""What a run's recording holds, written in batches: the one writer of both consumers.

:class:`RunWriter` turns what a run produced (trace rows as columns, health
samples, wake-up lateness, node status changes, events, task view changes)
into the recording's entities (:mod:`dyrac.telemetry.paths`), with
``send_columns`` wherever there is more than one row. The in-process
consumer (:mod:`dyrac.telemetry.consumer`) and the consumer process of a
real-time run (:mod:`dyrac.telemetry.offload`) both write through it, so a
recording looks the same whichever made it.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import rerun as rr

from dyrac.loop.trace import COLUMNS

from . import paths
from .blueprint import NOT_PLOTTED, run_guide
from .health import HealthLayout, HealthSample, health_series
from .labels import E2E_COLORS, state_color
from .taskview import TaskEvent, draw, draw_static, send_cursor

#: level of each safety event kind in the events log
SAFETY_LEVELS = {"fault_injected": "WARN", "detected": "WARN", "limited": "WARN", "safe_state": "ERROR"}


class RunWriter:
    """Writes one run into ``rec``.

    :param period: the loop's cycle period, s.
    :param realtime: the loop runs on the real-time clock (period, lateness and
        overruns per cycle), else lockstep (the clock note and the speed).
    :param layout: what the health samples hold (None: no health samples).
    :param screen_rate: Hz of the task view's cursor.
    """

    def __init__(self, rec: rr.RecordingStream, period: float, realtime: bool,
                 layout: HealthLayout | None = None, screen_rate: float = 100.0) -> None:
        self.rec = rec
        self.period = period
        self.realtime = realtime
        self.layout = layout
        self._period_ns = int(round(period * 1e9))
        self._decimate = max(1, int(round(1.0 / (screen_rate * period))))
        self._missing = 0  #: cumulative missing inputs of the rows written
        self._missing_at: dict[int, int] = {}  #: cumulative missing at the cycles health samples end
        self._every = 0
        self._last_sample: HealthSample | None = None
        self._e2e_last: dict[str, str] = {}
        self._states_seen: dict[str, list[str]] = {}
        self._last_late: float | None = None
        self._overruns = 0
        self.rows_written = 0

    # -- the start --------------------------------------------------------------------------
    def start(self, mode: str, mode_text: str, health_every: int = 0) -> None:
        """Static parts (series names, the screen, label colours, the guide) and the first events."""
        rec = self.rec
        self._every = health_every
        for column in COLUMNS:
            if column != "t":
                rec.log(paths.trace_path(column), rr.SeriesLines(names=[column]), static=True)
        rec.log(paths.BUS_ERRORS, rr.SeriesLines(names=list(paths.ERROR_SERIES)), static=True)
        if self.layout is not None:
            rec.log(paths.BUS_RX_FPS, rr.SeriesLines(names=list(self.layout.rx)), static=True)
            rec.log(paths.BUS_TX_FPS, rr.SeriesLines(names=list(self.layout.tx)), static=True)
            for name in self.layout.rx:
                rec.log(paths.e2e_path(name), rr.StateConfiguration(
                    values=list(E2E_COLORS), colors=np.array(list(E2E_COLORS.values()), dtype=np.uint32)), static=True)
        if self.realtime:
            rec.log(paths.TIMING_PERIOD, rr.SeriesLines(names=["period"]), static=True)
            rec.log(paths.TIMING_LATENESS, rr.SeriesLines(names=["lateness"]), static=True)
            rec.log(paths.TIMING_OVERRUNS, rr.SeriesLines(names=["overruns"]), static=True)
            note = ("**Real-time clock**: absolute deadlines t0 + k x "
                    f"{self.period * 1e3:g} ms; period, lateness and overruns per cycle.")
        else:
            rec.log(paths.TIMING_SPEED, rr.SeriesLines(names=["bench s per wall s"]), static=True)
            note = ("**Lockstep: no wall-clock timing.** Simulated time: cycle k is at k x "
                    f"{self.period * 1e3:g} ms of bench time whenever it runs, every node steps on "
                    "its SYNC; period and lateness do not exist. The plot below shows how fast "
                    "the simulation ran.")
        rec.log(paths.TIMING_CLOCK, rr.TextDocument(note, media_type="text/markdown"), static=True)
        rec.log(paths.GUIDE, rr.TextDocument(run_guide(self.realtime), media_type="text/markdown"), static=True)
        draw_static(rec)
        self.event(0.0, f"mode {mode_text}, {'real-time' if self.realtime else 'lockstep'} clock", "INFO")
        self.state(0.0, "mode", mode_text)

    # -- time -------------------------------------------------------------------------------
    def _index(self, cycles: np.ndarray) -> rr.TimeColumn:
        ns = np.asarray(cycles).astype(np.int64) * self._period_ns
        return rr.TimeColumn(paths.TIMELINE, duration=ns.view("timedelta64[ns]"))

    def _time(self, t: float) -> None:
        self.rec.set_time(paths.TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))

    # -- per cycle, in batches ----------------------------------------------------------------
    def rows(self, cols: Any, pause: Any = None) -> int:
        """The trace columns (a :class:`~dyrac.loop.row.CycleRow` of one array each) of consecutive cycles, and
        the cursor.

        :param pause: called between two columns (the in-process consumer gives the
            loop's thread the interpreter lock there).
        """
        n = len(cols.cycle)
        if not n:
            return 0
        rec = self.rec
        cycles = np.asarray(cols.cycle).astype(np.int64)
        index = self._index(cycles)
        for column, values in zip(COLUMNS, cols):
            if column != "t":
                rec.send_columns(paths.trace_path(column), indexes=[index],
                                 columns=rr.Scalars.columns(scalars=values))
                if pause is not None:
                    pause()
        keep = (cycles % self._decimate) == 0
        send_cursor(rec, cycles[keep] * self._period_ns, np.asarray(cols.tool_pos)[keep])
        missing = np.cumsum(np.asarray(cols.missing, dtype=np.int64)) + self._missing
        if self._every:
            due = np.nonzero(cycles % self._every == self._every - 1)[0]
            for i in due:
                self._missing_at[int(cycles[i])] = int(missing[i])
        self._missing = int(missing[-1])
        self.rows_written += n
        return n

    def health(self, samples: Sequence[HealthSample]) -> None:
        """Frames/s, errors, E2E labels and (lockstep) speed, one row per sample's window."""
        if not samples or self.layout is None:
            return
        missing = [self._missing_at.pop(s.cycle, self._missing) for s in samples]
        hs = health_series(self._last_sample, samples, self.layout, self.period, missing)
        self._last_sample = samples[-1]
        if not hs.cycles:
            return
        rec = self.rec
        index = [self._index(np.array(hs.cycles))]
        n = len(hs.cycles)
        for path, rows in ((paths.BUS_RX_FPS, hs.rx_fps), (paths.BUS_TX_FPS, hs.tx_fps),
                           (paths.BUS_ERRORS, hs.errors)):
            width = len(rows[0])
            if width:
                rec.send_columns(path, indexes=index, columns=rr.Scalars.columns(
                    scalars=np.asarray(rows, dtype=float).reshape(-1)).partition([width] * n))
        if not self.realtime:
            speed = np.asarray(hs.speed, dtype=float)
            ok = np.isfinite(speed)
            if ok.any():
                rec.send_columns(paths.TIMING_SPEED, indexes=[self._index(np.array(hs.cycles)[ok])],
                                 columns=rr.Scalars.columns(scalars=speed[ok]))
        for m, name in enumerate(self.layout.rx):  # labels on change only: a state timeline
            cyc, text = [], []
            last = self._e2e_last.get(name, "")
            for c, row in zip(hs.cycles, hs.e2e):
                label = row[m]
                if label and label != last:
                    # the window's label from its first cycle on
                    cyc.append(max(0, c - self._every + 1) if self._every else c)
                    text.append(label)
                    last = label
            self._e2e_last[name] = last
            if cyc:
                rec.send_columns(paths.e2e_path(name), indexes=[self._index(np.array(cyc))],
                                 columns=rr.StateChange.columns(state=text))

    def timing(self, cycles: np.ndarray, lateness_s: np.ndarray) -> None:
        """Real-time clock: period, lateness and overruns of consecutive cycles (s since each deadline)."""
        if not len(cycles):
            return
        late = np.asarray(lateness_s, dtype=float)
        prev = self._last_late if self._last_late is not None else late[0]
        period = self.period + np.diff(np.concatenate([[prev], late]))
        over = np.cumsum(late > self.period) + self._overruns
        self._last_late = float(late[-1])
        self._overruns = int(over[-1])
        index = [self._index(cycles)]
        self.rec.send_columns(paths.TIMING_LATENESS, indexes=index, columns=rr.Scalars.columns(scalars=late * 1e6))
        self.rec.send_columns(paths.TIMING_PERIOD, indexes=index, columns=rr.Scalars.columns(scalars=period * 1e6))
        self.rec.send_columns(paths.TIMING_OVERRUNS, indexes=index,
                              columns=rr.Scalars.columns(scalars=over.astype(float)))

    # -- events -------------------------------------------------------------------------------
    def event(self, t: float, text: str, level: str) -> None:
        self._time(t)
        self.rec.log(paths.EVENTS, rr.TextLog(text, level=level))

    def state(self, t: float, lane: str, text: str) -> None:
        """A lane of the state timeline changes to ``text`` (a node's status, the mode)."""
        seen = self._states_seen.setdefault(lane, [])
        if text not in seen:  # each label in its state's colour (the configuration is static)
            seen.append(text)
            self.rec.log(paths.state_path(lane), rr.StateConfiguration(
                values=list(seen), colors=np.array([state_color(s) for s in seen], dtype=np.uint32)), static=True)
        self._time(t)
        self.rec.log(paths.state_path(lane), rr.StateChange(state=[text]))

    def node_state(self, t: float, node: str, text: str, fault: bool) -> None:
        """A node reported a new status: its lane and an event (an error when it is a fault)."""
        self.state(t, node, text)
        self.event(t, f"{node} {text}", "ERROR" if fault else "INFO")

    def safety(self, t: float, kind: str, node: str, detail: str) -> None:
        """A safety event of the run (an injected fault, a detection, a clamp, a safe state)."""
        self.event(t, f"{kind.replace('_', ' ')}: {node}: {detail}", SAFETY_LEVELS.get(kind, "INFO"))

    def task(self, events: Sequence[TaskEvent]) -> None:
        for ev in events:
            draw(self.rec, ev)

    def halt(self, cycle: int, reason: str) -> None:
        self.event(cycle * self.period, f"halt: {reason}", "ERROR")

    def end(self, cycles: int, sim_time_s: float, stop_reason: str | None) -> None:
        t = cycles * self.period
        if stop_reason:
            self.event(t, f"run stopped after {cycles} cycles: {stop_reason}", "ERROR")
        else:
            self.event(t, f"run ended after {cycles} cycles ({sim_time_s:g} s of bench time)", "INFO")


__all__ = ["NOT_PLOTTED", "RunWriter", "SAFETY_LEVELS"]
