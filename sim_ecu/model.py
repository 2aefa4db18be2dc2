"""Physics of the simulated bench: the Dyrac actuator and the handle.

Dyrac, after the paper's system identification (hysteresis and position
holding error removed):

* joint motor, set position -> actual position: 2nd-order Butterworth
  low-pass, 20 Hz cut-off;
* stiffness motor, set -> actual position: 2nd-order Butterworth low-pass,
  10 Hz cut-off, acting on the motor's **position** within its travel; the
  stiffness-changing mechanism turns that position into k
  (:func:`mechanism_impedance`, see "The stiffness mechanism" below);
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

The stiffness mechanism
-----------------------
The paper's model "included a model of the kinematic of the stiffness
changing mechanism" but publishes neither the kinematics nor how damping is
set; only the stiffness motor's 10 Hz response. What this model chose:

* **Travel.** The stiffness motor's position s is normalised to its travel,
  0 (softest) to 1 (stiffest), and the travel ends at two hard end stops.
  The 10 Hz Butterworth is the position-controlled motor's closed-loop
  response; when a step would carry it past a stop (a Butterworth
  overshoots a step by 4.3 %), the stop holds it: the position stays at the
  stop and the motor's speed into the stop is lost (an inelastic stop). The
  set point never asks for more than the travel.
* **Map.** ``sqrt(k)`` is linear in s: k(s) = (sqrt(k_min) + (sqrt(k_max) -
  sqrt(k_min)) s)^2. A lever-type stiffness mechanism (the spring acts
  through a lever whose arm the motor moves; the output stiffness goes with
  the square of the arm) has this shape. It is monotone, maps the travel
  exactly onto [k_min, k_max] (the paper's L and H, 10 and 100 N m/rad), and
  makes the tool's natural frequency sqrt(k/m) linear in the travel (4.5 Hz
  at 0, 14.2 Hz at 1).
* **Damping.** The damping set point is realised by a damper of the same
  kind: its own position d in [0, 1] with end stops, the same 10 Hz
  response (the paper gives the time behaviour of the impedance only through
  the stiffness motor; the model before this one filtered b with it too),
  and a linear map b = b_max d, b_max = 0.8 N m s/rad (H's damping, the
  highest the paper uses: the A law clips at it). So b is never negative and
  never above b_max.

The bus still speaks k and b (``STIFF_CMD``, ``STIFF_STATE``): the ECU
turns set points into positions with :func:`mechanism_setpoints` (the map's
inverse, clipped to the travel) and reports the impedance the mechanism has
(:func:`mechanism_impedance` of the actual positions). Those two functions
and :meth:`TravelMotor.step` are the whole mechanism.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from scipy.linalg import expm


def trapezoid_step(x0: Any, v0: Any, m: float, k: Any, b: Any,
                   f0: Any, f1: Any, h: Any) -> tuple[Any, Any]:
    """One trapezoidal step of m x'' = -k x - b x' + f(t), f given at both ends: floats or
    arrays alike."""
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


def butterworth_step(p: tuple[Any, ...], y: Any, yd: Any, u: Any) -> tuple[Any, Any]:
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
        return cast(float, self.y)  # the scalar form of a function written for arrays too


class TravelMotor(Butterworth2):
    """A position-controlled motor with end stops: a :class:`Butterworth2` kept within [0, 1].

    When the response would pass a stop, the position stays at the stop and
    the speed into it is lost (inelastic stop); the motor leaves the stop as
    soon as its response turns back.
    """

    __slots__ = ()

    def step(self, u: float) -> float:
        self.y, self.yd = travel_step(self._p, self.y, self.yd, u)
        return cast(float, self.y)


def travel_step(p: tuple[Any, ...], y: Any, yd: Any, u: Any) -> tuple[Any, Any]:
    """One step of a :class:`TravelMotor` with coefficients ``p``: floats or arrays alike."""
    if isinstance(y, np.ndarray) or isinstance(u, np.ndarray):
        y1, yd1 = butterworth_step(p, y, yd, u)
        hi, lo = y1 > 1.0, y1 < 0.0
        yd1 = np.where(hi, np.where(yd1 < 0.0, yd1, 0.0), np.where(lo, np.where(yd1 > 0.0, yd1, 0.0), yd1))
        return np.where(hi, 1.0, np.where(lo, 0.0, y1)), yd1
    return travel_step_scalar(p, y, yd, u)


def travel_step_scalar(p: tuple[float, ...], y: float, yd: float, u: float) -> tuple[float, float]:
    """:func:`travel_step` on floats (the form the compiled batch kernel compiles)."""
    y1, yd1 = butterworth_step(p, y, yd, u)
    if y1 > 1.0:
        y1, yd1 = 1.0, (yd1 if yd1 < 0.0 else 0.0)
    elif y1 < 0.0:
        y1, yd1 = 0.0, (yd1 if yd1 > 0.0 else 0.0)
    return y1, yd1


def mechanism_impedance(s: Any, d: Any, k_min: float, k_max: float,
                        b_max: float) -> tuple[Any, Any]:
    """The stiffness mechanism: motor positions -> (k in N m/rad, b in N m s/rad).

    :param s: stiffness motor position, fraction of its travel (0 softest, 1 stiffest).
    :param d: damper position, fraction of its travel.
    :param k_min: stiffness at s = 0, N m/rad; ``k_max`` at s = 1.
    :param b_max: damping at d = 1, N m s/rad (0 at d = 0).

    k = (sqrt(k_min) + (sqrt(k_max) - sqrt(k_min)) s)^2 (a lever mechanism:
    the natural frequency is linear in s), b = b_max d. For s, d in [0, 1]:
    k_min <= k <= k_max and 0 <= b <= b_max. See the module docstring.
    """
    r = math.sqrt(k_min) + (math.sqrt(k_max) - math.sqrt(k_min)) * s
    return r * r, b_max * d


def mechanism_setpoints(k_set: Any, b_set: Any, k_min: float, k_max: float,
                        b_max: float) -> tuple[Any, Any]:
    """The inverse of :func:`mechanism_impedance`, clipped to the travel: (k, b) -> (s, d).

    A set point outside [k_min, k_max] or [0, b_max] (or NaN) asks for the
    nearest end of the travel (NaN: the soft end).
    """
    if isinstance(k_set, np.ndarray):  # the same, elementwise (the batch simulator)
        lo = math.sqrt(k_min)
        k = np.where(~(k_set > k_min), k_min, np.where(k_set > k_max, k_max, k_set))
        b = np.where(~(b_set > 0.0), 0.0, np.where(b_set > b_max, b_max, b_set))
        return (np.sqrt(k) - lo) / (math.sqrt(k_max) - lo), b / b_max
    return mechanism_setpoints_scalar(k_set, b_set, k_min, k_max, b_max)


def mechanism_setpoints_scalar(k_set: float, b_set: float, k_min: float, k_max: float,
                               b_max: float) -> tuple[float, float]:
    """:func:`mechanism_setpoints` on floats (the form the compiled batch kernel compiles)."""
    lo = math.sqrt(k_min)
    k = k_min if not k_set > k_min else (k_max if k_set > k_max else k_set)
    b = 0.0 if not b_set > 0.0 else (b_max if b_set > b_max else b_set)
    return (math.sqrt(k) - lo) / (math.sqrt(k_max) - lo), b / b_max


@dataclass(frozen=True)
class ActuatorParams:
    """Parameters of the simulated Dyrac (defaults: the paper's)."""

    inertia: float = 0.0125  #: kg m^2, end effector
    joint_cutoff_hz: float = 20.0
    stiffness_cutoff_hz: float = 10.0
    stiffness_min: float = 10.0  #: N m/rad, the mechanism at its soft end stop (the paper's L)
    stiffness_max: float = 100.0  #: N m/rad, at its stiff end stop (the paper's H)
    damping_max: float = 0.8  #: N m s/rad, the damper at its end stop (H's damping)
    wall_stiffness: float = 10000.0  #: N m/rad
    wall_damping: float = 20.0  #: N m s/rad
    contact_substeps: int = 10
    contact_margin: float = 0.02  #: rad before the wall where sub-stepping starts


class ActuatorModel:
    """The Dyrac actuator and its environment, stepped once per cycle.

    ``step(position_set, k_set, b_set)`` takes the bus's set points; the
    stiffness mechanism (module docstring) turns k and b into motor
    positions and back.
    """

    def __init__(self, params: ActuatorParams, period: float, k0: float, b0: float) -> None:
        if not 0.0 < params.stiffness_min < params.stiffness_max or not params.damping_max > 0.0:
            raise ValueError("the stiffness mechanism needs 0 < stiffness_min < stiffness_max "
                             "and damping_max > 0")
        self.p = params
        self.period = period
        self._range = (params.stiffness_min, params.stiffness_max, params.damping_max)
        n = params.contact_substeps
        s0, d0 = mechanism_setpoints(k0, b0, *self._range)
        self._joint = (Butterworth2(params.joint_cutoff_hz, period),
                       Butterworth2(params.joint_cutoff_hz, period / n))
        #: stiffness motor and damper positions (fractions of their travel)
        self._s = (TravelMotor(params.stiffness_cutoff_hz, period, s0),
                   TravelMotor(params.stiffness_cutoff_hz, period / n, s0))
        self._d = (TravelMotor(params.stiffness_cutoff_hz, period, d0),
                   TravelMotor(params.stiffness_cutoff_hz, period / n, d0))
        self.x = 0.0  #: end-effector position, rad
        self.v = 0.0  #: end-effector velocity, rad/s
        self.wall_enabled = False
        self.wall_position = 0.0
        self.contact = False

    # the fine and coarse filter pairs always hold the same state
    def _sync_filters(self, src: int) -> None:
        dst = 1 - src
        for pair in (self._joint, self._s, self._d):
            pair[dst].y = pair[src].y
            pair[dst].yd = pair[src].yd

    def reset(self, position: float, k: float, b: float) -> None:
        """Put motor and end effector at rest at ``position`` with impedance k, b."""
        s, d = mechanism_setpoints(k, b, *self._range)
        for f in self._joint:
            f.reset(position)
        for f in self._s:
            f.reset(s)
        for f in self._d:
            f.reset(d)
        self.x, self.v = position, 0.0

    @property
    def motor_position(self) -> float:
        return self._joint[0].y

    @property
    def motor_velocity(self) -> float:
        return self._joint[0].yd

    @property
    def stiffness_position(self) -> float:
        """Stiffness motor position, fraction of its travel (0 soft, 1 stiff)."""
        return self._s[0].y

    @property
    def damper_position(self) -> float:
        """Damper position, fraction of its travel."""
        return self._d[0].y

    @property
    def impedance(self) -> tuple[float, float]:
        """The mechanism's actual (k, b), N m/rad and N m s/rad."""
        return mechanism_impedance(self._s[0].y, self._d[0].y, *self._range)

    @property
    def stiffness(self) -> float:
        return self.impedance[0]

    @property
    def damping(self) -> float:
        return self.impedance[1]

    @property
    def spring_torque(self) -> float:
        j = self._joint[0]
        k, b = self.impedance
        return k * (j.y - self.x) + b * (j.yd - self.v)

    def _near_wall(self) -> bool:
        return self.wall_enabled and self.x + abs(self.v) * self.period > (
            self.wall_position - self.p.contact_margin)

    def step(self, position_set: float, k_set: float, b_set: float) -> None:
        """Advance one cycle with the set points held."""
        if self._near_wall():
            idx, n = 1, self.p.contact_substeps
        else:
            idx, n = 0, 1
        joint, sf, df = self._joint[idx], self._s[idx], self._d[idx]
        p = self.p
        k_min, k_max, b_max = self._range
        s_set, d_set = mechanism_setpoints(k_set, b_set, k_min, k_max, b_max)
        (joint.y, joint.yd, sf.y, sf.yd, df.y, df.yd, self.x, self.v, self.contact) = actuator_substeps(
            joint._p, sf._p, df._p, joint.h, n, p.inertia, p.wall_stiffness, p.wall_damping,
            self.wall_enabled, self.wall_position, k_min, k_max, b_max, joint.y, joint.yd,
            sf.y, sf.yd, df.y, df.yd, self.x, self.v, position_set, s_set, d_set)
        self._sync_filters(idx)


def actuator_substeps(jp: tuple[float, ...], sp: tuple[float, ...], dp: tuple[float, ...], h: float,
                      n: int, m: float, kw: float, bw: float, wall_enabled: bool, xw: float,
                      k_min: float, k_max: float, b_max: float,
                      qy: float, qyd: float, sy: float, syd: float, dy: float, dyd: float,
                      x: float, v: float, position_set: float, s_set: float,
                      d_set: float) -> tuple[float, float, float, float, float, float, float, float, bool]:
    """``n`` sub-steps of ``h`` of one actuator: the joint motor (filter ``jp``), the stiffness
    motor and the damper (travel motors ``sp``, ``dp`` toward ``s_set``, ``d_set``, their
    positions mapped by :func:`mechanism_impedance`), the end effector of inertia ``m`` and
    the wall ``kw``, ``bw`` at ``xw``.

    Returns the new (qy, qyd, sy, syd, dy, dyd, x, v) and whether the tool touched the wall.
    :class:`ActuatorModel` and, for its lanes near the wall, :class:`ActuatorBatch` step with it.
    """
    contact = False
    for _ in range(n):
        k, b = mechanism_impedance(sy, dy, k_min, k_max, b_max)
        f0 = k * qy + b * qyd
        qy, qyd = butterworth_step(jp, qy, qyd, position_set)
        f1 = k * qy + b * qyd
        sy, syd = travel_step(sp, sy, syd, s_set)
        dy, dyd = travel_step(dp, dy, dyd, d_set)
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
    return qy, qyd, sy, syd, dy, dyd, x, v, contact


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

    One element per lane (an independent trial). The filters, the travel
    motors, the stiffness mechanism, the trapezoidal rule and the wall are the
    same functions as the single model's (:func:`butterworth_step`,
    :func:`travel_step`, :func:`mechanism_impedance`,
    :func:`mechanism_setpoints`, :func:`trapezoid_step`); where the
    single model branches (near the wall or not, in contact or not, contact
    beginning inside a sub-step) the batch computes the branches and selects
    per lane, so every lane's arithmetic is the single model's, operation for
    operation. The stiffness motor's cut-off may differ per lane
    (:meth:`reset`), as in a sweep over its bandwidth.
    """

    #: up to this many lanes at the wall step one by one through :func:`actuator_substeps`
    SCALAR_NEAR = 8

    def __init__(self, params: ActuatorParams, period: float, n: int) -> None:
        if not 0.0 < params.stiffness_min < params.stiffness_max or not params.damping_max > 0.0:
            raise ValueError("the stiffness mechanism needs 0 < stiffness_min < stiffness_max "
                             "and damping_max > 0")
        self.p = params
        self.period = period
        self.n = n
        self._range = (params.stiffness_min, params.stiffness_max, params.damping_max)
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
        self.sy, self.syd = z.copy(), z.copy()  #: stiffness motor position (of its travel), rate
        self.dy, self.dyd = z.copy(), z.copy()  #: damper position, rate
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
        s0, d0 = mechanism_setpoints(k, b, *self._range)
        self.sy[lane], self.syd[lane] = s0, 0.0
        self.dy[lane], self.dyd[lane] = d0, 0.0
        self.x[lane], self.v[lane] = position, 0.0
        self.wall_enabled[lane] = False
        self.wall_position[lane] = 0.0
        self.contact[lane] = False

    @property
    def impedance(self) -> tuple[np.ndarray, np.ndarray]:
        """The mechanisms' actual (k, b)."""
        return mechanism_impedance(self.sy, self.dy, *self._range)

    @property
    def spring_torque(self) -> np.ndarray:
        k, b = self.impedance
        torque: np.ndarray = k * (self.qy - self.x) + b * (self.qyd - self.v)
        return torque

    def step(self, position_set: np.ndarray, k_set: np.ndarray, b_set: np.ndarray) -> None:
        """Advance every lane one cycle with its set points held."""
        k_set, b_set = mechanism_setpoints(k_set, b_set, *self._range)  # s and d set points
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
        arrays = (self.qy, self.qyd, self.sy, self.syd, self.dy, self.dyd, self.x, self.v)
        for i in close.tolist():
            kp = self._kc_lane[i][1]
            qy, qyd, sy, syd, dy, dyd, x, v = (float(a[i]) for a in arrays)
            out = actuator_substeps(jp, kp, kp, h, sub, m, kw, bw, True, float(self.wall_position[i]),
                                    *self._range, qy, qyd, sy, syd, dy, dyd, x, v, float(position_set[i]),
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
                picked: np.ndarray = a[sel]
                return picked
        m, kw, bw = self.p.inertia, self.p.wall_stiffness, self.p.wall_damping
        h = self._h[which]
        jp = self._jc[which]
        kc = self._kc[which]
        kp = tuple(g(kc[i]) for i in range(6))
        k_min, k_max, b_max = self._range
        qy, qyd, sy, syd, dy, dyd = (g(a) for a in (self.qy, self.qyd, self.sy, self.syd,
                                                      self.dy, self.dyd))
        x, v = g(self.x), g(self.v)
        we, xw = g(self.wall_enabled), g(self.wall_position)
        qs, ks, bs = g(qs), g(ks), g(bs)
        contact = np.zeros(len(x), dtype=bool)
        any_wall = bool(we.any())
        for _ in range(n):
            k, b = mechanism_impedance(sy, dy, k_min, k_max, b_max)
            f0 = k * qy + b * qyd
            qy, qyd = butterworth_step(jp, qy, qyd, qs)
            f1 = k * qy + b * qyd
            sy, syd = travel_step(kp, sy, syd, ks)
            dy, dyd = travel_step(kp, dy, dyd, bs)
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
            self.qy, self.qyd, self.sy, self.syd, self.dy, self.dyd = qy, qyd, sy, syd, dy, dyd
            self.x, self.v, self.contact = x, v, contact
        else:
            for name, val in (("qy", qy), ("qyd", qyd), ("sy", sy), ("syd", syd), ("dy", dy),
                              ("dyd", dyd), ("x", x), ("v", v), ("contact", contact)):
                getattr(self, name)[sel] = val
