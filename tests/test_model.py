"""The Dyrac model: free response, Butterworth filters, wall contact."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import find_peaks

from dyrac.sim_ecu.model import ActuatorModel, ActuatorParams, Butterworth2

M = 0.0125
DT = 0.001


def free_response(k: float, b: float, x0: float = 0.05, seconds: float = 4.0) -> np.ndarray:
    """End effector released at x0 with the motor held at 0."""
    model = ActuatorModel(ActuatorParams(), DT, k, b)
    model.reset(0.0, k, b)
    model.x = x0
    xs = []
    for _ in range(int(seconds / DT)):
        model.step(0.0, k, b)
        xs.append(model.x)
    return np.array(xs)


def identify(x: np.ndarray) -> tuple[float, float]:
    """Natural frequency (Hz) and damping ratio from peaks of a decaying oscillation."""
    peaks, _ = find_peaks(x)
    peaks = peaks[x[peaks] > 1e-7 * x.max()][:8]
    assert len(peaks) >= 3
    # sub-sample peak times by parabolic interpolation
    times = []
    for p in peaks:
        y0, y1, y2 = x[p - 1], x[p], x[p + 1]
        times.append((p + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2) + 1) * DT)
    td = float(np.mean(np.diff(times)))
    delta = float(np.mean(np.log(x[peaks[:-1]] / x[peaks[1:]])))
    zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
    wd = 2 * math.pi / td
    return wd / math.sqrt(1 - zeta**2) / (2 * math.pi), zeta


@pytest.mark.parametrize("k,b", [(10.0, 0.01), (100.0, 0.8)], ids=["L", "H"])
def test_free_response_frequency_and_damping(k, b):
    fn, zeta = identify(free_response(k, b))
    assert fn == pytest.approx(math.sqrt(k / M) / (2 * math.pi), rel=0.01)
    assert zeta == pytest.approx(b / (2 * math.sqrt(k * M)), rel=0.01)


def test_analytic_resonances_of_the_brief():
    assert math.sqrt(10 / M) / (2 * math.pi) == pytest.approx(4.50, abs=0.005)
    assert math.sqrt(100 / M) / (2 * math.pi) == pytest.approx(14.2, abs=0.05)


@pytest.mark.parametrize("cutoff", [20.0, 10.0])
def test_butterworth_dc_gain_and_cutoff(cutoff):
    f = Butterworth2(cutoff, DT)
    for _ in range(2000):
        f.step(1.0)
    assert f.y == pytest.approx(1.0, abs=1e-9)
    # amplitude of the steady response to a sine at the cut-off: 1/sqrt(2) (-3 dB)
    f = Butterworth2(cutoff, DT / 10)
    w = 2 * math.pi * cutoff
    n = int(20 / cutoff / (DT / 10))
    ys = [f.step(math.sin(w * i * DT / 10)) for i in range(n)]
    amp = max(abs(y) for y in ys[n // 2:])
    assert amp == pytest.approx(1 / math.sqrt(2), rel=0.01)


def wall_reference(x0: float, v0: float, k: float, b: float, q: float, xw: float,
                   kw: float = 1e4, bw: float = 20.0, seconds: float = 0.1) -> np.ndarray:
    def f(t, s):
        x, v = s
        tau = k * (q - x) - b * v
        if x > xw and kw * (x - xw) + bw * v > 0:
            tau -= kw * (x - xw) + bw * v
        return [v, tau / M]

    t = np.arange(1, int(seconds / DT) + 1) * DT
    sol = solve_ivp(f, (0, seconds), [x0, v0], t_eval=t, method="DOP853", rtol=1e-10,
                    atol=1e-12, max_step=1e-5)
    return sol.y[0]


@pytest.mark.parametrize("k,b", [(10.0, 0.01), (100.0, 0.8)], ids=["L", "H"])
@pytest.mark.slow
def test_wall_contact_is_stable_and_accurate(k, b):
    # tool flying at 10 rad/s into the wall 5 mrad ahead, motor held beyond the wall
    xw, q, v0 = 0.3, 0.35, 10.0
    model = ActuatorModel(ActuatorParams(), DT, k, b)
    model.reset(q, k, b)
    model.x, model.v = xw - 0.005, v0
    model.wall_enabled, model.wall_position = True, xw
    xs = []
    contact = False
    for _ in range(100):
        model.step(q, k, b)
        xs.append(model.x)
        contact |= model.contact
    xs = np.array(xs)
    ref = wall_reference(xw - 0.005, v0, k, b, q, xw)
    assert contact
    assert np.all(np.isfinite(xs))
    # penetration stays small and the tool comes to rest against the wall at q's pull
    assert xs.max() - xw < 0.02
    rest = xw + k * (q - xw) / (k + 1e4)
    assert xs[-1] == pytest.approx(rest, abs=2e-4)
    # and the trajectory matches a tightly integrated reference
    assert np.max(np.abs(xs - ref)) < 0.02 * (xs.max() - xs.min() + 1e-9) + 2e-4


@pytest.mark.slow
def test_wall_contact_coarse_step_would_be_worse():
    """Sub-stepping matters: one trapezoid step per ms in contact is visibly off."""
    xw, q, v0, k, b = 0.3, 0.35, 10.0, 100.0, 0.8
    ref = wall_reference(xw - 0.005, v0, k, b, q, xw)
    errs = {}
    for n in (1, 10):
        model = ActuatorModel(ActuatorParams(contact_substeps=n), DT, k, b)
        model.reset(q, k, b)
        model.x, model.v = xw - 0.005, v0
        model.wall_enabled, model.wall_position = True, xw
        xs = []
        for _ in range(100):
            model.step(q, k, b)
            xs.append(model.x)
        errs[n] = float(np.max(np.abs(np.array(xs) - ref)))
    assert errs[10] < errs[1] / 3
