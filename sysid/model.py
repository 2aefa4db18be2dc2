"""The analytic closed loop: what the operator should feel in modes H and L.

Linear model of the bench with a fixed impedance (k, b), the handle
position x_h as input (the identification moves the handle with a stiff
arm, a position source), evaluated at s = j w. Every signal is sampled once
per cycle (period T); delays count from the sample of x_h::

    joint motor      q    = G_j(s) e^{-1.5 s T} c1 x_h      command of cycle n, held
                                                           (ZOH) over cycle n+1
    end effector     x    = P(s) q,   P = (k + b s) / (m s^2 + b s + k)
    elastic torque   f_e  = (k + b s)(q - x) = (k + b s) m s^2 / (m s^2 + b s + k) q
    motor velocity   v_s  = F(z) (1 - z^-1)/T q             backward difference
    handle velocity  v_h  = F(z) s x_h                      from the handle frame
    torque command   tau  = cm_kp (v_s - v_h) + cm_ki (q - x_h) - c2 f_e
    torque reported  tau_h = z^-2 tau                      applied over the next cycle,
                                                           reported on the SYNC after

with z = e^{sT}, G_j the joint motor's 2nd-order Butterworth (cut-off
``joint_cutoff_hz``) and F the controller's first-order velocity low-pass
(``velocity_cutoff_hz``; F = 1 with the filter off).

The two responses identified:

* perceived impedance Z = -tau_h / x_h (N m/rad): the torque the handle
  device puts against the hand per radian of handle motion. At low
  frequency it is the tool's inertia (m w^2, rising 40 dB/decade); then
  comes the tool's resonance; above it the spring (k) and the PD coupling
  C_m remain, the latter growing as the joint motor lags the handle
  (cm_kp w |G_j e^{-1.5 s T} - 1|: about 150 N m/rad at 30 Hz);
* tool motion over handle motion T_x = x / x_h = P(s) G_j(s) e^{-1.5 s T} c1.

The resonance of the undamped tool is sqrt(k/m) / (2 pi): 4.50 Hz for L,
14.2 Hz for H. With L's damping ratio of 0.014 the peak of |Z| sits on it;
H's damping ratio of 0.36 moves the peak of |Z| up (the m s^2 factor in
front of the resonance keeps rising) and the peak of |T_x| down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LoopModel:
    """Parameters of the linear closed loop (SI units)."""

    k: float  #: N m/rad, tool stiffness
    b: float  #: N m s/rad, tool damping
    inertia: float = 0.0125  #: kg m^2, end effector m
    joint_cutoff_hz: float = 20.0
    cm_kp: float = 0.8
    cm_ki: float = 10.0
    c1: float = 1.0
    c2: float = 1.0
    velocity_cutoff_hz: float | None = 30.0  #: None: no velocity filter
    period: float = 0.001  #: s

    @classmethod
    def from_config(cls, cfg: dict, mode: str, period: float) -> "LoopModel":
        imp, ctl, act = cfg["impedance"], cfg["controller"], cfg["actuator"]
        if mode == "H":
            k, b = imp["k_high"], imp["b_high"]
        elif mode == "L":
            k, b = imp["k_low"], imp["b_low"]
        else:
            raise ValueError(f"mode {mode} has no linear model (only H and L do)")
        return cls(k=k, b=b, inertia=act["inertia"], joint_cutoff_hz=act["joint_cutoff_hz"],
                   cm_kp=ctl["cm_kp"], cm_ki=ctl["cm_ki"], c1=ctl["c1"], c2=ctl["c2"],
                   velocity_cutoff_hz=(ctl["velocity_cutoff_hz"]
                                       if ctl["velocity_filter"] == "lowpass" else None),
                   period=period)

    @property
    def natural_hz(self) -> float:
        """sqrt(k/m) / (2 pi): the undamped tool's resonance."""
        return math.sqrt(self.k / self.inertia) / (2.0 * math.pi)

    def _parts(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = 2j * np.pi * np.asarray(f, dtype=float)
        T = self.period
        z = np.exp(s * T)
        wj = 2.0 * np.pi * self.joint_cutoff_hz
        g_joint = wj * wj / (s * s + math.sqrt(2.0) * wj * s + wj * wj)
        q = g_joint * np.exp(-1.5 * s * T) * self.c1  # per unit x_h
        m, k, b = self.inertia, self.k, self.b
        den = m * s * s + b * s + k
        p = (k + b * s) / den
        f_e = (k + b * s) * m * s * s / den * q
        if self.velocity_cutoff_hz is None:
            filt = np.ones_like(z)
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff_hz * T)
            filt = alpha / (1.0 - (1.0 - alpha) / z)
        v_s = filt * (1.0 - 1.0 / z) / T * q
        v_h = filt * s
        tau = self.cm_kp * (v_s - v_h) + self.cm_ki * (q - 1.0) - self.c2 * f_e
        return tau / (z * z), p * q, q

    def impedance(self, f: np.ndarray) -> np.ndarray:
        """Perceived impedance -tau_h / x_h at frequencies ``f`` (Hz), N m/rad, complex."""
        return -self._parts(f)[0]

    def tool_over_handle(self, f: np.ndarray) -> np.ndarray:
        """Tool position over handle position at ``f`` (Hz), complex."""
        return self._parts(f)[1]
