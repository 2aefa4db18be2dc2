"""One block of the study inside the 1 kHz loop: targets, the wall, measures, results.

:class:`BlockTask` is one of the loop's listeners (:class:`dyrac.loop.listener.LoopListener`)
for one block. Every cycle it gets the cycle's :class:`~dyrac.loop.trace.CycleRow`
(bench time, handle and tool state), advances the block's script, feeds the trial's measure
(:mod:`dyrac.experiment.domain.measures`) and, at each step of the script, tells its
listeners with a :class:`TaskEvent`: what the participant's screen shows
(target ring, start marker or box, the instruction line, the result line).
Listeners are plain callables: the synthetic operator in simulation, the
Rerun task view (:mod:`dyrac.experiment.runs.display`), the bench's console, the trial
writer. The same object runs in lockstep simulation and on the bench.

Scripts (times are bench time, from the block's loop start):

* every block starts with the handle at the zero position: ``lead_in`` s
  with ``|handle| < 0.03 rad`` (a participant on the bench brings it there);
* precision: the ring jumps to trial i's target every ``jump_interval`` s;
  the trial's measure runs until the next jump, which ends the trial and
  shows its result;
* dynamic, per trial: the start marker at ``target - start_offset`` (the box
  hidden); once the tool has been within ``start_tolerance`` of it for
  ``start_dwell`` s, the box appears and the wall is switched on at the
  target; the trial ends ``after_impact`` s after the tool reached the
  target (or ``strike_timeout`` s without), its result is shown and the
  wall goes off for the next approach. A start not reached within
  ``approach_timeout`` s skips the trial (no impact, noted);
* free (familiarization): nothing to do for ``duration`` s.

:meth:`done` turns true after the last trial; the loop's ``stop`` then ends
the run. Nothing raises out of :meth:`on_cycle`: an error ends the block and
is kept in :attr:`error`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import CycleRow

from .measures import DynamicMeasure, DynamicResult, PrecisionMeasure, PrecisionResult
from .study_protocol import BlockSpec, StudyProtocol

ZERO_TOLERANCE = 0.03  #: rad: "the handle at the zero position"

#: the paper's instruction lines (its figure of the user interface), shown with each target
FOLLOW = "Follow the target!"
HIT = "Hit the target!"
INSTRUCTIONS = {
    "precision": "Follow the ring: keep the cursor inside it.",
    "dynamic": "Go to the start mark, then hit the box as fast as you can.",
    "free": "Move freely and get a feel for the tool.",
}


@dataclass
class TrialRecord:
    """One trial's row of ``trials.csv`` (the block's part; the study adds the participant)."""

    phase: str
    block: int
    condition: str
    task: str
    mode: str
    trial: int
    target: float
    counted: bool
    t_start: float  #: s, bench time in the block's run when the trial began
    t_end: float = math.nan
    dead_time: float | None = None
    travel_time: float | None = None
    itae: float | None = None
    settled: bool | None = None
    travel_time_bound: float | None = None
    itae_bound: float | None = None
    max_output_velocity: float | None = None
    max_handle_velocity: float | None = None
    gain: float | None = None
    impacted: bool | None = None
    impact_time: float | None = None
    note: str = ""

    def apply_precision(self, r: PrecisionResult) -> None:
        self.dead_time, self.settled = r.onset, r.settled
        self.travel_time, self.itae = r.travel_time, r.itae
        self.travel_time_bound, self.itae_bound = r.travel_time_bound, r.itae_bound
        if r.onset is None:
            self.note = "no movement"
        elif not r.settled:
            self.note = "not settled"

    def apply_dynamic(self, r: DynamicResult) -> None:
        self.impacted, self.impact_time = r.impacted, r.impact_time
        self.max_output_velocity, self.max_handle_velocity = r.max_output_velocity, r.max_handle_velocity
        self.gain = r.gain
        if not r.impacted and not self.note:
            self.note = "no impact"

    def result_line(self, protocol: StudyProtocol) -> str:
        """The line the participant reads after the trial."""
        if self.task == "precision":
            goal = protocol.precision["goal_travel_time"]
            if self.travel_time is None:
                return f"Trial {self.trial}: not settled (goal: travel time < {goal * 1000:.0f} ms)"
            ok = "goal reached" if self.travel_time < goal else f"goal < {goal * 1000:.0f} ms"
            return f"Trial {self.trial}: travel time {self.travel_time * 1000:.0f} ms ({ok})"
        goal = protocol.dynamic["goal_velocity"]
        if self.max_output_velocity is None:
            return f"Trial {self.trial}: {self.note or 'no impact'} (goal: > {goal:g} rad/s)"
        ok = "goal reached" if self.max_output_velocity > goal else f"goal > {goal:g} rad/s"
        return f"Trial {self.trial}: output velocity {self.max_output_velocity:.1f} rad/s ({ok})"


@dataclass(frozen=True)
class TaskEvent:
    """What changed on the participant's screen.

    ``kind``: ``block_start``, ``target`` (precision ring at ``target``),
    ``start`` (dynamic start mark at ``marker_position``, box hidden),
    ``strike`` (box at ``target``, wall on), ``result`` (``record`` and its
    ``text``), ``block_end``.
    """

    kind: str
    t: float
    block: BlockSpec
    task: str
    trial: int = 0
    target: float | None = None
    marker_position: float | None = None
    tolerance: float = 0.0
    instruction: str = ""
    text: str = ""
    record: TrialRecord | None = field(default=None, compare=False)


Listener = Callable[[TaskEvent], None]


class BlockTask(LoopListener):
    """The script of one block, a listener of the loop (give it to ``Rig.run(listeners=...)``).

    :param spec: the block.
    :param protocol: task timing and thresholds.
    :param set_wall: ``(position, enabled)`` -> the environment the tool meets
        (:meth:`dyrac.hal.devices.BenchMaster.set_environment`).
    :param listeners: called with every :class:`TaskEvent`.
    :param observers: called with every cycle's row after the script (the
        synthetic operator's eyes).
    :param first_trial: 1-based trial to start with (a bench block resumed
        after an interruption).
    """

    def __init__(self, spec: BlockSpec, protocol: StudyProtocol,
                 set_wall: Callable[[float, bool], None],
                 listeners: list[Listener] | None = None,
                 observers: list[Callable[[CycleRow], None]] | None = None,
                 first_trial: int = 1) -> None:
        self.spec = spec
        self.protocol = protocol
        self.set_wall = set_wall
        self.listeners = list(listeners or [])
        self.observers = list(observers or [])
        self.records: list[TrialRecord] = []
        self.error: BaseException | None = None
        self._done = False
        self._trial = first_trial - 1  # current trial, 1-based; 0 = none yet
        self._state = "homing"
        self._since: float | None = None  # s: start of the current condition run
        self._t_next = 0.0
        self._pm: PrecisionMeasure | None = None
        self._dm: DynamicMeasure | None = None
        self._rec: TrialRecord | None = None
        pc, dy = protocol.precision, protocol.dynamic
        self._lead_in = pc["lead_in"] if spec.task != "dynamic" else dy["lead_in"]
        self._started = False

    # -- limits -----------------------------------------------------------------------
    def max_duration(self) -> float:
        """s: a cap on the block's run (the script normally ends it earlier)."""
        s, pc, dy = self.spec, self.protocol.precision, self.protocol.dynamic
        n = s.trials - self._trial
        homing = 60.0  # a person may need a while to find the zero position
        if s.task == "free":
            return homing + self._lead_in + s.duration + 1.0
        if s.task == "precision":
            return homing + self._lead_in + n * pc["jump_interval"] + 1.0
        return homing + self._lead_in + n * (dy["approach_timeout"] + dy["strike_timeout"]
                                             + dy["after_impact"]) + 1.0

    def done(self) -> bool:
        return self._done

    # -- events -----------------------------------------------------------------------
    def _emit(self, kind: str, t: float, **kw: Any) -> None:
        ev = TaskEvent(kind, t, self.spec, self.spec.task, **kw)
        for fn in self.listeners:
            fn(ev)

    # -- the cycle --------------------------------------------------------------------
    def on_cycle(self, row: CycleRow) -> None:
        if self._done:
            return
        try:
            self._step(row)
            for fn in self.observers:
                fn(row)
        except Exception as exc:  # never out of the cycle: end the block, report after the run
            self.error = exc
            self._done = True

    def _step(self, row: CycleRow) -> None:
        t = row.t
        if not self._started:
            self._started = True
            self._emit("block_start", t, instruction=INSTRUCTIONS[self.spec.task])
        if self._state == "homing":
            if abs(row.handle_pos) < ZERO_TOLERANCE:
                if self._since is None:
                    self._since = t
                if t - self._since >= self._lead_in - 1e-9:
                    self._begin(t, row)
            else:
                self._since = None
            return
        task = self.spec.task
        if task == "precision":
            self._precision(t, row)
        elif task == "dynamic":
            self._dynamic(t, row)
        elif t >= self._t_next - 1e-9:
            self._finish_block(t)

    def _begin(self, t: float, row: CycleRow) -> None:
        task = self.spec.task
        if task == "free":
            self._state = "free"
            self._t_next = t + self.spec.duration
        elif task == "precision":
            self._state = "precision"
            self._next_precision(t, row)
        else:
            self._next_dynamic(t)

    def _record(self, t: float) -> TrialRecord:
        s = self.spec
        i = self._trial
        return TrialRecord(s.phase, s.block, s.condition, s.task, s.mode, i, s.targets[i - 1],
                           s.counted[i - 1], t)

    def _close_trial(self, t: float) -> None:
        rec = self._rec
        if rec is None:
            return
        rec.t_end = t
        self.records.append(rec)
        self._rec = None
        self._emit("result", t, trial=rec.trial, target=rec.target, record=rec,
                   text=rec.result_line(self.protocol))

    def _finish_block(self, t: float) -> None:
        self._done = True
        self._emit("block_end", t)

    # -- precision ----------------------------------------------------------------------
    def _next_precision(self, t: float, row: CycleRow) -> None:
        if self._trial >= self.spec.trials:
            self._finish_block(t)
            return
        self._trial += 1
        pc = self.protocol.precision
        rec = self._rec = self._record(t)
        self._pm = PrecisionMeasure(t, rec.target, row.handle_pos, pc["move_threshold"], pc["band"], pc["hold"])
        self._t_next = t + pc["jump_interval"]
        self._emit("target", t, trial=rec.trial, target=rec.target, instruction=FOLLOW,
                   tolerance=pc["band"])
        self._pm.update(t, row.handle_pos, row.tool_pos)

    def _precision(self, t: float, row: CycleRow) -> None:
        if t >= self._t_next - 1e-9:
            if self._pm is not None and self._rec is not None:
                self._rec.apply_precision(self._pm.finish())
            self._close_trial(t)
            self._next_precision(t, row)
            return
        if self._pm is not None:
            self._pm.update(t, row.handle_pos, row.tool_pos)

    # -- dynamic ------------------------------------------------------------------------
    def _next_dynamic(self, t: float) -> None:
        if self._trial >= self.spec.trials:
            self._finish_block(t)
            return
        self._trial += 1
        dy = self.protocol.dynamic
        rec = self._rec = self._record(t)
        self._state = "approach"
        self._since = None
        self._t_next = t + dy["approach_timeout"]
        self._emit("start", t, trial=rec.trial, marker_position=rec.target - dy["start_offset"],
                   tolerance=dy["start_tolerance"], instruction=INSTRUCTIONS["dynamic"])

    def _dynamic(self, t: float, row: CycleRow) -> None:
        dy = self.protocol.dynamic
        rec = self._rec
        assert rec is not None
        st = self._state
        if st == "approach":
            start = rec.target - dy["start_offset"]
            if abs(row.tool_pos - start) < dy["start_tolerance"]:
                if self._since is None:
                    self._since = t
                if t - self._since >= dy["start_dwell"] - 1e-9:
                    self._state = "strike"
                    self.set_wall(rec.target, True)
                    rec.t_start = t
                    self._dm = DynamicMeasure(t, rec.target)
                    self._t_next = t + dy["strike_timeout"]
                    self._emit("strike", t, trial=rec.trial, target=rec.target, instruction=HIT)
                    return
            else:
                self._since = None
            if t >= self._t_next - 1e-9:
                rec.note = "start not reached"
                rec.apply_dynamic(DynamicMeasure(t, rec.target).finish())
                self._close_trial(t)
                self._next_dynamic(t)
        elif st == "strike":
            dm = self._dm
            assert dm is not None
            if dm.update(t, row.handle_vel, row.tool_pos, row.tool_vel):
                self._state = "after"
                self._t_next = t + dy["after_impact"]
            elif t >= self._t_next - 1e-9:
                self._end_strike(t)
        elif st == "after" and t >= self._t_next - 1e-9:
            self._end_strike(t)

    def _end_strike(self, t: float) -> None:
        rec, dm = self._rec, self._dm
        assert rec is not None and dm is not None
        rec.apply_dynamic(dm.finish())
        self.set_wall(rec.target, False)
        self._dm = None
        self._close_trial(t)
        self._next_dynamic(t)
