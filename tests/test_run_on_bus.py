"""`dyrac run`'s path: the loop against stand-alone simulated nodes on a shared bus.

Here the nodes run in threads (sim_ecu.runner, as `dyrac sim-ecu` runs them) on
python-can's `virtual` interface; the vcan tier runs the same across processes.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dyrac.dbc import NodeState
from dyrac.harness.rig import BusRig
from dyrac.harness.config import load_config
from dyrac.loop.trace import Trace

from .helpers import channel, serve_nodes


@pytest.mark.parametrize("mode", ["H", "A"])
@pytest.mark.slow
def test_lockstep_run_against_node_threads(mode):
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("run"),
                                 "operator.profile": "step"})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop)
    try:
        trace = Trace()
        with BusRig(cfg, realtime=False) as rig:
            result = rig.run(cfg, 1.0, mode=mode, trace=trace)
    finally:
        stop.set()
        th.join(5)
    assert not errors
    assert result.stop_reason is None and result.cycles == 1000
    d = trace.as_dict()
    assert d["handle_pos"][-1] == pytest.approx(0.3, abs=2e-3)
    assert d["joint_pos"][-1] == pytest.approx(0.3, abs=5e-3)
    # a finished run leaves no device enabled
    assert nodes["actuator"].state == nodes["handle"].state == NodeState.DISABLED


@pytest.mark.slow
def test_real_time_run_keeps_its_deadlines():
    # node threads share the GIL with the loop here, so inputs may come late; this test
    # is about the clock (deadlines, counts, statistics), not about staleness
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("rt"),
                                 "loop.read_timeout_realtime": 0.0008, "loop.stale_cycles": 10000,
                                 "safety.relaxed_timing": True})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop)
    try:
        with BusRig(cfg, realtime=True) as rig:
            result = rig.run(cfg, 0.5)
    finally:
        stop.set()
        th.join(5)
    assert not errors
    # absolute deadlines: 0.5 s is 500 cycles and takes at least 0.499 s of wall time
    assert result.cycles == 500
    assert result.wall_time_s >= 0.499
    t = result.timing
    # no wake-up before its deadline: the last one at 0.499 s or later, the first one at most
    # lateness_max after 0; and all of them within the run (how close to 1 ms the periods
    # stay is the machine's load: benchmarks/bench_realtime.py measures it)
    assert t.period_mean * 499 + t.lateness_max >= 0.499 - 1e-6
    assert t.period_mean * 499 <= result.wall_time_s
    assert 0 <= t.lateness_p50 <= t.lateness_p99 <= t.lateness_max
    assert np.isfinite(t.lateness_p99)


@pytest.mark.slow
def test_a_second_loop_against_the_same_running_nodes():
    """A new loop process starts its counters afresh: the nodes take its requests anyway.

    Lifecycle requests are event frames; the nodes' receivers adopt the new loop's
    sequence only after three frames in a row, so the loop repeats what a node
    still lacks during start-up.
    """
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("again"),
                                 "operator.profile": "hold"})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop)
    try:
        with BusRig(cfg, realtime=False) as rig:  # a loop, then a restarted one (a new connection)
            first = rig.run(cfg, 0.6)
        with BusRig(cfg, realtime=False) as rig:
            second = rig.run(cfg, 0.6)
    finally:
        stop.set()
        th.join(5)
    assert not errors
    assert first.stop_reason is None
    assert second.stop_reason is None, second.stop_reason
    assert nodes["actuator"].state == NodeState.DISABLED
    assert any(s == NodeState.ENABLED for _, s, _ in nodes["actuator"].transitions[3:])
