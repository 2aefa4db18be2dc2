"""The impedance law C_Zs: the tool's stiffness and damping, as pluggable law objects.

Modes (the paper's table of gains):

* ``H``: k = 100 N m/rad, b = 0.8 N m s/rad, the highest stable setting;
* ``L``: k = 10 N m/rad, b = 0.01 N m s/rad, resonance at 4.5 Hz;
* ``A``: self-adapting, "slow-stiff / fast-soft", from the handle speed, with
  the law named by ``impedance.law``:

  ``exponential`` (the paper's)::

      k(v) = min(k_max, (k_max - k_min) exp(-a (v - v_min)/(v_max - v_min)) + k_min)
      D(v) = (D_max - D_min) exp(-a (v - v_min)/(v_max - v_min)) + D_min
      b(v) = min(2 D(v) sqrt(k(v) m), b_max)

  with k_max = 100, k_min = 10, D_max = 0.7, D_min = 0.01, a = 6,
  m = 0.0125 kg m^2, v_min = 1 rad/s, v_max = 6 rad/s, b_max = 0.8.

  ``peak_hold``: the same shape of a *held* speed s instead of the speed
  itself. s follows the speed up at once and falls back exponentially with
  the time constant ``hold_decay`` (s)::

      s_k = max(|v_k|, s_{k-1} exp(-dt / hold_decay))

  so the tool softens as soon as the handle speeds up and stiffens slowly
  after it slowed down: at a strike's reversal, where the speed passes
  through zero, the tool stays soft and the spring can store the
  backswing's energy. ``hold_decay`` -> 0 gives the paper's law back.

The paper writes the law in the handle velocity v_m. A hammer strike goes
backwards, then forwards; the law must soften the tool in both directions,
so ``v`` here is the speed |v_m| (of the filtered handle velocity, see
:mod:`dyrac.loop.controller`).

The interface (:class:`Law`). A law is an object with a ``mode`` (the
study's condition letter), a ``name``, ``start(velocity)`` (its state at
the first cycle) and ``update(state, velocity, dt) -> (state, k, b)``, one
call per cycle. ``law(velocity)`` evaluates it without memory (its answer
at the first cycle). Every law computes with the operations of
:func:`ops_for`: on Python floats it uses :mod:`math`, on numpy arrays the
numpy ufuncs, with the same formula, so the bus path and the batch
simulator (:mod:`dyrac.harness.batch`) run one implementation. Laws are
built by name with :func:`make_law` (``impedance.mode`` and
``impedance.law`` in the configuration); ``LAWS`` lists the names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

#: the impedance modes, in the one place that lists them (the CLI, configuration and telemetry read it)
MODE_TEXT = {"H": "H (high impedance)", "L": "L (low impedance)", "A": "A (self-adapting impedance)"}
MODES = tuple(MODE_TEXT)
#: the laws mode A can use (``impedance.law``)
ADAPTIVE_LAWS = ("exponential", "peak_hold")
#: every law by name: ``fixed`` is H and L
LAWS = ("fixed",) + ADAPTIVE_LAWS

_SCALAR = SimpleNamespace(exp=math.exp, sqrt=math.sqrt, abs=abs, minimum=min, maximum=max,
                          full=lambda like, value: value)
def _exp_each(x: np.ndarray) -> np.ndarray:
    """exp of every element by the C library, as :func:`math.exp` and compiled code compute it.

    ``np.exp`` has vector implementations of its own (AVX-512 and others, chosen by the CPU)
    that differ from the C library's in the last bit on some arguments: the numpy batch engine
    would then leave the bus path and the compiled engine on one machine and not on another.
    """
    return np.asarray(_EXP_EACH(x), dtype=np.float64)


_EXP_EACH = np.frompyfunc(math.exp, 1, 1)
_ARRAY = SimpleNamespace(exp=_exp_each, sqrt=np.sqrt, abs=np.abs, minimum=np.minimum, maximum=np.maximum,
                         full=lambda like, value: np.full(np.shape(like), value))


def ops_for(x: Any) -> SimpleNamespace:
    """The operations a formula uses on ``x``: math for a float, numpy for an array."""
    return _ARRAY if isinstance(x, np.ndarray) else _SCALAR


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
    hold_decay: float = 0.3  #: s, time constant of ``peak_hold``'s held speed


class Law:
    """An impedance law: ``update(state, velocity, dt) -> (state, k, b)`` once per cycle."""

    name = "law"
    mode = "A"

    def start(self, velocity: Any) -> Any:
        """The law's state before the first cycle (stateless laws: 0.0)."""
        return 0.0

    def update(self, state: Any, velocity: Any, dt: float) -> tuple[Any, Any, Any]:
        raise NotImplementedError

    def __call__(self, velocity: Any) -> tuple[Any, Any]:
        _, k, b = self.update(self.start(velocity), velocity, 0.0)
        return k, b

    def describe(self) -> dict[str, Any]:
        """Name and parameters (what a sweep's table records)."""
        return {"law": self.name, "mode": self.mode}


