"""Physics of the simulated bench: the Dyrac actuator and the handle.

Dyrac, after the paper's system identification (hysteresis and position
holding error removed):

* joint motor, set position -> actual position: 2nd-order Butterworth
  low-pass, 20 Hz cut-off;
* stiffness motor, set -> actual: 2nd-order Butterworth low-pass, 10 Hz
  cut-off. The bench commands stiffness and damping directly; both set
  points pass through this filter (the paper models the stiffness
  mechanism's kinematics, which it does not publish; here k itself is the
  filtered quantity);
* end effector of inertia m = 0.0125 kg m^2 on an elastic element between
  motor (position q) and end effector (position x)::

      m x'' = k (q - x) + b (q' - x') + tau_wall

* environment: free air, or a one-sided wall at x_w (k_wall = 10000 N m/rad,
  b_wall = 20 N m s/rad) that only pushes: tau_wall = -(k_wall (x - x_w) +
  b_wall x') while x > x_w and that torque is negative, else 0.

Integration. The two Butterworth filters are discretised exactly (zero-order
hold on the set point, matrix exponential computed once). The end effector
uses the trapezoidal rule, which is A-stable and adds no numerical damping;
its frequency error is about (w h)^2 / 12. In free air one step per 1 ms
cycle gives 0.07 % at the H setting (w = 89 rad/s). Near and in contact with
the wall (w = 894 rad/s) the step is split into ``contact_substeps``
sub-steps (default 10: 0.07 % again), and the sub-step in which contact begins is
split at the crossing. ``tests/test_model.py`` checks all three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm


def trapezoid_step(x0: float, v0: float, m: float, k: float, b: float,
                   f0: float, f1: float, h: float) -> tuple[float, float]:
    """One trapezoidal step of m x'' = -k x - b x' + f(t), f given at both ends."""
    v1 = (m * v0 - h * k * x0 - 0.5 * h * (b + 0.5 * h * k) * v0 + 0.5 * h * (f0 + f1)) / (
        m + 0.5 * h * b + 0.25 * h * h * k)
    return x0 + 0.5 * h * (v0 + v1), v1


def butterworth_coefficients(cutoff_hz: float, h: float) -> tuple[float, ...]:
    """Exact zero-order-hold step of a 2nd-order Butterworth low-pass: (a, b, c, d, g0, g1)."""
    if cutoff_hz <= 0 or h <= 0:
        raise ValueError("cut-off and step must be positive")
    w = 2.0 * math.pi * cutoff_hz
    a = np.array([[0.0, 1.0], [-w * w, -math.sqrt(2.0) * w]])
    bvec = np.array([[0.0], [w * w]])
    aug = np.zeros((3, 3))
    aug[:2, :2] = a * h
    aug[:2, 2:] = bvec * h
    e = expm(aug)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]),
            float(e[0, 2]), float(e[1, 2]))


def butterworth_step(p: tuple[float, ...], y: Any, yd: Any, u: Any) -> tuple[Any, Any]:
    """One step of the filter with coefficients ``p``: floats or arrays alike."""
    a, b, c, d, g0, g1 = p
    return a * y + b * yd + g0 * u, c * y + d * yd + g1 * u


class Butterworth2:
    """2nd-order Butterworth low-pass, exact zero-order-hold discretisation.

    State: output y and its derivative y'. ``step(u)`` advances by ``h``
    with the input held at ``u``.
    """

    __slots__ = ("y", "yd", "_p", "h", "cutoff_hz")

    def __init__(self, cutoff_hz: float, h: float, initial: float = 0.0) -> None:
        self._p = butterworth_coefficients(cutoff_hz, h)
        self.h = h
        self.cutoff_hz = cutoff_hz
        self.y = initial
        self.yd = 0.0

    def reset(self, value: float) -> None:
        self.y = value
        self.yd = 0.0

    def step(self, u: float) -> float:
        self.y, self.yd = butterworth_step(self._p, self.y, self.yd, u)
        return self.y


