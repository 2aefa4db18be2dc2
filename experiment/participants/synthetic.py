"""Synthetic participants: a human operator model that runs the study in simulation.

A participant holds the handle through an **arm impedance** and moves an
**intent** (the hand's equilibrium point, Feldman's lambda model / the
"virtual trajectory" of Flash 1987): the hand's torque on the handle is
``K (x_intent - x) + B (v_intent - v)`` (:class:`dyrac.sim_ecu.operators.Operator`;
the handle's inertia, hand included, is ``handle.inertia``). The intent is a
sum of minimum-jerk sub-movements (Flash and Hogan 1985), superimposed when
a correction starts before the previous one ended (Flash and Henis 1991).

What the participant sees is what the paper's screen shows: the target (a
ring, a start marker, a box), one instruction line, the result after the
trial, and the **tool** as a cursor. The cursor reaches the eye late
(``visual_delay``) and smoothed (``perception_tau``, first order): the visual
system cannot follow a 4.5 Hz oscillation cycle by cycle, it sees its
middle. The loop feeds the cursor in once per cycle (:meth:`observe`, from
the task's ``on_cycle`` hook); task events come from
:class:`dyrac.experiment.domain.task.BlockTask` (:meth:`on_event`).

Precision trials and the dynamic task's approach to its start position:
closed-loop, intermittent reaching (Meyer et al. 1988's stochastic optimized
sub-movements; intermittent control as in Gawthrop, Loram et al. 2011):

1. ``reaction_time`` after the target appears, a primary sub-movement toward
   it, of duration ``reach_time`` for 0.3 rad (slowly growing with distance),
   short of the target by ``undershoot`` of the distance, then a **homing
   phase**: a slow sub-movement of ``homing_time`` over the rest of the way
   (Woodworth's two components, an initial impulse and a controlled landing;
   Elliott, Helsen and Chua 2001, Psychol. Bull. 127:342; the deceleration
   lengthens with the precision asked, MacKenzie et al. 1987). Each
   sub-movement's endpoint scatters with an s.d. proportional to its mean
   speed (signal-dependent noise: Meyer et al. 1988's S = K D / T; Harris
   and Wolpert 1998), ``endpoint_cv`` of the distance at
   :data:`SCATTER_DURATION`: a hurried reach misses more often;
2. once the cursor shows the result (homing's end + ``visual_delay``), and
   then at intervals, if the perceived cursor is off the target by more
   than ``tolerance``, a corrective sub-movement of ``correction_time`` by
   the perceived error (scattered by the same rule). A correction waits
   until the cursor looks still (perceived speed below :data:`STILL_SPEED`,
   for at most :data:`MAX_WAIT`): people do not correct a cursor that is
   still on its way. After a correction the next decision waits for its
   visual result; otherwise the participant checks again after
   ``check_interval``.

The operator corrects from the **tool** cursor, not its own hand. With high
impedance the tool follows the hand (14 Hz, well damped) and the first or
second sub-movement lands in the band; with low impedance the tool rings at
4.5 Hz with almost no damping of its own, the hand's damping and the
coupling take a while to quiet it, and a correction made from an
oscillating cursor may miss: that, not a rule written here, is why
settling takes longer with L.

Dynamic trials: ``reaction_time`` after the box appears a backward-forward
strike: back by ``backswing`` in ``backswing_time``, a ``pause``, then
forward (a negative pause starts the forward sub-movement before the
backswing ended: the two minimum-jerk sub-movements overlap and superimpose,
as in Flash and Henis 1991 and Morasso and Mussa-Ivaldi 1982, and the hand
reverses without stopping; at most :data:`OVERLAP_MAX` of the backswing), aiming ``overshoot`` beyond the target (people hammer through the
nail), with a peak intent speed of ``strike_speed``: the human limit. The
elastic tool's resonance can turn that into a larger output speed (gain >
1); a stiff tool cannot.

Familiarization: self-paced reaches to random places and a free swing now
and then; no objective, nothing measured.

Parameters. :data:`POPULATION` gives each one's population mean and
between-participant standard deviation (and a clip range);
:meth:`Participant.draw` draws a participant from ``(seed, number)``. Within
a participant, each trial's values scatter with ``*_jitter`` (a coefficient
of variation, or an s.d. in seconds) from a generator seeded by ``(seed,
participant, phase, block, trial)``. Sources:

* reaction time to a visual step, 0.20-0.30 s, within-person s.d. ~0.03-0.05
  s (Luce 1986, "Response Times"; Welford 1980): mean 0.25, s.d. 0.03;
* visual feedback delay of on-line corrections ~0.1-0.15 s (Saunders and
  Knill 2003; Franklin and Wolpert 2011): mean 0.12 s;
* perceptual smoothing: temporal integration of vision ~0.05-0.1 s (Burr
  1981): 0.08 s;
* primary sub-movement of a 0.3 rad wrist/forearm rotation onto a 0.06 rad
  wide target (index of difficulty log2(2 x 0.3 / 0.06) = 3.3 bit): Fitts'
  law with an intercept of 0.1-0.2 s and a slope of ~0.1 s/bit for the
  wrist (Meyer et al. 1988) gives 0.43-0.53 s: mean 0.45 s, s.d. 0.07;
  primary movements undershoot by a few percent (Elliott et al. 2010,
  Psychol. Bull. 136:1023): 4 %; the homing phase, the slow end of an aimed
  movement, ~0.1-0.4 s (Elliott et al. 2001; its length grows with the
  index of difficulty): 0.25 s; endpoint scatter ~5-8 % of the distance
  (Meyer et al. 1988; signal-dependent noise, Harris and Wolpert 1998): 6 %;
* corrective sub-movements 0.15-0.25 s (Meyer et al. 1988; Novak et al.
  2000): 0.2 s; checks every ~0.2-0.3 s (the psychological refractory
  period; Loram et al. 2011): 0.25 s; a correction is skipped when the
  cursor looks inside the ring (``tolerance`` 0.018 rad, inside the 0.03 rad
  band the paper scores);
* arm impedance at the handle: hand endpoint stiffness ~300-1000 N/m when
  holding a posture (Mussa-Ivaldi, Hogan and Bizzi 1985; Perreault et al.
  2004) at a handle radius of ~0.15-0.2 m (the paper does not give the
  joystick's geometry) gives ~10-40 N m/rad; damping ratios of the human
  arm 0.2-0.5 (Tsuji et al. 1995), here relative to the handle's inertia
  (``handle.inertia``, 0.01 kg m^2, hand included): precision K 25 N m/rad,
  zeta 0.45; strikes co-contract more (Hogan 1984): K 30 N m/rad;
* strikes: wrist/forearm peak speeds of fast aimed swings 10-20 rad/s; the
  paper's participants reached median output speeds of 8-20 rad/s with the
  stiff tool (gain ~1, so the handle moved about as fast): peak intent speed
  14 rad/s, s.d. 3 between participants; a backswing of 0.2-0.4 rad in
  0.15-0.3 s reversed without a stop, as in hammering (the paper's start
  position "close below" the target asks for a backward-forward strike):
  0.30 rad in 0.20 s, pause 0.01 s; aiming 0.3 rad through the target (a
  hammer is swung through the nail: the peak speed falls near the target).

How the values were set. Each comes from the ranges above. Twelve population
means and one spread factor are then **fitted to the paper's H and L results
only** (``dyrac fit``; the procedure is in that module,
the values in ``participant_fit.toml`` beside this file, read at import):
``reach_time``, ``homing_time``, ``correction_time``, ``undershoot``,
``arm_stiffness``, ``arm_damping_ratio``,
``tolerance``, ``check_interval``, ``strike_speed``, ``overshoot``, ``pause``,
``backswing_time`` and ``spread`` (a factor on every between-participant
s.d.). :data:`BASE_POPULATION` keeps the literature values; :data:`POPULATION`
is what the study draws from. The adaptive conditions' results play no part
in the fit: their outcome is the model's prediction.

Learning. Each participant adjusts what a person can adjust from the score
shown after every trial (:mod:`dyrac.experiment.participants.learning`): the strike's
backswing size and duration, the pause at the reversal, its effort (a
fraction ``effort`` of ``strike_speed``, the fastest swing it has) and its aim
through the target; the reach's duration and how close the cursor must look
before a correction is skipped. ``learning_rate`` (between participants
0-1, some at 0: they barely learn) and ``explore`` (the size of the
deliberate variation) set how. Learning is carried from block to block, so a
participant's blocks run in order (:mod:`dyrac.experiment.runs.study`). No fatigue.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from dataclasses import dataclass, fields
from typing import Any, Callable, MutableSequence, Sequence

import numpy as np

from dyrac.loop.trace import CycleRow
from dyrac.sim_ecu.operators import Operator, min_jerk_segment

from .learning import Learner

ZERO_TOLERANCE = 0.03  #: rad: the zero position the handle is brought to before a block
STILL_SPEED = 0.2  #: rad/s: below this the perceived cursor looks still (a correction may start)
MAX_WAIT = 0.6  #: s: a participant waits at most this long for the cursor to look still
#: s: the duration at which a sub-movement's endpoint s.d. is ``endpoint_cv`` of its distance
#: (the literature's primary reach, below); faster ones scatter more, slower ones less
SCATTER_DURATION = 0.45
#: the largest overlap of a strike's forward sub-movement with its backswing, as a fraction of
#: the backswing's duration (a pause of -OVERLAP_MAX * backswing_time)
OVERLAP_MAX = 0.8

#: name: (population mean, between-participant s.d., low clip, high clip): the literature
#: values above, before the fit (:mod:`dyrac.experiment.runs.fit`)
BASE_POPULATION: dict[str, tuple[float, float, float, float]] = {
    "reaction_time": (0.25, 0.03, 0.16, 0.40),  # s
    "reaction_jitter": (0.035, 0.008, 0.015, 0.07),  # s, within-participant s.d.
    "visual_delay": (0.12, 0.02, 0.08, 0.20),  # s
    "perception_tau": (0.08, 0.015, 0.04, 0.15),  # s
    "reach_time": (0.45, 0.07, 0.30, 0.65),  # s, primary sub-movement for 0.3 rad
    "reach_jitter": (0.10, 0.02, 0.04, 0.2),  # CV of the duration
    "undershoot": (0.04, 0.02, 0.0, 0.30),  # fraction of the distance left to the homing phase
    "endpoint_cv": (0.06, 0.015, 0.03, 0.12),  # endpoint s.d. / distance
    "correction_time": (0.20, 0.03, 0.12, 0.30),  # s
    "check_interval": (0.25, 0.04, 0.15, 0.40),  # s
    "tolerance": (0.018, 0.004, 0.008, 0.027),  # rad
    "arm_stiffness": (25.0, 6.0, 10.0, 45.0),  # N m/rad, precision and approach
    "arm_damping_ratio": (0.45, 0.1, 0.2, 0.8),  # -, relative to handle.inertia
    "strike_stiffness": (30.0, 7.0, 12.0, 55.0),  # N m/rad
    "strike_speed": (14.0, 3.0, 5.0, 36.0),  # rad/s, peak intent speed forward
    "strike_jitter": (0.10, 0.03, 0.03, 0.2),  # CV of the strike's speed and sizes
    "backswing": (0.30, 0.06, 0.15, 0.45),  # rad
    "backswing_time": (0.20, 0.04, 0.12, 0.35),  # s
    "pause": (0.01, 0.015, 0.0, 0.06),  # s between backswing and strike
    "overshoot": (0.30, 0.07, 0.10, 0.90),  # rad aimed beyond the target
    "effort": (0.85, 0.08, 0.6, 1.0),  # untrained strikes: fraction of strike_speed
    "learning_rate": (0.35, 0.25, 0.0, 1.0),  # -, see dyrac.experiment.participants.learning
    "explore": (0.12, 0.04, 0.03, 0.25),  # s.d. of deliberate variation, log units
    "homing_time": (0.25, 0.05, 0.10, 0.60),  # s, the homing phase (drawn last: the others' draws stay)
}

#: the fitted free parameters (written by ``dyrac fit``)
FIT_PATH = Path(__file__).with_name("participant_fit.toml")


def population_with(base: dict[str, tuple[float, float, float, float]], means: dict[str, float],
                    spread: float = 1.0) -> dict[str, tuple[float, float, float, float]]:
    """``base`` with some population means replaced (kept within their clip range) and every
    between-participant s.d. multiplied by ``spread``."""
    out = {}
    for name, (mean, sd, lo, hi) in base.items():
        m = min(hi, max(lo, means.get(name, mean)))
        out[name] = (m, sd * spread, lo, hi)
    return out


def _fitted() -> dict[str, float]:
    if not FIT_PATH.exists():
        return {}
    with FIT_PATH.open("rb") as f:
        return {k: float(v) for k, v in tomllib.load(f).get("fitted", {}).items()}


FITTED = _fitted()
#: the population the study draws from: the literature values with the fitted means and spread
POPULATION = population_with(BASE_POPULATION, {k: v for k, v in FITTED.items() if k != "spread"},
                             FITTED.get("spread", 1.0))


@dataclass(frozen=True)
class Participant:
    """One synthetic participant's parameters (see :data:`POPULATION` for units)."""

    number: int
    reaction_time: float
    reaction_jitter: float
    visual_delay: float
    perception_tau: float
    reach_time: float
    reach_jitter: float
    undershoot: float
    endpoint_cv: float
    correction_time: float
    check_interval: float
    tolerance: float
    arm_stiffness: float
    arm_damping_ratio: float
    strike_stiffness: float
    strike_speed: float
    strike_jitter: float
    backswing: float
    backswing_time: float
    pause: float
    overshoot: float
    effort: float
    learning_rate: float
    explore: float
    homing_time: float

    @classmethod
    def draw(cls, number: int, seed: int,
             population: dict[str, tuple[float, float, float, float]] | None = None) -> "Participant":
        """Participant ``number`` of the population, from a generator seeded by (seed, number)."""
        pop = POPULATION if population is None else population
        if population is not None:
            for name, spec in pop.items():  # every parameter is a time, a size or an impedance
                mean, sd, lo, hi = spec
                if not all(math.isfinite(x) for x in spec) or sd < 0 or not 0 <= lo <= hi:
                    raise ValueError(f"population.{name}: needs finite (mean, sd >= 0, "
                                     f"0 <= low <= high), got {spec!r}")
        rng = np.random.default_rng([seed, number, 0x5EED])
        values: dict[str, Any] = {"number": number}
        for f in fields(cls):
            if f.name == "number":
                continue
            mean, sd, lo, hi = pop[f.name]
            values[f.name] = float(np.clip(rng.normal(mean, sd), lo, hi))
        return cls(**values)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def start_strategy(self) -> dict[str, dict[str, float]]:
        """The untrained strategy per task (:mod:`dyrac.experiment.participants.learning`)."""
        return {"dynamic": {"backswing": self.backswing, "backswing_time": self.backswing_time,
                            "pause": self.pause, "effort": self.effort, "overshoot": self.overshoot},
                "precision": {"reach_time": self.reach_time, "tolerance": self.tolerance}}

    def learner(self, seed: int) -> "Learner":
        """A fresh learner for this participant (nothing learned yet)."""
        return Learner(self.start_strategy(), self.learning_rate, self.explore, seed, self.number)


