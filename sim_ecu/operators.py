"""Operator models that move the simulated handle.

An operator is an intent trajectory x_ref(t) (with its velocity) and an arm
impedance (stiffness K, damping B) through which the hand pulls the handle
toward it: tau_hand = K (x_ref - x) + B (v_ref - v). A stiff arm makes the
operator a position source (``hold``, ``step``, ``chirp``); a human-like arm
lets the handle's motor torque push the hand back (``reach``, ``strike``).

Profiles (parameters in the ``[operator.*]`` tables of the configuration):

* ``hold``: keep the start position.
* ``step``: +``amplitude`` (0.3 rad) within ``rise_time`` (50 ms) from
  ``start`` (0.5 s), then hold; minimum-jerk shape; stiff arm.
* ``chirp``: sinusoidal sweep of ``amplitude`` from ``f0`` to ``f1`` Hz
  (exponential in frequency) over ``sweep_time``, from ``start``; stiff arm.
* ``reach``: a minimum-jerk reach to ``target`` of duration ``duration``
  after ``start`` plus a reaction time; human arm.
* ``strike``: a hammering motion: back by ``backswing`` over
  ``backswing_time``, then forward to ``target + overshoot`` (aiming through
  the target, as people hammer) in ``strike_time``; human arm.

Minimum-jerk segments: x(s) = x0 + d (10 s^3 - 15 s^4 + 6 s^5), s = (t - t0)/T,
the classic model of unconstrained human reaching (Flash and Hogan, 1985).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable


def min_jerk_segment(s: float, d: float, duration: float) -> tuple[float, float]:
    """Displacement and velocity at phase ``s`` in [0, 1] of a minimum-jerk move of ``d`` in ``duration`` s.

    The one place the minimum-jerk shape is written (the experiment's synthetic
    participants sum such segments).
    """
    return (d * s * s * s * (10.0 - 15.0 * s + 6.0 * s * s),
            d * 30.0 * s * s * (1.0 - s) * (1.0 - s) / duration)


def min_jerk(t: float, t0: float, duration: float, x0: float, x1: float) -> tuple[float, float]:
    """Position and velocity of a minimum-jerk move from x0 (at t0) to x1."""
    if t <= t0:
        return x0, 0.0
    if t >= t0 + duration:
        return x1, 0.0
    dx, vel = min_jerk_segment((t - t0) / duration, x1 - x0, duration)
    return x0 + dx, vel


@dataclass(frozen=True)
class Operator:
    """An operator: intent (t -> (x_ref, v_ref)) and arm impedance."""

    name: str
    reference: Callable[[float], tuple[float, float]]
    stiffness: float  #: N m/rad
    damping: float  #: N m s/rad


def hold(start_position: float = 0.0, arm_stiffness: float = 2000.0,
         arm_damping: float = 8.0) -> Operator:
    return Operator("hold", lambda t: (start_position, 0.0), arm_stiffness, arm_damping)


def step(start: float = 0.5, amplitude: float = 0.3, rise_time: float = 0.05,
         start_position: float = 0.0, arm_stiffness: float = 2000.0,
         arm_damping: float = 8.0) -> Operator:
    return Operator("step", lambda t: min_jerk(t, start, rise_time, start_position,
                                               start_position + amplitude),
                    arm_stiffness, arm_damping)


def chirp(start: float = 0.5, amplitude: float = 0.05, f0: float = 0.5, f1: float = 20.0,
          sweep_time: float = 10.0, start_position: float = 0.0, arm_stiffness: float = 2000.0,
          arm_damping: float = 8.0) -> Operator:
    if not (0 < f0 < f1) or sweep_time <= 0:
        raise ValueError("chirp needs 0 < f0 < f1 and sweep_time > 0")
    rate = math.log(f1 / f0) / sweep_time
    ramp = 0.2  # s of amplitude fade-in and fade-out, avoids a velocity step

    def ref(t: float) -> tuple[float, float]:
        tau = t - start
        if tau <= 0 or tau >= sweep_time:
            return start_position, 0.0
        phase = 2.0 * math.pi * f0 * (math.exp(rate * tau) - 1.0) / rate
        omega = 2.0 * math.pi * f0 * math.exp(rate * tau)
        env, denv = 1.0, 0.0
        if tau < ramp:
            env, denv = tau / ramp, 1.0 / ramp
        elif tau > sweep_time - ramp:
            env, denv = (sweep_time - tau) / ramp, -1.0 / ramp
        return (start_position + amplitude * env * math.sin(phase),
                amplitude * (denv * math.sin(phase) + env * omega * math.cos(phase)))

    return Operator("chirp", ref, arm_stiffness, arm_damping)


def reach(start: float = 0.5, target: float = 0.3, duration: float = 0.45,
          reaction_time: float = 0.2, start_position: float = 0.0,
          arm_stiffness: float = 40.0, arm_damping: float = 1.2) -> Operator:
    return Operator("reach", lambda t: min_jerk(t, start + reaction_time, duration,
                                                start_position, target),
                    arm_stiffness, arm_damping)


def strike(start: float = 0.5, target: float = 0.3, start_position: float = 0.0,
           backswing: float = 0.25, backswing_time: float = 0.35, overshoot: float = 0.3,
           strike_time: float = 0.15, arm_stiffness: float = 60.0,
           arm_damping: float = 1.5) -> Operator:
    back = start_position - backswing
    t1 = start + backswing_time

    def ref(t: float) -> tuple[float, float]:
        if t < t1:
            return min_jerk(t, start, backswing_time, start_position, back)
        return min_jerk(t, t1, strike_time, back, target + overshoot)

    return Operator("strike", ref, arm_stiffness, arm_damping)


PROFILES: dict[str, Callable[..., Operator]] = {
    "hold": hold, "step": step, "chirp": chirp, "reach": reach, "strike": strike,
}


def make_operator(name: str, params: dict[str, Any] | None = None) -> Operator:
    """Build the operator profile ``name`` with keyword ``params``."""
    try:
        factory = PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown operator {name!r} (choose from {', '.join(PROFILES)})") from None
    params = dict(params or {})
    for key, v in params.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"operator.{name}.{key}: must be a finite number, got {v!r}")
        if key in _POSITIVE and not v > 0:
            raise ValueError(f"operator.{name}.{key}: must be > 0, got {v:g}")
        if key in _NONNEGATIVE and v < 0:
            raise ValueError(f"operator.{name}.{key}: must be >= 0, got {v:g}")
    try:
        return factory(**params)
    except TypeError as exc:
        raise ValueError(f"operator {name}: {exc}") from None


#: parameters that must be > 0 (durations, s; frequencies, Hz) or >= 0 (times from the
#: run's start, s; arm stiffness N m/rad and damping N m s/rad; the backswing's size, rad)
_POSITIVE = ("rise_time", "duration", "backswing_time", "strike_time", "sweep_time", "f0", "f1")
_NONNEGATIVE = ("start", "reaction_time", "arm_stiffness", "arm_damping", "backswing")
