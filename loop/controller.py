"""The teleoperation controller: pure, one call per cycle.

Four-channel architecture after Hashtrudi-Zaad and Salcudean, as the paper
tunes it (identical in every mode): C_m = -C_4 = 0.8 + 10/s, C_1 = 1,
C_2 = 1, C_3 unused (the tool is position controlled).

Reading of the block diagram, with x_m, v_m the handle position and
velocity, x_s, v_s the joint motor's (the tool device is the position
controlled motor; the elastic element sits behind it) and f_e the elastic
element's torque on the end effector::

    joint position set point  q_set = C_1 x_m
    handle torque             tau_m = -C_m v_m - C_4 v_s - C_2 f_e
                                    = 0.8 (v_s - v_m) + 10 (x_s - x_m) - f_e

The summing junction of the handle command has all three inputs negative in
the paper's figure. With C_4 = -C_m that is a PD coupling pulling the handle
toward the motor, minus the elastic torque fed back: pushing the tool
forward against its own inertia (or a wall) deflects the spring positively,
and the handle pushes back on the hand. ``tests/test_end_to_end.py`` checks
that sign on the bus.

Velocities. The handle state frame carries v_m; the motor's v_s is the
backward difference of its position. Both pass through the same
configurable filter (``velocity_filter``: first-order low-pass at
``velocity_cutoff_hz``, or ``none``). The impedance law reads the filtered
|v_m|: encoder velocity is noisy, and a noisy speed would make mode A's
stiffness chatter.

``update`` takes the state and the measurements and returns the new state
and the commands; it reads no clock and keeps nothing between calls. Its
arithmetic is elementwise: given measurements that are numpy arrays (one
element per trial) it computes a batch of trials with the same formula
(:mod:`dyrac.harness.batch`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

from dyrac.hal.devices import Commands, Measurements

from .impedance import Law

FILTERS = ("lowpass", "none")  #: the velocity filters (``controller.velocity_filter``)

__all__ = ["FILTERS", "Commands", "ControllerParams", "ControllerState", "Measurements",
           "TeleopController"]


@dataclass(frozen=True)
class ControllerParams:
    cm_kp: float = 0.8  #: N m s/rad, proportional part of C_m (on velocity)
    cm_ki: float = 10.0  #: N m/rad, integral part of C_m (on velocity, i.e. on position)
    c1: float = 1.0  #: position channel, handle -> joint set point
    c2: float = 1.0  #: force channel, elastic torque -> handle
    velocity_filter: str = "lowpass"
    velocity_cutoff_hz: float = 30.0


class ControllerState(NamedTuple):
    handle_vel_f: float  #: filtered handle velocity, rad/s
    motor_vel_f: float  #: filtered motor velocity, rad/s
    motor_pos_prev: float  #: rad
    law: Any = 0.0  #: the impedance law's own state (:meth:`dyrac.loop.impedance.Law.update`)


class TeleopController:
    """C_m, C_1, C_2 and the impedance law C_Zs."""

    def __init__(self, params: ControllerParams, law: Law) -> None:
        if params.velocity_filter not in FILTERS:
            raise ValueError(f"unknown velocity filter {params.velocity_filter!r}")
        self.p = params
        self.law = law
        self._lowpass = params.velocity_filter == "lowpass"
        self._wc = 2.0 * math.pi * params.velocity_cutoff_hz
        self._alpha_dt = (0.0, 0.0)  # (dt, alpha) of the last call: dt is constant in a run

    def initial_state(self, m: Measurements) -> ControllerState:
        return ControllerState(m.handle_vel, 0.0, m.motor_pos, self.law.start(m.handle_vel))

    def update(self, s: ControllerState, m: Measurements, t: float,
               dt: float) -> tuple[ControllerState, Commands]:
        p = self.p
        alpha = self.alpha(dt)
        vm, vs, torque, q_set = teleop_step(s.handle_vel_f, s.motor_vel_f, s.motor_pos_prev,
                                            m.handle_pos, m.handle_vel, m.motor_pos, m.spring_torque,
                                            dt, self._lowpass, alpha, p.cm_kp, p.cm_ki, p.c1, p.c2)
        law_state, k, b = self.law.update(s.law, vm, dt)
        return (ControllerState(vm, vs, m.motor_pos, law_state), Commands(torque, q_set, k, b))

    def alpha(self, dt: float) -> float:
        """The velocity filter's gain for a cycle of ``dt`` (0 without the filter)."""
        if not self._lowpass:
            return 0.0
        last_dt, alpha = self._alpha_dt
        if dt != last_dt:
            alpha = 1.0 - math.exp(-self._wc * dt)
            self._alpha_dt = (dt, alpha)
        return alpha


def teleop_step(handle_vel_f: Any, motor_vel_f: Any, motor_pos_prev: Any, handle_pos: Any,
                handle_vel: Any, motor_pos: Any, spring_torque: Any, dt: float, lowpass: bool,
                alpha: float, cm_kp: float, cm_ki: float, c1: float,
                c2: float) -> tuple[Any, Any, Any, Any]:
    """The controller's arithmetic, written once: (filtered v_m, filtered v_s, handle torque,
    joint set point). Floats or arrays alike; the compiled batch kernel compiles it too."""
    motor_vel = (motor_pos - motor_pos_prev) / dt
    if lowpass:
        vm = handle_vel_f + alpha * (handle_vel - handle_vel_f)
        vs = motor_vel_f + alpha * (motor_vel - motor_vel_f)
    else:
        vm, vs = handle_vel, motor_vel
    torque = cm_kp * (vs - vm) + cm_ki * (motor_pos - handle_pos) - c2 * spring_torque
    return vm, vs, torque, c1 * handle_pos