def endpoint_sd(person: "Participant", distance: float, duration: float) -> float:
    """rad: the endpoint s.d. of a sub-movement of ``distance`` in ``duration`` s: proportional
    to its mean speed (Meyer et al. 1988, S = K D / T), ``endpoint_cv`` of the distance for a
    movement of :data:`SCATTER_DURATION`."""
    return person.endpoint_cv * abs(distance) * SCATTER_DURATION / duration


def trial_rng(seed: int, participant: int, phase_index: int, block: int, trial: int) -> np.random.Generator:
    """The generator of one trial's scatter, independent of every other trial's."""
    return np.random.default_rng([seed, participant, phase_index, block, trial])


#: what the participant's eyes look at (:attr:`EyeState.kind`)
NO_GOAL, RING, START, BOX, FREE = range(5)
#: what :func:`eyes_watch` finds due in a cycle (flags): a free movement, the reaction to a
#: goal, a correction decision
SEE_FREE, SEE_PLAN, SEE_CORRECT = 1, 2, 4


@dataclass(slots=True)
class EyeState:
    """A participant's per-cycle state: the intent's finished part, the cursor as the eye has it
    and when the next decision is due (times: bench time, s; NaN: none)."""

    sample_period: float  #: s, the loop period (a cursor sample per cycle)
    perception_gain: float  #: the perception filter's gain per sample
    delay_len: int  #: cursor samples between the screen and the eye (``visual_delay``)
    delay_count: int = 0  #: samples in the delay line (up to ``delay_len``)
    delay_head: int = 0  #: the oldest sample's place in the delay line, once it is full
    seen: float = math.nan  #: rad, the perceived cursor
    seen_vel: float = 0.0  #: rad/s, its rate of change
    base: float = 0.0  #: rad, the intent of the finished sub-movements
    nseg: int = 0  #: sub-movements planned and not finished
    kind: int = NO_GOAL  #: what the goal is (:data:`RING` ...)
    goal: float = math.nan  #: rad, the goal
    plan_at: float = math.nan  #: the reaction to the goal is due
    decide_at: float = math.nan  #: the next correction decision is due
    waiting_since: float = 0.0  #: when that decision became due
    free_next: float = 0.0  #: free motion: the next movement is due
    tolerance: float = 0.0  #: rad, how near the goal the cursor must look to need no correction
    check_interval: float = 0.25  #: s, how long a cursor near the goal is left before a new look