@dataclass(frozen=True)
class ActuatorParams:
    """Parameters of the simulated Dyrac (defaults: the paper's)."""

    inertia: float = 0.0125  #: kg m^2, end effector
    joint_cutoff_hz: float = 20.0
    stiffness_cutoff_hz: float = 10.0
    wall_stiffness: float = 10000.0  #: N m/rad
    wall_damping: float = 20.0  #: N m s/rad
    contact_substeps: int = 10
    contact_margin: float = 0.02  #: rad before the wall where sub-stepping starts


class ActuatorModel:
    """The Dyrac actuator and its environment, stepped once per cycle."""

    def __init__(self, params: ActuatorParams, period: float, k0: float, b0: float) -> None:
        self.p = params
        self.period = period
        n = params.contact_substeps
        self._joint = (Butterworth2(params.joint_cutoff_hz, period),
                       Butterworth2(params.joint_cutoff_hz, period / n))
        self._k = (Butterworth2(params.stiffness_cutoff_hz, period, k0),
                   Butterworth2(params.stiffness_cutoff_hz, period / n, k0))
        self._b = (Butterworth2(params.stiffness_cutoff_hz, period, b0),
                   Butterworth2(params.stiffness_cutoff_hz, period / n, b0))
        self.x = 0.0  #: end-effector position, rad
        self.v = 0.0  #: end-effector velocity, rad/s
        self.wall_enabled = False
        self.wall_position = 0.0
        self.contact = False

    # the fine and coarse filter pairs always hold the same state
    def _sync_filters(self, src: int) -> None:
        dst = 1 - src
        for pair in (self._joint, self._k, self._b):
            pair[dst].y = pair[src].y
            pair[dst].yd = pair[src].yd

    def reset(self, position: float, k: float, b: float) -> None:
        """Put motor and end effector at rest at ``position`` with impedance k, b."""
        for f in self._joint:
            f.reset(position)
        for f in self._k:
            f.reset(k)
        for f in self._b:
            f.reset(b)
        self.x, self.v = position, 0.0

    @property
    def motor_position(self) -> float:
        return self._joint[0].y

    @property
    def motor_velocity(self) -> float:
        return self._joint[0].yd

    @property
    def stiffness(self) -> float:
        return self._k[0].y

    @property
    def damping(self) -> float:
        return self._b[0].y

    @property
    def spring_torque(self) -> float:
        j = self._joint[0]
        return self._k[0].y * (j.y - self.x) + self._b[0].y * (j.yd - self.v)

    def _near_wall(self) -> bool:
        return self.wall_enabled and self.x + abs(self.v) * self.period > (
            self.wall_position - self.p.contact_margin)

    def step(self, position_set: float, k_set: float, b_set: float) -> None:
        """Advance one cycle with the set points held."""
        if self._near_wall():
            idx, n = 1, self.p.contact_substeps
        else:
            idx, n = 0, 1
        joint, kf, bf = self._joint[idx], self._k[idx], self._b[idx]
        p = self.p
        (joint.y, joint.yd, kf.y, kf.yd, bf.y, bf.yd, self.x, self.v, self.contact) = actuator_substeps(
            joint._p, kf._p, bf._p, joint.h, n, p.inertia, p.wall_stiffness, p.wall_damping,
            self.wall_enabled, self.wall_position, joint.y, joint.yd, kf.y, kf.yd, bf.y, bf.yd,
            self.x, self.v, position_set, k_set, b_set)
        self._sync_filters(idx)


