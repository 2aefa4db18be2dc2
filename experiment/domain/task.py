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

**One text of the per-cycle rule.** What the script does in a cycle where
nothing is decided (the dwell timers, the trial's measure, the "time is up"
checks) is :func:`block_watch`, a plain function of the block's state record
(:class:`BlockState`) and the measures' records
(:mod:`dyrac.experiment.domain.measures`); it returns the decision the cycle holds, if
any, and :meth:`BlockTask.decide` carries that out (events, records, the
wall). The compiled batch kernel (:mod:`dyrac.experiment.simulation.kernel`)
compiles the same function and hands the cycles that hold a decision back to
:meth:`BlockTask.decide`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import CycleRow

from .measures import (DynamicMeasure, DynamicResult, DynamicState, PrecisionMeasure,
                       PrecisionResult, PrecisionState, dynamic_update, precision_update)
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


#: the script's stages (:attr:`BlockState.stage`)
HOMING, PRECISION, APPROACH, STRIKE, AFTER, FREE, DONE = range(7)
STAGES = ("homing", "precision", "approach", "strike", "after", "free", "done")

#: what :func:`block_watch` finds a cycle holds: nothing (``NOTHING``), nothing and no
#: observers either (``IDLE``: the block is over), or the decision due
(NOTHING, IDLE, DUE_START, DUE_BEGIN, DUE_NEXT_TARGET, DUE_STRIKE, DUE_SKIP, DUE_IMPACT,
 DUE_END_STRIKE, DUE_END_BLOCK) = range(10)


@dataclass(slots=True)
class BlockState:
    """The script's per-cycle state (times: bench time, s)."""

    lead_in: float  #: s the handle must be held at zero before the first trial
    start_tolerance: float  #: rad, dynamic: how near the start mark counts as there
    start_dwell: float  #: s, dynamic: how long the tool must stay there
    started: bool = False  #: the block's first cycle has run
    stage: int = HOMING  #: one of :data:`STAGES`
    since: float = math.nan  #: start of the current dwell (NaN: not inside)
    t_next: float = 0.0  #: when the current stage's time is up
    start_mark: float = 0.0  #: rad, dynamic: the current trial's start mark


def dwell(b: BlockState, inside: bool, t: float, need: float) -> bool:
    """The dwell timer: True once ``inside`` has held for ``need`` s up to ``t``."""
    if not inside:
        b.since = math.nan
        return False
    if math.isnan(b.since):
        b.since = t
    return t - b.since >= need - 1e-9


