"""Limits applied after the controller: the commands that leave the loop, never trusted to it.

Every cycle the controller's commands pass through :class:`CommandLimiter`
before they are encoded:

* stiffness within [k_min, k_max] and damping within [0, b_max] (the
  impedance law's range: the actuator is never asked for more than the
  highest stable setting);
* joint set point within the soft limits [joint_min, joint_max] and moving
  at most ``joint_slew_rate`` per second from the last set point sent;
* handle torque saturated at +-``handle_torque``.

A non-finite number (NaN, inf) in any command never leaves: the limiter
reports it and the loop halts into its safe commands (zero torque, joint
hold, soft impedance) instead. The limiter keeps one value of state, the
last joint set point, so the slew limit holds across cycles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .controller import Commands


@dataclass(frozen=True)
class Limits:
    k_min: float = 10.0  #: N m/rad
    k_max: float = 100.0  #: N m/rad
    b_max: float = 0.8  #: N m s/rad
    joint_min: float = -2.5  #: rad
    joint_max: float = 2.5  #: rad
    joint_slew_rate: float = 30.0  #: rad/s
    handle_torque: float = 10.0  #: N m

    def __post_init__(self) -> None:
        vals = (self.k_min, self.k_max, self.b_max, self.joint_min, self.joint_max,
                self.joint_slew_rate, self.handle_torque)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("limits must be finite")
        if not (0 < self.k_min <= self.k_max and self.b_max >= 0 and self.joint_min < self.joint_max
                and self.joint_slew_rate > 0 and self.handle_torque > 0):
            raise ValueError("limits: need 0 < k_min <= k_max, b_max >= 0, joint_min < joint_max, "
                             "joint_slew_rate > 0, handle_torque > 0")


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _clamp_array(x: np.ndarray, lo: Any, hi: Any) -> np.ndarray:
    # as _clamp: lo if x < lo else (hi if x > hi else x), elementwise (equal for finite x)
    out: np.ndarray = np.minimum(np.maximum(x, lo), hi)
    return out


def limit_commands(clamp: Any, tau: Any, q: Any, k: Any, b: Any, last_joint: Any, max_step: float,
                   joint_min: float, joint_max: float, handle_torque: float, k_min: Any, k_max: Any,
                   b_max: Any) -> tuple[Any, Any, Any, Any]:
    """The clamps, written once, in their order: (torque, joint set point, k, b). ``clamp`` is
    the operation (floats, arrays, or the compiled batch kernel's)."""
    q2 = clamp(clamp(q, joint_min, joint_max), last_joint - max_step, last_joint + max_step)
    return (clamp(tau, -handle_torque, handle_torque), q2, clamp(k, k_min, k_max),
            clamp(b, 0.0, b_max))


class CommandLimiter:
    """Applies :class:`Limits`; ``apply`` returns limited commands, or None if any was not finite."""

    def __init__(self, limits: Limits, period: float, initial_joint: float = 0.0) -> None:
        self.limits = limits
        self.max_step = limits.joint_slew_rate * period
        self.last_joint = _clamp(initial_joint, limits.joint_min, limits.joint_max)
        self.limited = 0  #: cycles in which at least one command was changed

    def reset(self, joint: float) -> None:
        """Start the slew limit from ``joint`` (the motor's position at start-up)."""
        if math.isfinite(joint):
            self.last_joint = _clamp(joint, self.limits.joint_min, self.limits.joint_max)

    def apply(self, cmd: Commands) -> Commands | None:
        tau, q, k, b = cmd
        # NaN fails every comparison: test finiteness explicitly (inf - inf is NaN too)
        if not (math.isfinite(tau) and math.isfinite(q) and math.isfinite(k) and math.isfinite(b)):
            return None
        lim = self.limits
        out = Commands(*limit_commands(_clamp, tau, q, k, b, self.last_joint, self.max_step,
                                       lim.joint_min, lim.joint_max, lim.handle_torque,
                                       lim.k_min, lim.k_max, lim.b_max))
        self.last_joint = out.joint_pos_set
        if out != cmd:
            self.limited += 1
        return out


class BatchLimiter:
    """:class:`CommandLimiter` over ``n`` lanes at once (the batch simulator's).

    The same clamps in the same order, elementwise; the impedance range may
    differ per lane (:meth:`set_lane`: a sweep varies k_min). ``apply``
    returns the limited commands and a mask of the lanes whose commands were
    all finite (the others would have halted a run on the bus).
    """

    def __init__(self, limits: Limits, period: float, n: int) -> None:
        self.limits = limits
        self.max_step = limits.joint_slew_rate * period
        self.last_joint = np.zeros(n)
        self.k_lo = np.full(n, limits.k_min)
        self.k_hi = np.full(n, limits.k_max)
        self.b_hi = np.full(n, limits.b_max)

    def set_lane(self, lane: int, limits: Limits) -> None:
        lim = self.limits
        if (limits.joint_min, limits.joint_max, limits.joint_slew_rate, limits.handle_torque) != (
                lim.joint_min, lim.joint_max, lim.joint_slew_rate, lim.handle_torque):
            raise ValueError("batch lanes share the joint and torque limits")
        self.k_lo[lane], self.k_hi[lane], self.b_hi[lane] = limits.k_min, limits.k_max, limits.b_max

    def reset(self, lane: int, joint: float) -> None:
        """Start lane ``lane``'s slew limit from ``joint`` (as :meth:`CommandLimiter.reset`)."""
        if math.isfinite(joint):
            self.last_joint[lane] = _clamp(joint, self.limits.joint_min, self.limits.joint_max)

    def apply(self, tau: np.ndarray, q: np.ndarray, k: np.ndarray,
              b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        lim = self.limits
        finite = np.isfinite(tau) & np.isfinite(q) & np.isfinite(k) & np.isfinite(b)
        last = self.last_joint
        out = limit_commands(_clamp_array, tau, q, k, b, last, self.max_step, lim.joint_min,
                             lim.joint_max, lim.handle_torque, self.k_lo, self.k_hi, self.b_hi)
        self.last_joint = np.where(finite, out[1], last)
        return (*out, finite)