def actuator_substeps(jp: tuple[float, ...], kp: tuple[float, ...], bp: tuple[float, ...], h: float,
                      n: int, m: float, kw: float, bw: float, wall_enabled: bool, xw: float,
                      qy: float, qyd: float, ky: float, kyd: float, by: float, byd: float,
                      x: float, v: float, position_set: float, k_set: float,
                      b_set: float) -> tuple[float, float, float, float, float, float, float, float, bool]:
    """``n`` sub-steps of ``h`` of one actuator (motor filter ``jp``, stiffness and damping
    filters ``kp``, ``bp``; end effector of inertia ``m``; the wall ``kw``, ``bw`` at ``xw``).

    Returns the new (qy, qyd, ky, kyd, by, byd, x, v) and whether the tool touched the wall.
    :class:`ActuatorModel` and, for its lanes near the wall, :class:`ActuatorBatch` step with it.
    """
    contact = False
    for _ in range(n):
        k, b = ky, by
        f0 = k * qy + b * qyd
        qy, qyd = butterworth_step(jp, qy, qyd, position_set)
        f1 = k * qy + b * qyd
        ky, kyd = butterworth_step(kp, ky, kyd, k_set)
        by, byd = butterworth_step(bp, by, byd, b_set)
        if wall_enabled and x > xw and kw * (x - xw) + bw * v > 0.0:
            contact = True
            x, v = trapezoid_step(x, v, m, k + kw, b + bw, f0 + kw * xw, f1 + kw * xw, h)
            continue
        x1, v1 = trapezoid_step(x, v, m, k, b, f0, f1, h)
        if wall_enabled and x1 > xw >= x:
            # contact begins inside this sub-step: free flight up to the crossing
            # (located linearly), then contact for the rest. Without this split the
            # impulsive onset of wall damping (b_wall v) lands up to a whole
            # sub-step late or early.
            contact = True
            theta = (xw - x) / (x1 - x)
            fc = f0 + theta * (f1 - f0)
            x, v = trapezoid_step(x, v, m, k, b, f0, fc, theta * h)
            x, v = trapezoid_step(x, v, m, k + kw, b + bw, fc + kw * xw, f1 + kw * xw,
                                  (1.0 - theta) * h)
        else:
            x, v = x1, v1
    return qy, qyd, ky, kyd, by, byd, x, v, contact


@dataclass(frozen=True)
class HandleParams:
    """The simulated handle device: a rigid 1-DOF handle."""

    inertia: float = 0.01  #: kg m^2, handle and hand
    torque_limit: float = 10.0  #: N m, motor saturation


class HandleModel:
    """Rigid handle driven by its motor and by the operator's arm impedance.

    J x'' = tau_motor + K_op (x_ref - x) + B_op (v_ref - v), trapezoidal rule.
    """

    def __init__(self, params: HandleParams, period: float) -> None:
        self.p = params
        self.period = period
        self.x = 0.0
        self.v = 0.0
        self.torque = 0.0  #: motor torque applied in the last step (after saturation)

    def step(self, torque_cmd: float, x_ref0: float, v_ref0: float, x_ref1: float, v_ref1: float,
             k_op: float, b_op: float) -> None:
        lim = self.p.torque_limit
        tau = lim if torque_cmd > lim else (-lim if torque_cmd < -lim else torque_cmd)
        self.torque = tau
        self.x, self.v = handle_step(self.x, self.v, self.p.inertia, tau, x_ref0, v_ref0, x_ref1, v_ref1,
                                     k_op, b_op, self.period)


def handle_step(x: Any, v: Any, inertia: float, tau: Any, x_ref0: Any, v_ref0: Any, x_ref1: Any,
                v_ref1: Any, k_op: Any, b_op: Any, h: float) -> tuple[Any, Any]:
    """The handle over one step with motor torque ``tau`` (saturated): floats or arrays alike."""
    f0 = tau + k_op * x_ref0 + b_op * v_ref0
    f1 = tau + k_op * x_ref1 + b_op * v_ref1
    return trapezoid_step(x, v, inertia, k_op, b_op, f0, f1, h)