def intent_at(e: EyeState, segs: Sequence[Sequence[float]], t: float) -> tuple[float, float]:
    """The intent's position and velocity at ``t``: the finished part and the sum of the
    planned minimum-jerk sub-movements ``segs[:e.nseg]`` (each ``(t0, duration, displacement)``)."""
    x, v = e.base, 0.0
    for j in range(e.nseg):
        t0, dur, d = segs[j][0], segs[j][1], segs[j][2]
        if t <= t0:
            continue
        if t >= t0 + dur:
            x += d
            continue
        dx, dv = min_jerk_segment((t - t0) / dur, d, dur)
        x += dx
        v += dv
    return x, v


def fold_finished(e: EyeState, segs: MutableSequence[Any], t: float) -> None:
    """The sub-movements that ended by ``t`` into the intent's base (the rest kept in order)."""
    base = e.base
    keep = 0
    for j in range(e.nseg):
        if segs[j][0] + segs[j][1] <= t:
            base += segs[j][2]
        else:
            if keep != j:
                segs[keep] = segs[j]
            keep += 1
    e.base = base
    e.nseg = keep


def eyes_watch(e: EyeState, delay: MutableSequence[float], segs: MutableSequence[Any], t: float,
               tool_pos: float) -> int:
    """One cycle of the participant's eyes, up to its next decision: the cursor ``tool_pos``
    into the delay line (``delay[:e.delay_len]``, a ring), the delayed sample through the
    perception filter, the finished sub-movements folded; returns the decisions due (flags
    :data:`SEE_FREE`, :data:`SEE_PLAN`, :data:`SEE_CORRECT`; 0: none)."""
    n, count, head = e.delay_len, e.delay_count, e.delay_head
    if count == n:
        seen = delay[head]
        if math.isnan(e.seen):
            e.seen = seen
        else:
            step = e.perception_gain * (seen - e.seen)
            e.seen += step
            e.seen_vel += e.perception_gain * (step / e.sample_period - e.seen_vel)
    if count < n:
        delay[(head + count) % n] = tool_pos
        e.delay_count = count + 1
    else:
        delay[head] = tool_pos
        e.delay_head = (head + 1) % n
    fold_finished(e, segs, t)
    due = 0
    if e.kind == FREE and t >= e.free_next:
        due |= SEE_FREE
    if not math.isnan(e.plan_at) and t >= e.plan_at:
        due |= SEE_PLAN
    elif not math.isnan(e.decide_at) and t >= e.decide_at:
        if math.isnan(e.goal) or math.isnan(e.seen) or (e.kind != RING and e.kind != START):
            e.decide_at = math.nan  # nothing to correct: no more decisions
        elif not (abs(e.seen_vel) > STILL_SPEED and t < e.waiting_since + MAX_WAIT):
            # the cursor looks still (or the wait is over): near enough, or a correction
            if abs(e.goal - e.seen) <= e.tolerance:
                e.decide_at = t + e.check_interval
                e.waiting_since = e.decide_at
            else:
                due |= SEE_CORRECT
    return due


