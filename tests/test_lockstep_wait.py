"""Lockstep over a bus waits for every input as long as it takes; a node that is gone is told apart.

Load on the machine only delays frames. A lockstep loop that gave up on an input
after a fixed time would read a missing input where an unloaded machine reads a
value, and its trace would depend on the load; here the answers are held back on
purpose, for longer than any read deadline the loop ever had (0.2 s), and the
loop must read exactly what it reads when they come at once.
"""

from __future__ import annotations

import threading
import time

import pytest

from dyrac.dbc import load_protocol
from dyrac.hal.events import SafetyLog
from dyrac.harness.config import load_config
from dyrac.harness.rig import BusRig, SimRig
from dyrac.loop.trace import Trace
from dyrac.sim_ecu.node import SimNode
from dyrac.sim_ecu.runner import RunnerSettings

from .helpers import channel, serve_nodes
from .test_cycle import master_and_peer

HELD = 0.5  #: s an answer is held back (more than the old 0.2 s lockstep read timeout)


@pytest.fixture
def link():
    out = master_and_peer(load_protocol())
    yield out
    out[0].endpoint.bus.shutdown()
    out[1].bus.shutdown()


def _answers(tx, handle=True, actuator=True):
    out = [tx["HANDLE_STATE"].message(0.1, 2.0, -0.5)] if handle else []
    if actuator:
        out += [tx["JOINT_STATE"].message(0.2, 0.3, 4.0, 1.0), tx["STIFF_STATE"].message(50.0, 0.4)]
    return out


def _later(seconds, fn):
    t = threading.Timer(seconds, fn)
    t.start()
    return t


@pytest.mark.slow
def test_a_late_answer_is_read_not_missed(link):
    master, peer, _, tx = link
    master.begin()
    master.sync(0)
    peer.set_cycle(0)  # the peer answers this SYNC
    t = _later(HELD, lambda: peer.send(_answers(tx)))
    r = master.read(0, node_timeout=60.0)
    t.join()
    assert r.missing == () and master.missing_run == 0
    assert r.measurements.k == pytest.approx(50.0, abs=0.01)
    # what a deadline does with the same answer (real time keeps one on purpose)
    master.sync(1)
    peer.set_cycle(1)  # the peer answers this SYNC
    t = _later(HELD, lambda: peer.send(_answers(tx)))
    r = master.read(1, timeout=0.05)
    t.join()
    assert r.missing == ("HANDLE_STATE", "JOINT_STATE", "STIFF_STATE")


@pytest.mark.slow
def test_a_node_that_stops_answering_is_silent_after_the_node_timeout(link):
    master, peer, _, tx = link
    log = master.endpoint.events = SafetyLog(lambda: 0.0)

    def silences() -> list[str]:
        return [e.detail for e in log.of_kind("detected") if "silent" in e.detail]

    master.begin()
    master.sync(0)
    peer.set_cycle(0)  # the peer answers this SYNC
    peer.send(_answers(tx, actuator=False))  # the handle answers, the actuator is gone
    t0 = time.monotonic()
    r = master.read(0, node_timeout=0.3)
    assert time.monotonic() - t0 >= 0.3
    assert r.missing == ("JOINT_STATE", "STIFF_STATE")
    assert master.actuator.silent and not master.handle.silent
    assert silences() == ["actuator silent: no answer to SYNC for 0.3 s"]
    # a halting run does not wait for it again (60 s would be waited otherwise)
    master.sync(1)
    peer.set_cycle(1)  # the peer answers this SYNC
    peer.send(_answers(tx, actuator=False))
    t0 = time.monotonic()
    r = master.read(1, node_timeout=60.0, wait_silent=False)
    assert time.monotonic() - t0 < 30 and r.missing == ("JOINT_STATE", "STIFF_STATE")
    # a running one gives it the node timeout again (a node may leave a SYNC unanswered: the
    # first ones of a new loop), and its answer ends the silence
    master.sync(2)
    peer.set_cycle(2)  # the peer answers this SYNC
    peer.send(_answers(tx, actuator=False))
    t = _later(HELD, lambda: peer.send(_answers(tx, handle=False)))
    r = master.read(2, node_timeout=60.0)
    t.join()
    assert r.missing == ()
    master.sync(3)
    peer.set_cycle(3)  # the peer answers this SYNC
    peer.send(_answers(tx))
    assert master.read(3, node_timeout=60.0, wait_silent=False).missing == ()
    assert not master.actuator.silent
    assert len(silences()) == 1  # told once per silence


def test_a_loop_that_was_stopped_itself_reads_the_answers_queued_meanwhile(link, monkeypatch):
    """The loop's own process held up longer than the node timeout (a loaded machine) while
    the answers arrived: they are read, no node is called silent, nothing is missing."""
    import dyrac.hal.devices as devices

    master, peer, _, tx = link
    log = master.endpoint.events = SafetyLog(lambda: 0.0)
    real, calls = time.monotonic, []

    def clock() -> float:
        calls.append(1)
        if len(calls) == 2:  # the loop looks at the clock again after 10 s away, the answers in
            peer.send(_answers(tx))
        return real() + (10.0 if len(calls) >= 2 else 0.0)

    master.begin()
    master.sync(0)
    monkeypatch.setattr(devices.time, "monotonic", clock)
    r = master.read(0, node_timeout=5.0)
    monkeypatch.undo()
    assert len(calls) >= 2, "the clock was not asked again"
    assert r.missing == () and not master.actuator.silent and not master.handle.silent
    assert not [e for e in log.of_kind("detected") if "silent" in e.detail]


