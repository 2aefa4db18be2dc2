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


class PrecisionMeasure:
    """Travel time and ITAE of one precision trial.

    :param t_jump: s, bench time of the target jump (the trial's start).
    :param target: rad, the new target x0.
    :param handle_at_jump: rad, handle position at the jump (h0).
    :param move_threshold: rad, onset threshold (0.03).
    :param band: rad, settling band half-width (0.03).
    :param hold: s, time the tool must stay in the band (0.5).
    """

    __slots__ = ("t_jump", "target", "h0", "move_threshold", "band", "hold", "t_onset",
                 "_t_in", "_itae_in", "_itae", "_prev_t", "_prev_w", "result")

    def __init__(self, t_jump: float, target: float, handle_at_jump: float,
                 move_threshold: float = 0.03, band: float = 0.03, hold: float = 0.5) -> None:
        if not (move_threshold > 0 and band > 0 and hold > 0):
            raise ValueError("move_threshold, band and hold must be positive")
        self.t_jump = t_jump
        self.target = target
        self.h0 = handle_at_jump
        self.move_threshold = move_threshold
        self.band = band
        self.hold = hold
        self.t_onset: float | None = None
        self._t_in: float | None = None  # start of the current in-band run (after onset)
        self._itae_in = 0.0  # ITAE integral at _t_in
        self._itae = 0.0  # running integral of (t - t_onset) |x - x0| dt
        self._prev_t = 0.0
        self._prev_w = 0.0  # (t - t_onset) |x - x0| at the previous sample
        self.result: PrecisionResult | None = None

    def update(self, t: float, handle_pos: float, tool_pos: float) -> bool:
        """Feed one cycle's sample; True once the trial's result is final (settled)."""
        if self.result is not None:
            return True
        err = abs(tool_pos - self.target)
        if self.t_onset is None:
            if abs(handle_pos - self.h0) < self.move_threshold:
                return False
            self.t_onset = t
            self._prev_t, self._prev_w = t, 0.0
        else:
            w = (t - self.t_onset) * err
            self._itae += 0.5 * (self._prev_w + w) * (t - self._prev_t)
            self._prev_t, self._prev_w = t, w
        if err < self.band:
            if self._t_in is None:
                self._t_in, self._itae_in = t, self._itae
            elif t - self._t_in >= self.hold - 1e-9:
                self.result = self.settled_result()
                return True
        else:
            self._t_in = None
        return False

    def settled_result(self) -> PrecisionResult:
        """The result once the tool has held in the band (the in-band run began at ``_t_in``)."""
        assert self.t_onset is not None and self._t_in is not None
        return PrecisionResult(onset=self.t_onset - self.t_jump, settled=True,
                               travel_time=self._t_in - self.t_onset, itae=self._itae_in,
                               travel_time_bound=None, itae_bound=None)

    def finish(self) -> PrecisionResult:
        """The result at the trial's end (the next jump), settled or not."""
        if self.result is not None:
            return self.result
        if self.t_onset is None:
            self.result = PrecisionResult(None, False, None, None, None, None)
        elif self._t_in is not None:
            self.result = PrecisionResult(self.t_onset - self.t_jump, False, None, None,
                                          self._t_in - self.t_onset, self._itae_in)
        else:
            self.result = PrecisionResult(self.t_onset - self.t_jump, False, None, None,
                                          max(0.0, self._prev_t - self.t_onset), self._itae)
        return self.result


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


class DynamicMeasure:
    """Maximum output velocity and gain of one strike at a wall at ``target`` (rad).

    :param t_start: s, bench time the target appeared (the trial's start).
    """

    __slots__ = ("t_start", "target", "_vout", "_vhandle", "result")

    def __init__(self, t_start: float, target: float) -> None:
        self.t_start = t_start
        self.target = target
        self._vout = -math.inf
        self._vhandle = -math.inf
        self.result: DynamicResult | None = None

    def update(self, t: float, handle_vel: float, tool_pos: float, tool_vel: float) -> bool:
        """Feed one cycle's sample; True from the impact on."""
        if self.result is not None:
            return True
        if tool_pos >= self.target:
            self.result = self._result(t - self.t_start)
            return True
        if tool_vel > self._vout:
            self._vout = tool_vel
        if handle_vel > self._vhandle:
            self._vhandle = handle_vel
        return False

    def _result(self, impact_time: float) -> DynamicResult:
        vout = self._vout if self._vout > -math.inf else None
        vh = self._vhandle if self._vhandle > -math.inf else None
        gain = vout / vh if (vout is not None and vh is not None and vh > 1e-6) else None
        return DynamicResult(True, impact_time, vout, vh, gain)

    def finish(self) -> DynamicResult:
        """The result at the trial's end: the impact's, or none (no impact)."""
        if self.result is None:
            self.result = DynamicResult(False, None, None, None, None)
        return self.result