class SyntheticOperator:
    """A participant on the handle for one block: intent, arm impedance, eyes on the cursor.

    :param person: the participant.
    :param task: the block's task (precision, dynamic or free): the arm's
        stiffness for the block (co-contraction is set per task).
    :param handle_inertia: kg m^2, for the arm damping from its ratio.
    :param period: s, the loop period (the cursor arrives once per cycle).
    :param rng_for_trial: trial number -> that trial's generator (trial 0:
        the block's own, used by free motion).
    :param learner: the participant's :class:`~dyrac.experiment.participants.learning.Learner`: each
        trial's strategy comes from it and each trial's result goes to it. Without one,
        every trial uses the participant's untrained strategy.
    """

    def __init__(self, person: Participant, task: str, handle_inertia: float, period: float,
                 rng_for_trial: Callable[[int], np.random.Generator],
                 learner: Learner | None = None) -> None:
        self.p = person
        self.task = task
        self.learner = learner
        start = person.start_strategy()
        self._plan: dict[str, float] = start.get(task, start["precision"])
        self.period = period
        self._rng_for = rng_for_trial
        k = person.strike_stiffness if task == "dynamic" else person.arm_stiffness
        b = 2.0 * person.arm_damping_ratio * math.sqrt(k * handle_inertia)
        #: what the simulated handle node needs: intent and arm impedance
        self.operator = Operator(f"participant {person.number}", self.reference, k, b)
        n = max(1, round(person.visual_delay / period))
        #: the per-cycle state (:func:`eyes_watch` advances it)
        self.eye = EyeState(period, 1.0 - math.exp(-period / person.perception_tau), n,
                            tolerance=person.tolerance, check_interval=person.check_interval)
        #: the cursor samples on their way to the eye (a ring, :attr:`EyeState.delay_head`)
        self.delay: list[float] = [0.0] * n
        #: the planned sub-movements ``(t0, duration, displacement)``, the first
        #: :attr:`EyeState.nseg` of them in use
        self.segs: list[Sequence[float]] = []
        self._rng: np.random.Generator = rng_for_trial(0)
        self._free_count = 0

    # -- the intent -------------------------------------------------------------------
    def reference(self, t: float) -> tuple[float, float]:
        """Intent position and velocity at bench time ``t`` (the handle node asks)."""
        return intent_at(self.eye, self.segs, t)

    @property
    def intent_end(self) -> float:
        """Where the planned sub-movements end."""
        e = self.eye
        return e.base + sum(seg[2] for seg in self.segs[:e.nseg])

    def _move(self, t0: float, duration: float, displacement: float) -> None:
        e, seg = self.eye, (t0, max(duration, 0.05), displacement)
        if e.nseg < len(self.segs):
            self.segs[e.nseg] = seg
        else:
            self.segs.append(seg)
        e.nseg += 1

    # -- what the participant sees ------------------------------------------------------
    def on_event(self, ev: Any) -> None:
        """A task event (:class:`dyrac.experiment.domain.task.TaskEvent`): a target appears, or a block starts."""
        kind = ev.kind
        t = ev.t
        e = self.eye
        if kind == "block_start":
            # a new block is a new run: its clock starts again, so nothing planned carries over
            e.base = self.intent_end
            e.nseg = 0
            self.segs = []
            self._rng = self._rng_for(0)
            # every block starts with the handle brought to the zero position
            e.goal, e.kind, e.tolerance = 0.0, START, 0.6 * ZERO_TOLERANCE
            e.plan_at, e.decide_at = t + self._reaction(), math.nan
            if ev.task == "free":
                e.kind = FREE
                e.free_next = t + 0.5
            return
        if kind == "result":
            if self.learner is not None:
                self.learner.learn(ev.block.phase, ev.block.block, ev.trial, ev.record)
            return
        if kind in ("target", "start", "strike"):
            self._rng = self._rng_for(ev.trial)
            if kind != "start" and self.learner is not None:
                s = ev.block
                self._plan = self.learner.plan(s.phase, s.block, s.condition, s.task, ev.trial)
            e.goal = ev.target if kind != "start" else ev.marker_position
            e.kind = {"target": RING, "start": START, "strike": BOX}[kind]
            tol = self._plan.get("tolerance", self.p.tolerance)
            e.tolerance = tol if kind == "target" else min(self.p.tolerance, 0.6 * ev.tolerance)
            e.plan_at = t + self._reaction()
            e.decide_at = math.nan

    def _reaction(self) -> float:
        p = self.p
        return max(0.12, p.reaction_time + self._rng.normal(0.0, p.reaction_jitter))

    def observe(self, row: CycleRow) -> None:
        """One loop cycle's row: the cursor (tool position) enters the eye."""
        due = eyes_watch(self.eye, self.delay, self.segs, row.t, row.tool_pos)
        if due:
            self.decide(due, row.t)

    def decide(self, due: int, t: float) -> None:
        """The decisions :func:`eyes_watch` found ``due`` at ``t`` (run elsewhere: the compiled
        kernel)."""
        e = self.eye
        if due & SEE_FREE:
            self._free(t)
        if due & SEE_PLAN:
            e.plan_at = math.nan
            if e.kind == BOX:
                self._strike(t)
            else:
                self._primary(t)
        elif due & SEE_CORRECT:
            self._correct(t)

    # -- movements ----------------------------------------------------------------------
    def _primary(self, t: float) -> None:
        p, rng, e = self.p, self._rng, self.eye
        goal = e.goal if not math.isnan(e.goal) else self.intent_end
        dist = goal - self.intent_end
        start = t + self.period
        if abs(dist) > 1e-3:
            z = rng.standard_normal()
            reach = self._plan.get("reach_time", p.reach_time) if e.kind == RING else p.reach_time
            dur = reach * (abs(dist) / 0.3) ** 0.33 * math.exp(rng.normal(0.0, p.reach_jitter))
            d = dist * (1.0 - p.undershoot) + z * endpoint_sd(p, dist, dur)
            self._move(start, dur, d)
            # the homing phase: the rest of the way, slowly, as the primary ends
            rest = dist * p.undershoot
            home = p.homing_time
            self._move(start + dur, home, rest + rng.standard_normal() * endpoint_sd(p, rest, home))
            e.decide_at = start + dur + home + p.visual_delay
        else:
            e.decide_at = start + p.visual_delay
        e.waiting_since = e.decide_at

    def _correct(self, t: float) -> None:
        """A corrective sub-movement by the perceived error (:func:`eyes_watch` found one due:
        the cursor looks still and off the goal by more than the tolerance)."""
        p, e = self.p, self.eye
        err = e.goal - e.seen
        start = t + self.period
        z = self._rng.standard_normal()
        dur = p.correction_time * math.exp(self._rng.normal(0.0, p.reach_jitter))
        d = err + z * endpoint_sd(p, err, dur)
        self._move(start, dur, d)
        e.decide_at = start + dur + p.visual_delay
        e.waiting_since = e.decide_at

    def _strike(self, t: float) -> None:
        p, rng, e = self.p, self._rng, self.eye
        goal = e.goal if not math.isnan(e.goal) else self.intent_end
        j = p.strike_jitter
        plan = self._plan
        back = plan["backswing"] * math.exp(rng.normal(0.0, j))
        tb = plan["backswing_time"] * math.exp(rng.normal(0.0, j))
        # a negative pause starts the forward sub-movement before the backswing ended: the two
        # overlap and superimpose (Flash and Henis 1991), the hand reverses without a stop; a
        # strategy that pauses (>= 0) is never pushed into an overlap by the noise
        floor = 0.0 if plan["pause"] >= 0.0 else -OVERLAP_MAX * tb
        pause = max(floor, plan["pause"] + rng.normal(0.0, 0.01))
        speed = p.strike_speed * plan["effort"] * math.exp(rng.normal(0.0, j))
        over = plan["overshoot"] * math.exp(rng.normal(0.0, j))
        x0 = self.intent_end
        forward = goal + over - (x0 - back)
        start = t + self.period
        self._move(start, tb, -back)
        # minimum jerk: peak speed = 1.875 distance / duration
        self._move(start + tb + pause, 1.875 * forward / speed, forward)
        e.decide_at = math.nan

    def _free(self, t: float) -> None:
        rng, p = self._rng, self.p
        self._free_count += 1
        goal = float(rng.uniform(-0.35, 0.5))
        start = t + self.period
        if self._free_count % 3 == 0:
            back = p.backswing
            x0 = self.intent_end
            self._move(start, p.backswing_time, -back)
            fwd = goal - (x0 - back)
            self._move(start + p.backswing_time + p.pause, max(0.08, 1.875 * abs(fwd) / p.strike_speed), fwd)
        else:
            dist = goal - self.intent_end
            self._move(start, p.reach_time * (max(abs(dist), 0.01) / 0.3) ** 0.33, dist)
        self.eye.free_next = t + float(rng.uniform(1.5, 2.5))