@pytest.mark.slow
def test_a_stopped_machine_is_not_a_silent_node(link, monkeypatch):
    """Every process held up for longer than the node timeout (the clock jumps 10 s; the nodes
    answer only once they run again): the loop waits for the answers, no node is silent."""
    import dyrac.hal.devices as devices

    master, peer, _, tx = link
    log = master.endpoint.events = SafetyLog(lambda: 0.0)
    real, calls = time.monotonic, []

    def clock() -> float:
        calls.append(1)
        return real() + (10.0 if len(calls) >= 2 else 0.0)

    master.begin()
    master.sync(0)
    monkeypatch.setattr(devices.time, "monotonic", clock)
    t = _later(HELD, lambda: peer.send(_answers(tx)))
    r = master.read(0, node_timeout=2.0)
    t.join()
    monkeypatch.undo()
    assert r.missing == () and not master.actuator.silent and not master.handle.silent
    assert not [e for e in log.of_kind("detected") if "silent" in e.detail]


@pytest.mark.slow
def test_a_refused_frame_ends_the_wait_as_a_missing_input(link):
    master, peer, _, tx = link
    master.begin()
    master.sync(0)
    peer.set_cycle(0)  # the peer answers this SYNC
    answers = _answers(tx)
    answers[1].data[6] ^= 0xFF  # JOINT_STATE corrupted on the wire: its CRC fails
    peer.send(answers)
    t0 = time.monotonic()
    r = master.read(0, node_timeout=60.0)
    assert time.monotonic() - t0 < 30
    assert r.missing == ("JOINT_STATE",)


class _Held:
    """Holds a node's answers to some SYNCs back for HELD s (a loaded machine, on purpose)."""

    def __init__(self, node: SimNode, cycles: set[int]) -> None:
        self.cycles = cycles
        send = node.endpoint.send

        def held_send(messages):
            if node.cycle in self.cycles and any(m.arbitration_id in node_ids for m in messages):
                self.cycles.discard(node.cycle)
                time.sleep(HELD)
            return send(messages)

        node_ids = {c.frame_id for c in (node.protocol.JOINT_STATE, node.protocol.HANDLE_STATE)}
        node.endpoint.send = held_send


@pytest.mark.slow
def test_held_back_answers_leave_the_lockstep_trace_as_it_is_in_one_process():
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("held"),
                                 "operator.profile": "strike", "impedance.mode": "A"})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop)
    _Held(nodes["actuator"], {3, 120, 400})
    _Held(nodes["handle"], {0, 250})
    try:
        over_bus = Trace()
        with BusRig(cfg, realtime=False) as rig:
            result = rig.run(cfg, 0.6, trace=over_bus)
    finally:
        stop.set()
        th.join(5)
    assert not errors
    assert result.missing_inputs == 0 and result.stop_reason is None
    in_process = Trace()
    cfg = load_config(overrides={"bus.interface": "virtual", "operator.profile": "strike",
                                 "impedance.mode": "A"})
    with SimRig(cfg) as rig:
        rig.run(cfg, 0.6, trace=in_process)
    a, b = over_bus.as_dict(), in_process.as_dict()
    assert set(a) == set(b)
    for key in a:
        assert list(a[key]) == list(b[key]), key


def _forgotten(node: SimNode) -> bool:
    """Whether the node has no SYNC counter sequence (it forgot the last master's, NODE-E2E-9)."""
    return next(rx for rx in node.endpoint.receivers() if rx.codec is node.protocol.SYNC).e2e.last_counter < 0


@pytest.mark.slow
@pytest.mark.parametrize("kept", [False, True], ids=["forgotten", "kept"])
def test_a_second_lockstep_run_against_live_nodes_starts_at_once(monkeypatch, kept):
    """Two lockstep runs of the loop, one after the other, against the same nodes still serving
    on the bus: once SYNC stopped for their SYNC timeout the nodes forgot the first loop's
    counters, so the second loop's first SYNC is answered and its trace misses nothing. With
    the sequences kept (the nodes of before: ``kept``), the second loop's first two SYNCs go
    unanswered, and it waits for them (a node counts as silent only after
    ``loop.read_timeout_lockstep``, here 1 s)."""
    if kept:
        monkeypatch.setattr(SimNode, "forget_master", lambda self: None)
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("again"),
                                 "loop.read_timeout_lockstep": 1.0})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop, settings=RunnerSettings(sync_timeout=2.0))
    try:
        runs = []
        for _ in range(2):
            trace = Trace()
            with BusRig(cfg, realtime=False) as rig:
                runs.append((rig.run(cfg, 0.2, trace=trace), trace.as_dict()))
            # the nodes' own clock: SYNC supervision's timeout expires (waited for, not timed)
            end = time.monotonic() + 60
            while not kept and not all(_forgotten(n) for n in nodes.values()) and time.monotonic() < end:
                time.sleep(0.05)
            if kept:
                time.sleep(2.5)
    finally:
        stop.set()
        th.join(5)
    assert not errors
    (first, _), (second, trace) = runs
    assert first.missing_inputs == 0 and first.stop_reason is None, first
    silent = [e["detail"] for e in second.safety_events if "silent" in e["detail"]]
    if kept:  # "actuator silent: no answer to SYNC for 1 s", and the inputs of those cycles missing
        assert second.missing_inputs > 0 and len(silent) == 2, second
    else:
        assert second.missing_inputs == 0 and second.stop_reason is None and not silent, second
