"""The whole bench over the bus: a step on the handle, in every mode, on two in-process buses."""

from __future__ import annotations

import numpy as np
import pytest

from dyrac.harness.rig import SimRig
from dyrac.harness.config import load_config
from dyrac.loop.trace import Trace

BUSES = ["inproc", "virtual"]


def run(mode: str, interface: str, operator: str = "step", seconds: float = 3.0, **over):
    o = {"bus.interface": interface, "operator.profile": operator}
    o.update(over)
    cfg = load_config(overrides=o)
    trace = Trace()
    with SimRig(cfg) as rig:
        result = rig.run(cfg, seconds, mode=mode, trace=trace)
    return result, trace.as_dict()


@pytest.mark.parametrize("interface", BUSES)
@pytest.mark.parametrize("mode", ["H", "L", "A"])
@pytest.mark.slow
def test_step_tool_follows_and_feedback_resists(mode, interface):
    result, d = run(mode, interface)
    assert result.stop_reason is None
    assert result.cycles == 3000 and result.missing_inputs == 0
    t = d["t"]
    late = t > 2.5
    assert d["handle_pos"][late] == pytest.approx(0.3, abs=2e-3)
    assert d["joint_pos"][late] == pytest.approx(0.3, abs=5e-3)
    assert np.mean(d["tool_pos"][late]) == pytest.approx(0.3, abs=0.02)
    # before the step nothing moves
    early = (t > 0.1) & (t < 0.5)
    assert np.max(np.abs(d["tool_pos"][early])) < 1e-3
    # force feedback resists the motion: while the handle moves forward, the device
    # takes power from the hand (torque opposes velocity)
    rise = (t >= 0.5) & (t <= 0.6)
    assert np.sum(d["handle_torque_cmd"][rise] * d["handle_vel"][rise]) < 0
    # and while the hand accelerates the handle, it feels the tool's inertia (negative torque)
    accel = (t > 0.5) & (t <= 0.525)
    assert np.mean(d["handle_torque_cmd"][accel]) < 0
    # the stiffness the actuator reports follows the mode
    if mode == "L":
        assert np.all(d["k"][late] == pytest.approx(10.0, abs=0.01))
    else:
        assert np.all(d["k"][late] == pytest.approx(100.0, abs=0.01))


@pytest.mark.parametrize("mode", ["H", "A"])
@pytest.mark.slow
def test_adaptive_softens_during_fast_motion(mode):
    _, d = run(mode, "inproc")
    rise = (d["t"] >= 0.5) & (d["t"] <= 0.6)
    if mode == "A":
        assert d["k_set"][rise].min() < 20.0  # fast: soft
        assert d["k"][rise].min() < 60.0  # the stiffness motor followed (10 Hz lag)
    else:
        assert d["k_set"][rise].min() == 100.0


@pytest.mark.slow
def test_wall_blocks_the_tool_and_the_handle_feels_it():
    result, d = run("H", "inproc", **{"environment.wall_enabled": True,
                                      "environment.wall_position": 0.1})
    assert result.stop_reason is None
    late = d["t"] > 2.5
    assert np.all(d["tool_pos"][late] < 0.1 + 0.005)
    assert np.all(d["tool_pos"][late] > 0.1 - 0.001)
    # the spring is deflected by ~0.2 rad: about k * 0.2 = 20 N m on the tool,
    # and the handle pushes back on the hand (negative torque, saturated at the device)
    assert np.mean(d["spring_torque"][late]) == pytest.approx(100 * 0.2, rel=0.05)
    assert np.all(d["handle_torque_cmd"][late] == pytest.approx(-10.0))  # at the command limit
    assert np.all(d["handle_torque"][late] == pytest.approx(-10.0))


@pytest.mark.parametrize("operator", ["hold", "chirp", "reach", "strike"])
@pytest.mark.slow
def test_other_operators_run_cleanly(operator):
    result, d = run("A", "inproc", operator=operator, seconds=2.0)
    assert result.stop_reason is None and result.missing_inputs == 0
    assert np.all(np.isfinite(d["tool_pos"]))
    if operator == "hold":
        assert np.max(np.abs(d["tool_pos"])) < 1e-4
    if operator == "strike":
        # backward then forward: both signs of handle velocity, a fast forward peak
        assert d["handle_vel"].min() < -0.5 and d["handle_vel"].max() > 5.0


@pytest.mark.slow
def test_lockstep_is_deterministic():
    a = run("A", "inproc", operator="reach", seconds=1.5)[1]
    b = run("A", "inproc", operator="reach", seconds=1.5)[1]
    for col in a:
        assert np.array_equal(a[col], b[col]), col


@pytest.mark.slow
def test_inproc_and_python_can_virtual_give_the_same_trace():
    a = run("A", "inproc", operator="strike", seconds=1.5)[1]
    b = run("A", "virtual", operator="strike", seconds=1.5)[1]
    for col in a:
        assert np.array_equal(a[col], b[col]), col
