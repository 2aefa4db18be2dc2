"""The stiffness mechanism keeps k and b physical; the DBC carries the fastest strike.

The mechanism (``sim_ecu/model.py``): the 10 Hz stiffness motor and the
damper move positions within end stops, a map turns them into k and b.
"""

from __future__ import annotations

import math

import can
import cantools
import numpy as np
import pytest

from dyrac.dbc import DEFAULT_DBC
from dyrac.harness.config import load_config
from dyrac.harness.rig import SimRig
from dyrac.loop.trace import COLUMNS, Trace
from dyrac.sim_ecu.model import (ActuatorModel, ActuatorParams, Butterworth2, TravelMotor,
                                 mechanism_impedance, mechanism_setpoints)
from dyrac.sim_ecu.operators import PROFILES, strike

K_MIN, K_MAX, B_MAX = 10.0, 100.0, 0.8
DT = 0.001


def test_map_spans_the_range_and_is_monotone():
    s = np.linspace(0.0, 1.0, 101)
    kb = np.array([mechanism_impedance(x, x, K_MIN, K_MAX, B_MAX) for x in s])
    assert kb[0] == pytest.approx((K_MIN, 0.0)) and kb[-1] == pytest.approx((K_MAX, B_MAX))
    assert np.all(np.diff(kb[:, 0]) > 0) and np.all(np.diff(kb[:, 1]) > 0)
    # the lever map: the natural frequency is linear in the travel
    fn = np.sqrt(kb[:, 0] / 0.0125)
    assert np.allclose(np.diff(fn, 2), 0.0, atol=1e-9)


@pytest.mark.parametrize("k,b", [(10.0, 0.0), (31.6, 0.25), (100.0, 0.8), (55.0, 0.01)])
def test_setpoints_invert_the_map(k, b):
    s, d = mechanism_setpoints(k, b, K_MIN, K_MAX, B_MAX)
    assert 0.0 <= s <= 1.0 and 0.0 <= d <= 1.0
    assert mechanism_impedance(s, d, K_MIN, K_MAX, B_MAX) == pytest.approx((k, b))


@pytest.mark.parametrize("k,b,want", [(5.0, -1.0, (0.0, 0.0)), (150.0, 2.0, (1.0, 1.0)),
                                      (math.nan, math.nan, (0.0, 0.0)),
                                      (math.inf, math.inf, (1.0, 1.0))])
def test_setpoints_beyond_the_travel_ask_for_its_end(k, b, want):
    assert mechanism_setpoints(k, b, K_MIN, K_MAX, B_MAX) == want


@pytest.mark.parametrize("start,goal", [(0.0, 1.0), (1.0, 0.0), (0.2, 1.0), (0.9, 0.0)])
def test_travel_motor_stops_at_the_end_stops(start, goal):
    free = Butterworth2(10.0, DT, start)
    held = TravelMotor(10.0, DT, start)
    ys, fs = [], []
    for _ in range(300):
        ys.append(held.step(goal))
        fs.append(free.step(goal))
    ys, fs = np.array(ys), np.array(fs)
    # the unbounded response overshoots its goal by the Butterworth's 4.3 % of the step
    assert np.max(np.abs(fs - 0.5) - 0.5) > 0.03 * abs(goal - start)
    assert ys.min() >= 0.0 and ys.max() <= 1.0
    assert ys[-1] == pytest.approx(goal, abs=1e-6)
    # a travel motor leaves a stop as soon as the response turns back
    held.y, held.yd = goal, 0.0
    held.step(0.5)
    assert 0.0 < held.y < 1.0