class ActuatorBatch:
    """``n`` actuators stepped at once: :class:`ActuatorModel`'s physics on arrays.

    One element per lane (an independent trial). The filters, the
    trapezoidal rule and the wall are the same functions as the single
    model's (:func:`butterworth_step`, :func:`trapezoid_step`); where the
    single model branches (near the wall or not, in contact or not, contact
    beginning inside a sub-step) the batch computes the branches and selects
    per lane, so every lane's arithmetic is the single model's, operation for
    operation. The stiffness motor's cut-off may differ per lane
    (:meth:`reset`), as in a sweep over its bandwidth.
    """

    #: up to this many lanes at the wall step one by one through :func:`actuator_substeps`
    SCALAR_NEAR = 12

    def __init__(self, params: ActuatorParams, period: float, n: int) -> None:
        self.p = params
        self.period = period
        self.n = n
        sub = params.contact_substeps
        self._h = (period, period / sub)
        self._jc = (butterworth_coefficients(params.joint_cutoff_hz, period),
                    butterworth_coefficients(params.joint_cutoff_hz, period / sub))
        # per-lane stiffness motor coefficients, coarse and fine: (6, n) each
        self._kc = [np.empty((6, n)), np.empty((6, n))]
        self._kc_cache: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self._kc_lane: list[tuple[tuple[float, ...], tuple[float, ...]]] = [((), ())] * n
        z = np.zeros(n)
        self.qy, self.qyd = z.copy(), z.copy()  #: joint motor position, velocity
        self.ky, self.kyd = z.copy(), z.copy()  #: stiffness and its rate
        self.by, self.byd = z.copy(), z.copy()  #: damping and its rate
        self.x, self.v = z.copy(), z.copy()  #: end effector
        self.wall_enabled = np.zeros(n, dtype=bool)
        self.wall_position = z.copy()
        self.contact = np.zeros(n, dtype=bool)
        for i in range(n):
            self._set_cutoff(i, params.stiffness_cutoff_hz)

    def _set_cutoff(self, lane: int, hz: float) -> None:
        c = self._kc_cache.get(hz)
        if c is None:
            c = self._kc_cache[hz] = (butterworth_coefficients(hz, self._h[0]),
                                      butterworth_coefficients(hz, self._h[1]))
        self._kc[0][:, lane] = c[0]
        self._kc[1][:, lane] = c[1]
        self._kc_lane[lane] = c

    def reset(self, lane: int, position: float, k: float, b: float,
              stiffness_cutoff_hz: float | None = None) -> None:
        """Lane ``lane`` at rest at ``position`` with impedance k, b (a new trial), free air."""
        self._set_cutoff(lane, self.p.stiffness_cutoff_hz if stiffness_cutoff_hz is None
                         else stiffness_cutoff_hz)
        self.qy[lane], self.qyd[lane] = position, 0.0
        self.ky[lane], self.kyd[lane] = k, 0.0
        self.by[lane], self.byd[lane] = b, 0.0
        self.x[lane], self.v[lane] = position, 0.0
        self.wall_enabled[lane] = False
        self.wall_position[lane] = 0.0
        self.contact[lane] = False

    @property
    def spring_torque(self) -> np.ndarray:
        return self.ky * (self.qy - self.x) + self.by * (self.qyd - self.v)

    def step(self, position_set: np.ndarray, k_set: np.ndarray, b_set: np.ndarray) -> None:
        """Advance every lane one cycle with its set points held."""
        near = self.wall_enabled & (self.x + np.abs(self.v) * self.period
                                    > self.wall_position - self.p.contact_margin)
        if not near.any():
            self._advance(None, 0, 1, position_set, k_set, b_set)
            return
        close = np.nonzero(near)[0]
        if len(close) > self.SCALAR_NEAR:
            if len(close) == self.n:
                self._advance(None, 1, self.p.contact_substeps, position_set, k_set, b_set)
                return
            self._advance(np.nonzero(~near)[0], 0, 1, position_set, k_set, b_set)
            self._advance(close, 1, self.p.contact_substeps, position_set, k_set, b_set)
            return
        # few lanes at the wall: each through the single model's own function (cheaper than
        # ten sub-steps of array operations on a handful of elements)
        far = np.nonzero(~near)[0]
        if len(far):
            self._advance(far if len(far) < self.n else None, 0, 1, position_set, k_set, b_set)
        p = self.p
        jp, h, sub = self._jc[1], self._h[1], p.contact_substeps
        m, kw, bw = p.inertia, p.wall_stiffness, p.wall_damping
        arrays = (self.qy, self.qyd, self.ky, self.kyd, self.by, self.byd, self.x, self.v)
        for i in close.tolist():
            kp = self._kc_lane[i][1]
            out = actuator_substeps(jp, kp, kp, h, sub, m, kw, bw, True, float(self.wall_position[i]),
                                    *(float(a[i]) for a in arrays), float(position_set[i]),
                                    float(k_set[i]), float(b_set[i]))
            for a, val in zip(arrays, out):
                a[i] = val
            self.contact[i] = out[8]

    def _advance(self, sel: np.ndarray | None, which: int, n: int, qs: np.ndarray, ks: np.ndarray,
                 bs: np.ndarray) -> None:
        if sel is None:
            def g(a: np.ndarray) -> np.ndarray:
                return a
        else:
            def g(a: np.ndarray) -> np.ndarray:
                return a[sel]
        m, kw, bw = self.p.inertia, self.p.wall_stiffness, self.p.wall_damping
        h = self._h[which]
        jp = self._jc[which]
        kc = self._kc[which]
        kp = tuple(g(kc[i]) for i in range(6))
        qy, qyd, ky, kyd, by, byd = (g(a) for a in (self.qy, self.qyd, self.ky, self.kyd,
                                                      self.by, self.byd))
        x, v = g(self.x), g(self.v)
        we, xw = g(self.wall_enabled), g(self.wall_position)
        qs, ks, bs = g(qs), g(ks), g(bs)
        contact = np.zeros(len(x), dtype=bool)
        any_wall = bool(we.any())
        for _ in range(n):
            k, b = ky, by
            f0 = k * qy + b * qyd
            qy, qyd = butterworth_step(jp, qy, qyd, qs)
            f1 = k * qy + b * qyd
            ky, kyd = butterworth_step(kp, ky, kyd, ks)
            by, byd = butterworth_step(kp, by, byd, bs)
            x1, v1 = trapezoid_step(x, v, m, k, b, f0, f1, h)
            if not any_wall:
                x, v = x1, v1
                continue
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                in_c = we & (x > xw) & (kw * (x - xw) + bw * v > 0.0)
                cross = we & ~in_c & (x1 > xw) & (xw >= x)
                nx, nv = x1, v1
                if in_c.any():
                    xc, vc = trapezoid_step(x, v, m, k + kw, b + bw, f0 + kw * xw, f1 + kw * xw, h)
                    nx, nv = np.where(in_c, xc, nx), np.where(in_c, vc, nv)
                if cross.any():
                    # contact begins inside this sub-step (see ActuatorModel.step)
                    theta = (xw - x) / (x1 - x)
                    fc = f0 + theta * (f1 - f0)
                    xa, va = trapezoid_step(x, v, m, k, b, f0, fc, theta * h)
                    xb, vb = trapezoid_step(xa, va, m, k + kw, b + bw, fc + kw * xw, f1 + kw * xw,
                                            (1.0 - theta) * h)
                    nx, nv = np.where(cross, xb, nx), np.where(cross, vb, nv)
            contact |= in_c | cross
            x, v = nx, nv
        if sel is None:
            self.qy, self.qyd, self.ky, self.kyd, self.by, self.byd = qy, qyd, ky, kyd, by, byd
            self.x, self.v, self.contact = x, v, contact
        else:
            for name, val in (("qy", qy), ("qyd", qyd), ("ky", ky), ("kyd", kyd), ("by", by),
                              ("byd", byd), ("x", x), ("v", v), ("contact", contact)):
                getattr(self, name)[sel] = val