def block_watch(b: BlockState, pm: PrecisionState, dm: DynamicState, t: float, handle_pos: float,
                handle_vel: float, tool_pos: float, tool_vel: float) -> int:
    """One cycle of the block's script, up to its next decision: the dwell timers and the
    trial's measure advance, and the decision the cycle holds is returned (:data:`NOTHING`
    when none). ``pm`` / ``dm``: the current trial's measure (the other one is not read)."""
    if not b.started:
        return DUE_START
    stage = b.stage
    if stage == DONE:
        return IDLE
    if stage == HOMING:  # the handle held at zero for the lead-in
        return DUE_BEGIN if dwell(b, abs(handle_pos) < ZERO_TOLERANCE, t, b.lead_in) else NOTHING
    up = t >= b.t_next - 1e-9
    if stage == PRECISION:
        if up:
            return DUE_NEXT_TARGET
        precision_update(pm, t, handle_pos, tool_pos)
        return NOTHING
    if stage == APPROACH:  # to the start mark
        if dwell(b, abs(tool_pos - b.start_mark) < b.start_tolerance, t, b.start_dwell):
            return DUE_STRIKE
        return DUE_SKIP if up else NOTHING
    if stage == STRIKE:
        if dynamic_update(dm, t, handle_vel, tool_pos, tool_vel):
            return DUE_IMPACT
        return DUE_END_STRIKE if up else NOTHING
    if stage == AFTER:
        return DUE_END_STRIKE if up else NOTHING
    return DUE_END_BLOCK if up else NOTHING  # free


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
        self._trial = first_trial - 1  # current trial, 1-based; 0 = none yet
        pc, dy = protocol.precision, protocol.dynamic
        #: the script's per-cycle state (:func:`block_watch` advances it)
        self.state = BlockState(pc["lead_in"] if spec.task != "dynamic" else dy["lead_in"],
                                dy["start_tolerance"], dy["start_dwell"])
        self._pm: PrecisionMeasure | None = None
        self._dm: DynamicMeasure | None = None
        self._rec: TrialRecord | None = None

    # -- limits -----------------------------------------------------------------------
    def max_duration(self) -> float:
        """s: a cap on the block's run (the script normally ends it earlier)."""
        s, pc, dy = self.spec, self.protocol.precision, self.protocol.dynamic
        n = s.trials - self._trial
        homing = 60.0  # a person may need a while to find the zero position
        lead_in = self.state.lead_in
        if s.task == "free":
            return homing + lead_in + s.duration + 1.0
        if s.task == "precision":
            return homing + lead_in + n * pc["jump_interval"] + 1.0
        return homing + lead_in + n * (dy["approach_timeout"] + dy["strike_timeout"]
                                       + dy["after_impact"]) + 1.0

    def done(self) -> bool:
        return self.state.stage == DONE

    @property
    def measures(self) -> tuple[PrecisionState, DynamicState]:
        """The current trial's measure records as :func:`block_watch` takes them (a measure
        not running: an idle record, never read)."""
        pm, dm = self._pm, self._dm
        return (_IDLE_PRECISION if pm is None else pm.state, _IDLE_DYNAMIC if dm is None else dm.state)

    # -- events -----------------------------------------------------------------------
    def _emit(self, kind: str, t: float, **kw: Any) -> None:
        ev = TaskEvent(kind, t, self.spec, self.spec.task, **kw)
        for fn in self.listeners:
            fn(ev)

    # -- the cycle --------------------------------------------------------------------
    def on_cycle(self, row: CycleRow) -> None:
        if self.done():
            return
        try:
            pm, dm = self.measures
            self._rest(block_watch(self.state, pm, dm, row.t, row.handle_pos, row.handle_vel,
                                   row.tool_pos, row.tool_vel), row)
        except Exception as exc:  # never out of the cycle: end the block, report after the run
            self.fail(exc)

    def decide(self, due: int, row: CycleRow) -> None:
        """The rest of a cycle whose :func:`block_watch` has run (elsewhere: the compiled
        kernel) and found ``due``: the decision, then the observers."""
        try:
            self._rest(due, row)
        except Exception as exc:
            self.fail(exc)

    def _rest(self, due: int, row: CycleRow) -> None:
        self._decide(due, row)
        if due != IDLE:
            for fn in self.observers:
                fn(row)

    def fail(self, exc: BaseException) -> None:
        """End the block on an error met in its cycle (kept in :attr:`error`)."""
        self.error = exc
        self.state.stage = DONE

    def _decide(self, due: int, row: CycleRow) -> None:
        t = row.t
        if due == DUE_START:
            self.state.started = True
            self._emit("block_start", t, instruction=INSTRUCTIONS[self.spec.task])
            pm, dm = self.measures
            due = block_watch(self.state, pm, dm, t, row.handle_pos, row.handle_vel,
                              row.tool_pos, row.tool_vel)
        if due in (NOTHING, IDLE):
            return
        if due == DUE_BEGIN:
            self._begin(t, row)
        elif due == DUE_NEXT_TARGET:
            if self._pm is not None and self._rec is not None:
                self._rec.apply_precision(self._pm.finish())
            self._close_trial(t)
            self._next_precision(t, row)
        elif due == DUE_STRIKE:
            self._strike(t)
        elif due == DUE_SKIP:
            rec = self._rec
            assert rec is not None
            rec.note = "start not reached"
            rec.apply_dynamic(DynamicMeasure(t, rec.target).finish())
            self._close_trial(t)
            self._next_dynamic(t)
        elif due == DUE_IMPACT:
            self.state.stage = AFTER
            self.state.t_next = t + self.protocol.dynamic["after_impact"]
        elif due == DUE_END_STRIKE:
            self._end_strike(t)
        else:
            self._finish_block(t)

    def _begin(self, t: float, row: CycleRow) -> None:
        task = self.spec.task
        if task == "free":
            self.state.stage = FREE
            self.state.t_next = t + self.spec.duration
        elif task == "precision":
            self.state.stage = PRECISION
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
        self.state.stage = DONE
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
        self.state.t_next = t + pc["jump_interval"]
        self._emit("target", t, trial=rec.trial, target=rec.target, instruction=FOLLOW,
                   tolerance=pc["band"])
        self._pm.update(t, row.handle_pos, row.tool_pos)

    # -- dynamic ------------------------------------------------------------------------
    def _next_dynamic(self, t: float) -> None:
        if self._trial >= self.spec.trials:
            self._finish_block(t)
            return
        self._trial += 1
        dy = self.protocol.dynamic
        rec = self._rec = self._record(t)
        st = self.state
        st.stage, st.since = APPROACH, math.nan
        st.t_next = t + dy["approach_timeout"]
        st.start_mark = rec.target - dy["start_offset"]
        self._emit("start", t, trial=rec.trial, marker_position=st.start_mark,
                   tolerance=dy["start_tolerance"], instruction=INSTRUCTIONS["dynamic"])

    def _strike(self, t: float) -> None:
        rec = self._rec
        assert rec is not None
        self.state.stage = STRIKE
        self.set_wall(rec.target, True)
        rec.t_start = t
        self._dm = DynamicMeasure(t, rec.target)
        self.state.t_next = t + self.protocol.dynamic["strike_timeout"]
        self._emit("strike", t, trial=rec.trial, target=rec.target, instruction=HIT)

    def _end_strike(self, t: float) -> None:
        rec, dm = self._rec, self._dm
        assert rec is not None and dm is not None
        rec.apply_dynamic(dm.finish())
        self.set_wall(rec.target, False)
        self._dm = None
        self._close_trial(t)
        self._next_dynamic(t)


#: the records :attr:`BlockTask.measures` gives for a measure not running
_IDLE_PRECISION = PrecisionState(0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
_IDLE_DYNAMIC = DynamicState(0.0, 0.0)
