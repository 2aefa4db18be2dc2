"""The impedance law C_Zs: the tool's stiffness and damping per mode.

Modes (the paper's table of gains):

* ``H``: k = 100 N m/rad, b = 0.8 N m s/rad, the highest stable setting;
* ``L``: k = 10 N m/rad, b = 0.01 N m s/rad, resonance at 4.5 Hz;
* ``A``: self-adapting, "slow-stiff / fast-soft", from the handle speed::

      k(v) = min(k_max, (k_max - k_min) exp(-a (v - v_min)/(v_max - v_min)) + k_min)
      D(v) = (D_max - D_min) exp(-a (v - v_min)/(v_max - v_min)) + D_min
      b(v) = min(2 D(v) sqrt(k(v) m), b_max)

  with k_max = 100, k_min = 10, D_max = 0.7, D_min = 0.01, a = 6,
  m = 0.0125 kg m^2, v_min = 1 rad/s, v_max = 6 rad/s, b_max = 0.8.

The paper writes the law in the handle velocity v_m. A hammer strike goes
backwards, then forwards; the law must soften the tool in both directions,
so ``v`` here is the speed |v_m| (of the filtered handle velocity, see
:mod:`dyrac.loop.controller`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the impedance modes, in the one place that lists them (the CLI, configuration and telemetry read it)
MODE_TEXT = {"H": "H (high impedance)", "L": "L (low impedance)", "A": "A (self-adapting impedance)"}
MODES = tuple(MODE_TEXT)


@dataclass(frozen=True)
class ImpedanceParams:
    k_high: float = 100.0  #: N m/rad, mode H
    b_high: float = 0.8  #: N m s/rad, mode H
    k_low: float = 10.0  #: N m/rad, mode L
    b_low: float = 0.01  #: N m s/rad, mode L
    k_max: float = 100.0  #: N m/rad
    k_min: float = 10.0  #: N m/rad
    d_max: float = 0.7  #: damping ratio at low speed
    d_min: float = 0.01  #: damping ratio at high speed
    a: float = 6.0  #: exponential rate
    inertia: float = 0.0125  #: kg m^2, end-effector inertia m
    v_min: float = 1.0  #: rad/s, upper speed of a precision task
    v_max: float = 6.0  #: rad/s, lower speed of a dynamic task
    b_max: float = 0.8  #: N m s/rad


class ImpedanceLaw:
    """k and b set points for a mode; ``__call__(speed)`` returns (k, b)."""

    def __init__(self, mode: str, params: ImpedanceParams = ImpedanceParams()) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r} (choose from {', '.join(MODES)})")
        if params.v_max <= params.v_min:
            raise ValueError("impedance: v_max must be greater than v_min")
        self.mode = mode
        self.p = params
        self._rate = params.a / (params.v_max - params.v_min)
        self._fixed = {"H": (params.k_high, params.b_high), "L": (params.k_low, params.b_low)}.get(mode)

    def adaptive(self, speed: float) -> tuple[float, float]:
        """Mode A's law at handle speed ``speed`` >= 0 (rad/s)."""
        p = self.p
        e = math.exp(-self._rate * (speed - p.v_min))
        k = min(p.k_max, (p.k_max - p.k_min) * e + p.k_min)
        d = (p.d_max - p.d_min) * e + p.d_min
        b = min(2.0 * d * math.sqrt(k * p.inertia), p.b_max)
        return k, b

    def __call__(self, speed: float) -> tuple[float, float]:
        fixed = self._fixed
        if fixed is not None:
            return fixed
        return self.adaptive(abs(speed))
