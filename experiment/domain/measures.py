"""The paper's dependent measures, computed on the fly, one update per loop cycle.

Each measure is a small streaming object: constructed when its trial starts,
``update(...)`` once per cycle with that cycle's samples (the loop's time
base: bench time t = cycle * period, positions in rad, velocities in rad/s),
and a result as soon as it is known. Nothing is buffered: a trial of any
length costs a few floats.

Precision task (:class:`PrecisionMeasure`), the paper's section "Dependent
Measures":

* the target jumps at ``t_jump``; the handle is at ``h0`` then;
* **movement onset** (the end of the dead time): the first sample at which
  the handle has moved ``move_threshold`` (0.03 rad) from ``h0``,
  ``|handle - h0| >= 0.03``;
* **settling**: the tool error stays below ``band`` (``|tool - target| <
  0.03`` rad) for ``hold`` (0.5 s); the settling instant is where that
  in-band run began. Only runs that begin at or after the onset count (a run
  already under way at the onset counts from the onset);
* **travel time** = settling time - dead time = settling instant - onset;
* **ITAE** = integral over [0, T] of t |x - x0| dt, with t counted from the
  onset (so the dead time is excluded, as from the travel time), T the
  travel time, x the tool position and x0 the target (trapezoidal rule on
  the cycle samples). The paper's ITAE values (a few mrad s^2 for a 0.3 rad
  step settled in about 0.3 s) fit this time origin.

A tool that leaves the band before ``hold`` has passed (an overshoot back
out) restarts the run. A trial that never settles before it ends has no
travel time and no ITAE (``settled`` is false); its ``travel_time_bound`` and
``itae_bound`` give the lower bounds the trial proves (had it settled, it
could not have done so before the in-band run still open at the end, or
before the end itself), which the analysis may use to rank such a trial
rather than drop it.

Dynamic task (:class:`DynamicMeasure`):

* **impact**: the first sample with the tool at or beyond the target
  (``tool_pos >= target``; the wall there is one-sided, the strike goes
  forward, in +x);
* **maximum output velocity**: the peak forward (positive) tool velocity over
  the samples before the impact sample (the impact sample is excluded: the
  wall already acts in it);
* **gain** = maximum output velocity / peak forward handle velocity over the
  same samples (the paper: "ratio of maximum output velocity over maximum
  handle velocity", after Aiple 2018; forward, because the backswing's speed
  is not what drives the tool into the target). No impact: no measures.

**One text of the per-cycle rule.** A measure's running state is a small
record (:class:`PrecisionState`, :class:`DynamicState`: named floats and flags,
NaN for "not yet"), and its per-cycle update is a plain function of that record
and the cycle's samples (:func:`precision_update`, :func:`dynamic_update`). The
measure objects call these functions; the compiled batch kernel
(:mod:`dyrac.experiment.simulation.kernel`) compiles the same functions and runs them
on the same records, held there as rows of a numpy structured array.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class PrecisionResult:
    """Outcome of one precision trial (times in s from the target jump unless noted)."""

    onset: float | None  #: dead time: onset - jump, s (None: the handle never moved)
    settled: bool
    travel_time: float | None  #: s, settling instant - onset
    itae: float | None  #: rad s^2
    travel_time_bound: float | None  #: s, lower bound when not settled
    itae_bound: float | None  #: rad s^2, lower bound when not settled

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(slots=True)
class PrecisionState:
    """The running state of one precision trial's measure (times: bench time, s)."""

    t_jump: float  #: the target jump (the trial's start)
    target: float  #: rad, x0
    h0: float  #: rad, the handle at the jump
    move_threshold: float  #: rad, onset threshold
    band: float  #: rad, settling band half-width
    hold: float  #: s, time the tool must stay in the band
    t_onset: float = math.nan  #: movement onset (NaN: not yet)
    t_in: float = math.nan  #: start of the current in-band run after the onset (NaN: none)
    itae_in: float = 0.0  #: the ITAE integral at ``t_in``
    itae: float = 0.0  #: running integral of (t - t_onset) |x - x0| dt
    prev_t: float = 0.0  #: the previous sample's time
    prev_w: float = 0.0  #: (t - t_onset) |x - x0| at the previous sample
    settled: bool = False  #: the tool has held in the band: the result is final


def precision_update(s: PrecisionState, t: float, handle_pos: float, tool_pos: float) -> bool:
    """One cycle's sample into a precision measure's state; True once it has settled."""
    if s.settled:
        return True
    err = abs(tool_pos - s.target)
    if math.isnan(s.t_onset):
        if abs(handle_pos - s.h0) < s.move_threshold:
            return False
        s.t_onset = t
        s.prev_t, s.prev_w = t, 0.0
    else:
        w = (t - s.t_onset) * err
        s.itae += 0.5 * (s.prev_w + w) * (t - s.prev_t)
        s.prev_t, s.prev_w = t, w
    if err < s.band:
        if math.isnan(s.t_in):
            s.t_in, s.itae_in = t, s.itae
        elif t - s.t_in >= s.hold - 1e-9:
            s.settled = True
            return True
    else:
        s.t_in = math.nan
    return False