def test_model_bounds_under_alternating_extreme_set_points():
    """The old model (a 10 Hz filter on k and b) gave k < k_min and b < 0 here."""
    model = ActuatorModel(ActuatorParams(), DT, K_MAX, B_MAX)
    model.reset(0.0, K_MAX, B_MAX)
    ks, bs = [], []
    for i in range(3000):
        hi = (i // 150) % 2 == 0
        model.step(0.0, K_MAX if hi else K_MIN, B_MAX if hi else 0.0)
        k, b = model.impedance
        ks.append(k)
        bs.append(b)
    assert min(ks) >= K_MIN and max(ks) <= K_MAX
    assert min(bs) >= 0.0 and max(bs) <= B_MAX
    assert min(ks) < K_MIN + 1.0 and max(ks) > K_MAX - 1.0  # the travel is used, not frozen


def run_rig(mode: str, operator, seconds: float, wall: float | None = None,
            log: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    over = {"impedance.mode": mode}
    if wall is not None:
        over.update({"environment.wall_enabled": True, "environment.wall_position": wall})
    cfg = load_config(None, over)
    trace = Trace()
    actual = []
    with SimRig(cfg, operator=operator, log=log) as rig:
        model = rig.actuator.model

        def every_cycle() -> bool:
            actual.append(model.impedance)
            return False

        rig.run(cfg, seconds, trace=trace, stop=every_cycle)
    return trace.array(), np.array(actual)


OPERATOR_CASES = [("hold", {}, 1.0, None), ("step", {}, 1.5, None),
                  ("chirp", {"amplitude": 0.1, "f0": 1.0, "f1": 12.0, "sweep_time": 3.0}, 3.6, None),
                  ("reach", {}, 1.5, None), ("strike", {}, 1.5, 0.3)]


@pytest.mark.parametrize("mode", ["H", "L", "A"])
@pytest.mark.parametrize("name,params,seconds,wall", OPERATOR_CASES, ids=[c[0] for c in OPERATOR_CASES])
@pytest.mark.slow
def test_actual_impedance_stays_physical(mode, name, params, seconds, wall):
    assert set(PROFILES) == {c[0] for c in OPERATOR_CASES}  # every operator profile is here
    _, kb = run_rig(mode, PROFILES[name](**params), seconds, wall)
    k, b = kb[:, 0], kb[:, 1]
    assert k.min() >= K_MIN - 1e-9 and k.max() <= K_MAX + 1e-9, (k.min(), k.max())
    assert b.min() >= 0.0 and b.max() <= B_MAX + 1e-12, (b.min(), b.max())
    if mode == "A" and name in ("strike", "chirp"):
        assert k.min() < 20.0 and k.max() > 90.0  # the law swings the mechanism over its travel


def strongest_strike():
    """A strike beyond the study's fastest: the paper's fastest participant reached 35.9 rad/s
    (median) and 41.4 rad/s (90th percentile) of output velocity with L; this one drives the
    handle to about 46 rad/s."""
    back, over, speed = 0.6, 0.5, 45.0
    return strike(start=0.3, target=0.3, start_position=0.2, backswing=back, backswing_time=0.12,
                  overshoot=over, strike_time=1.875 * (back + 0.1 + over) / speed,
                  arm_stiffness=100.0, arm_damping=2.0)


@pytest.mark.parametrize("mode", ["H", "L", "A"])
@pytest.mark.slow
def test_no_signal_sits_at_its_range_limit_in_the_strongest_strike(tmp_path, mode):
    log = tmp_path / "strike.log"
    trace, _ = run_rig(mode, strongest_strike(), 1.5, wall=0.3, log=str(log))
    col = {n: i for i, n in enumerate(COLUMNS)}
    assert trace[:, col["handle_vel"]].max() > 41.4
    assert trace[:, col["tool_vel"]].max() > 35.0
    db = cantools.database.load_file(str(DEFAULT_DBC))
    seen: dict[str, tuple[float, float]] = {}
    frames = 0
    for msg in can.LogReader(str(log)):
        try:
            m = db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            continue
        frames += 1
        for name, value in m.decode(msg.data, decode_choices=False).items():
            sig = m.get_signal_by_name(name)
            if sig.minimum is None or sig.scale == 1:  # counters, CRCs, states: not physical
                continue
            lo, hi = seen.get(f"{m.name}.{name}", (math.inf, -math.inf))
            seen[f"{m.name}.{name}"] = (min(lo, value), max(hi, value))
    assert frames > 5000
    assert {"JOINT_STATE.ToolVel", "HANDLE_STATE.Vel", "JOINT_STATE.SpringTorque"} <= set(seen)
    for key, (lo, hi) in seen.items():
        sig = db.get_message_by_name(key.split(".")[0]).get_signal_by_name(key.split(".")[1])
        margin = 2 * sig.scale
        # an unsigned quantity at zero (a damper at its end stop) is a value, not a clipped one
        floor_is_physical = sig.minimum == 0 and not sig.is_signed
        assert (lo >= 0.0 if floor_is_physical else lo > sig.minimum + margin), (key, lo, sig.minimum)
        assert hi < sig.maximum - margin, (key, hi, sig.maximum)


def test_velocity_signals_carry_60_rad_s(protocol):
    velocity = [(c, i, s) for c in protocol.messages for i, s in enumerate(c.signals)
                if s.unit == "rad/s"]
    assert len(velocity) >= 2
    for c, i, s in velocity:
        assert s.minimum <= -60.0 and s.maximum >= 60.0, (c.name, s.name)
        for v in (-60.0, 60.0):
            values = [0.0] * len(c.signals)
            values[i] = v
            assert c.decode(c.encode(0, *values))[i] == pytest.approx(v, abs=s.scale)
