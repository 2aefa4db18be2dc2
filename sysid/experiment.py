"""Identification runs: a handle chirp through the closed loop, on the bus, in lockstep.

The simulated operator moves the handle with a stiff arm (a position
source) along an exponential chirp (:func:`dyrac.sim_ecu.operators.chirp`); the
loop, the simulated handle and the simulated Dyrac exchange every frame on
the in-process CAN bus as in any run. From the trace:

* x_h = ``handle_pos`` and tau_h = ``handle_torque`` (HANDLE_STATE: what the
  device reports having applied), giving the perceived impedance
  Z = -tau_h / x_h;
* x = ``tool_pos`` (JOINT_STATE), giving T_x = x / x_h.

The record analysed runs from the start of the sweep to the end of the
run: the sweep, then ``tail`` seconds of ring-down so that L's lightly damped
resonance (decay time 1 / (zeta w) = 2.5 s) is in the record too.

Why a slow sweep and a small amplitude for L: at 4.5 Hz with b = 0.01 the
tool swings about 35 times the handle amplitude (quality factor 1/(2 zeta)),
and the handle's torque limit (10 N m) or the frame's velocity range
(32 rad/s) would clip a larger motion, a non-linearity that bends the
estimate. The result reports the largest torque seen and whether it clipped.

Mode A is not linear: the stiffness follows the handle speed, so at a
given frequency the tool is the softer the larger the amplitude. Its
resonance depends on the excitation amplitude (see ``amplitude_study``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from dyrac.harness.rig import SimRig
from dyrac.harness.config import load_config
from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import Trace
from dyrac.sim_ecu.operators import chirp

from .estimate import FrequencyResponse, frf, peak
from .model import LoopModel


class _Progress(LoopListener):
    """Tells ``progress(bench time)`` every half second of bench time."""

    def __init__(self, progress: Callable[[float], None], period: float) -> None:
        self.progress, self.period = progress, period
        self.every = max(1, round(0.5 / period))
        self.count = 0

    def on_cycle(self, row: Any) -> None:
        self.count += 1
        if self.count % self.every == 0:
            self.progress(self.count * self.period)


class SysidError(RuntimeError):
    """An identification run could not be done (one-line message)."""


@dataclass(frozen=True)
class Excitation:
    """The handle chirp (exponential in frequency) and how it is analysed."""

    amplitude: float  #: rad
    f0: float = 1.0  #: Hz, sweep start
    f1: float = 30.0  #: Hz, sweep end
    sweep_time: float = 30.0  #: s
    start: float = 0.5  #: s of bench time before the sweep (loop start-up)
    tail: float = 10.0  #: s of ring-down recorded after the sweep
    resolution: float = 0.05  #: Hz, frequency bin of the estimate (Welch segment 1/resolution s)

    def check(self) -> None:
        if not 0 < self.f0 < self.f1:
            raise SysidError(f"the sweep needs 0 < f0 < f1 (got {self.f0:g}, {self.f1:g} Hz)")
        if not self.amplitude > 0 or not self.sweep_time > 0 or self.tail < 0 or self.start < 0.2:
            raise SysidError("amplitude and sweep time must be positive, tail >= 0, start >= 0.2 s")
        if not self.resolution > 0:
            raise SysidError("the resolution must be positive")

    @property
    def duration(self) -> float:
        return self.start + self.sweep_time + self.tail


#: default chirp amplitude per mode, rad: L's is small enough that its resonance does
#: not clip (see the module docstring); A's is a precision-like motion whose speed crosses
#: the law's v_min..v_max range within the sweep.
DEFAULT_AMPLITUDE = {"H": 0.02, "L": 0.005, "A": 0.05}


@dataclass
class SysidResult:
    mode: str
    excitation: Excitation
    impedance: FrequencyResponse  #: measured -tau_h / x_h, N m/rad
    tool: FrequencyResponse  #: measured x / x_h
    resonance_hz: float  #: peak of the measured |Z|
    tool_resonance_hz: float  #: peak of the measured |T_x|
    max_torque: float  #: N m, largest |tau_h|
    clipped: bool  #: the torque or a frame range saturated
    cycles: int
    model: LoopModel | None = None
    analytic_f: np.ndarray | None = None
    analytic_impedance: np.ndarray | None = None
    analytic_tool: np.ndarray | None = None
    analytic_resonance_hz: float | None = None
    analytic_tool_resonance_hz: float | None = None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "resonance_hz": round(self.resonance_hz, 4),
            "tool_resonance_hz": round(self.tool_resonance_hz, 4),
            "amplitude_rad": self.excitation.amplitude,
            "sweep_hz": [self.excitation.f0, self.excitation.f1],
            "sweep_time_s": self.excitation.sweep_time,
            "resolution_hz": self.excitation.resolution,
            "max_handle_torque_nm": round(self.max_torque, 4),
            "clipped": self.clipped,
            "cycles": self.cycles,
        }
        a_res, a_tool = self.analytic_resonance_hz, self.analytic_tool_resonance_hz
        if self.model is not None and a_res is not None and a_tool is not None:  # set together
            out["analytic_resonance_hz"] = round(a_res, 4)
            out["analytic_tool_resonance_hz"] = round(a_tool, 4)
            out["natural_hz"] = round(self.model.natural_hz, 4)
            out["error_pct"] = round(100.0 * (self.resonance_hz / a_res - 1.0), 3)
        return out


def identify(mode: str, excitation: Excitation | None = None, cfg: dict[str, Any] | None = None,
             interface: str = "inproc", progress: Callable[[float], None] | None = None) -> SysidResult:
    """Run the chirp in ``mode`` and estimate Z and T_x (and the model's, for H and L).

    :param progress: called with the bench seconds done, every 0.5 s of bench time.
    """
    ex = excitation or Excitation(amplitude=DEFAULT_AMPLITUDE[mode])
    ex.check()
    over = {"operator.profile": "chirp", "impedance.mode": mode, "bus.interface": interface,
            "environment.wall_enabled": False}
    cfg = load_config(overrides=over) if cfg is None else _with(cfg, over)
    arm = cfg["operator"]["chirp"]
    op = chirp(start=ex.start, amplitude=ex.amplitude, f0=ex.f0, f1=ex.f1, sweep_time=ex.sweep_time,
               arm_stiffness=arm["arm_stiffness"], arm_damping=arm["arm_damping"])
    trace = Trace()
    with SimRig(cfg, operator=op) as rig:
        listeners = [_Progress(progress, rig.master.period)] if progress is not None else []
        result = rig.run(cfg, ex.duration, mode=mode, trace=trace, listeners=listeners)
        period = rig.master.period
        protocol = rig.protocol
    if result.stop_reason:
        raise SysidError(f"mode {mode}: the run stopped: {result.stop_reason}")
    d = trace.as_dict()
    sel = d["t"] >= ex.start
    x_h, tau_h, x = d["handle_pos"][sel], d["handle_torque"][sel], d["tool_pos"][sel]
    fs = 1.0 / period
    z = frf(x_h, -tau_h, fs, ex.resolution)
    tx = frf(x_h, x, fs, ex.resolution)
    band = (ex.f0, ex.f1)
    # the device's own saturation, and the loop's command limit where the configuration has one
    limit = min(cfg["handle"]["torque_limit"], cfg["limits"].get("handle_torque", float("inf")))
    vel_max = protocol.JOINT_STATE.signals[protocol.JOINT_STATE.signal_names.index("ToolVel")].maximum
    max_torque = float(np.max(np.abs(tau_h)))
    clipped = bool(max_torque >= 0.999 * limit or np.max(np.abs(d["tool_vel"])) >= 0.999 * vel_max)
    res = SysidResult(mode=mode, excitation=ex, impedance=z, tool=tx,
                      resonance_hz=peak(z.f, z.magnitude, band),
                      tool_resonance_hz=peak(tx.f, tx.magnitude, band),
                      max_torque=max_torque, clipped=clipped, cycles=result.cycles)
    if mode in ("H", "L"):
        model = LoopModel.from_config(cfg, mode, period)
        fa = np.geomspace(ex.f0, ex.f1, 4000)
        res.model = model
        res.analytic_f = fa
        res.analytic_impedance = model.impedance(fa)
        res.analytic_tool = model.tool_over_handle(fa)
        res.analytic_resonance_hz = peak(fa, np.abs(res.analytic_impedance), band)
        res.analytic_tool_resonance_hz = peak(fa, np.abs(res.analytic_tool), band)
    return res


def _with(cfg: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    import copy

    out = copy.deepcopy(cfg)
    for dotted, value in over.items():
        *tables, key = dotted.split(".")
        node = out
        for t in tables:
            node = node[t]
        node[key] = value
    return out


def amplitude_study(amplitudes: list[float], excitation: Excitation | None = None,
                    mode: str = "A") -> list[tuple[float, float]]:
    """(amplitude, resonance_hz) of ``mode`` for each chirp amplitude (mode A's non-linearity)."""
    base = excitation or Excitation(amplitude=DEFAULT_AMPLITUDE[mode])
    return [(a, identify(mode, replace(base, amplitude=a)).resonance_hz) for a in amplitudes]