class PrecisionMeasure:
    """Travel time and ITAE of one precision trial.

    :param t_jump: s, bench time of the target jump (the trial's start).
    :param target: rad, the new target x0.
    :param handle_at_jump: rad, handle position at the jump (h0).
    :param move_threshold: rad, onset threshold (0.03).
    :param band: rad, settling band half-width (0.03).
    :param hold: s, time the tool must stay in the band (0.5).
    """

    __slots__ = ("state", "_result")

    def __init__(self, t_jump: float, target: float, handle_at_jump: float,
                 move_threshold: float = 0.03, band: float = 0.03, hold: float = 0.5) -> None:
        if not (move_threshold > 0 and band > 0 and hold > 0):
            raise ValueError("move_threshold, band and hold must be positive")
        #: the running state (:func:`precision_update` advances it)
        self.state = PrecisionState(t_jump, target, handle_at_jump, move_threshold, band, hold)
        self._result: PrecisionResult | None = None

    def update(self, t: float, handle_pos: float, tool_pos: float) -> bool:
        """Feed one cycle's sample; True once the trial's result is final (settled)."""
        if self._result is not None:
            return True
        return precision_update(self.state, t, handle_pos, tool_pos)

    @property
    def result(self) -> PrecisionResult | None:
        """The result once it is final (settled, or :meth:`finish` called), else None."""
        if self._result is None and self.state.settled:
            self._result = self._settled()
        return self._result

    def _settled(self) -> PrecisionResult:
        s = self.state
        return PrecisionResult(onset=s.t_onset - s.t_jump, settled=True,
                               travel_time=s.t_in - s.t_onset, itae=s.itae_in,
                               travel_time_bound=None, itae_bound=None)

    def finish(self) -> PrecisionResult:
        """The result at the trial's end (the next jump), settled or not."""
        r = self.result
        if r is not None:
            return r
        s = self.state
        if math.isnan(s.t_onset):
            r = PrecisionResult(None, False, None, None, None, None)
        elif not math.isnan(s.t_in):
            r = PrecisionResult(s.t_onset - s.t_jump, False, None, None, s.t_in - s.t_onset, s.itae_in)
        else:
            r = PrecisionResult(s.t_onset - s.t_jump, False, None, None,
                                max(0.0, s.prev_t - s.t_onset), s.itae)
        self._result = r
        return r


@dataclass(frozen=True)
class DynamicResult:
    """Outcome of one dynamic (hammering) trial."""

    impacted: bool
    impact_time: float | None  #: s from the trial's start (target shown)
    max_output_velocity: float | None  #: rad/s, peak forward tool velocity before impact
    max_handle_velocity: float | None  #: rad/s, peak forward handle velocity before impact
    gain: float | None  #: max_output_velocity / max_handle_velocity

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(slots=True)
class DynamicState:
    """The running state of one strike's measure (times: bench time, s)."""

    t_start: float  #: the target appeared (the trial's start)
    target: float  #: rad, the wall
    max_tool_vel: float = -math.inf  #: rad/s, peak forward tool velocity so far
    max_handle_vel: float = -math.inf  #: rad/s, peak forward handle velocity so far
    impacted: bool = False  #: the tool has reached the target
    t_impact: float = math.nan  #: the impact sample's time


def dynamic_update(s: DynamicState, t: float, handle_vel: float, tool_pos: float,
                   tool_vel: float) -> bool:
    """One cycle's sample into a strike measure's state; True from the impact on."""
    if s.impacted:
        return True
    if tool_pos >= s.target:
        s.impacted, s.t_impact = True, t
        return True
    if tool_vel > s.max_tool_vel:
        s.max_tool_vel = tool_vel
    if handle_vel > s.max_handle_vel:
        s.max_handle_vel = handle_vel
    return False


class DynamicMeasure:
    """Maximum output velocity and gain of one strike at a wall at ``target`` (rad).

    :param t_start: s, bench time the target appeared (the trial's start).
    """

    __slots__ = ("state",)

    def __init__(self, t_start: float, target: float) -> None:
        #: the running state (:func:`dynamic_update` advances it)
        self.state = DynamicState(t_start, target)

    def update(self, t: float, handle_vel: float, tool_pos: float, tool_vel: float) -> bool:
        """Feed one cycle's sample; True from the impact on."""
        return dynamic_update(self.state, t, handle_vel, tool_pos, tool_vel)

    @property
    def result(self) -> DynamicResult | None:
        """The impact's result, or None before the impact."""
        s = self.state
        if not s.impacted:
            return None
        vout = s.max_tool_vel if s.max_tool_vel > -math.inf else None
        vh = s.max_handle_vel if s.max_handle_vel > -math.inf else None
        gain = vout / vh if (vout is not None and vh is not None and vh > 1e-6) else None
        return DynamicResult(True, s.t_impact - s.t_start, vout, vh, gain)

    def finish(self) -> DynamicResult:
        """The result at the trial's end: the impact's, or none (no impact)."""
        r = self.result
        return r if r is not None else DynamicResult(False, None, None, None, None)