class FixedLaw(Law):
    """Constant k and b (modes H and L)."""

    name = "fixed"

    def __init__(self, mode: str, k: float, b: float) -> None:
        self.mode, self.k, self.b = mode, k, b

    def update(self, state: Any, velocity: Any, dt: float) -> tuple[Any, Any, Any]:
        o = ops_for(velocity)
        return state, o.full(velocity, self.k), o.full(velocity, self.b)

    def describe(self) -> dict[str, Any]:
        return {"law": self.name, "mode": self.mode, "k": self.k, "b": self.b}


class ExponentialLaw(Law):
    """The paper's law of the speed |v| (mode A)."""

    name = "exponential"

    def __init__(self, params: ImpedanceParams = ImpedanceParams()) -> None:
        if params.v_max <= params.v_min:
            raise ValueError("impedance: v_max must be greater than v_min")
        self.p = params
        self._rate = params.a / (params.v_max - params.v_min)

    def shape(self, speed: Any) -> tuple[Any, Any]:
        """k and b at speed ``speed`` >= 0 (rad/s), float or array."""
        p, o = self.p, ops_for(speed)
        return exponential_shape(o.exp, o.sqrt, o.minimum, speed, p.k_min, p.k_max, p.d_min, p.d_max,
                                 self._rate, p.v_min, p.inertia, p.b_max)

    def adaptive(self, speed: float) -> tuple[float, float]:
        """The law at handle speed ``speed`` >= 0 (rad/s)."""
        return self.shape(speed)

    def update(self, state: Any, velocity: Any, dt: float) -> tuple[Any, Any, Any]:
        k, b = self.shape(ops_for(velocity).abs(velocity))
        return state, k, b

    def describe(self) -> dict[str, Any]:
        p = self.p
        return {"law": self.name, "mode": self.mode, "a": p.a, "v_min": p.v_min, "v_max": p.v_max,
                "k_min": p.k_min, "k_max": p.k_max, "d_min": p.d_min, "d_max": p.d_max}


class PeakHoldLaw(ExponentialLaw):
    """The paper's shape of a held speed: soft at once, stiff again after ``hold_decay``."""

    name = "peak_hold"

    def __init__(self, params: ImpedanceParams = ImpedanceParams()) -> None:
        super().__init__(params)
        if not params.hold_decay > 0:
            raise ValueError("impedance: hold_decay must be > 0")
        self._dt_f = (0.0, 1.0)  # (dt, exp(-dt/decay)) of the last call: dt is constant in a run

    def start(self, velocity: Any) -> Any:
        return ops_for(velocity).abs(velocity)

    def update(self, state: Any, velocity: Any, dt: float) -> tuple[Any, Any, Any]:
        last_dt, f = self._dt_f
        if dt != last_dt:
            f = math.exp(-dt / self.p.hold_decay)
            self._dt_f = (dt, f)
        o = ops_for(velocity)
        held = peak_hold_speed(o.maximum, o.abs, state, velocity, f)
        k, b = self.shape(held)
        return held, k, b

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "hold_decay": self.p.hold_decay}


# -- the formulas, written once ------------------------------------------------------------
# The operations come in as arguments (``ops_for``'s math or numpy, or the compiled batch
# kernel's own, :mod:`dyrac.experiment.simulation.kernel`), so one text of each formula serves
# every path.

def exponential_shape(exp: Any, sqrt: Any, minimum: Any, speed: Any, k_min: float, k_max: float,
                      d_min: float, d_max: float, rate: float, v_min: float, inertia: float,
                      b_max: float) -> tuple[Any, Any]:
    """The paper's law at speed ``speed``: (k, b); ``rate`` = a / (v_max - v_min)."""
    e = exp(-rate * (speed - v_min))
    k = minimum(k_max, (k_max - k_min) * e + k_min)
    d = (d_max - d_min) * e + d_min
    b = minimum(2.0 * d * sqrt(k * inertia), b_max)
    return k, b


def peak_hold_speed(maximum: Any, absolute: Any, held: Any, velocity: Any, decay: float) -> Any:
    """``peak_hold``'s held speed after one cycle: max(|v|, held * exp(-dt / hold_decay))."""
    return maximum(absolute(velocity), held * decay)


def make_law(mode: str, params: ImpedanceParams = ImpedanceParams(),
             law: str = "exponential") -> Law:
    """The law of ``mode`` (H, L, A); mode A uses the adaptive law named ``law``."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (choose from {', '.join(MODES)})")
    if mode == "H":
        return FixedLaw("H", params.k_high, params.b_high)
    if mode == "L":
        return FixedLaw("L", params.k_low, params.b_low)
    if law == "exponential":
        return ExponentialLaw(params)
    if law == "peak_hold":
        return PeakHoldLaw(params)
    raise ValueError(f"unknown impedance law {law!r} (choose from {', '.join(ADAPTIVE_LAWS)})")


def ImpedanceLaw(mode: str, params: ImpedanceParams = ImpedanceParams(),  # noqa: N802
                 law: str = "exponential") -> Law:
    """The law of ``mode`` (kept name; see :func:`make_law`)."""
    return make_law(mode, params, law)
