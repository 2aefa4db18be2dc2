"""The cycle as read / update / write: hal's typed read and write, the loop's lifecycle, listeners."""

from __future__ import annotations

import ast
from pathlib import Path

import cantools
import pytest

from dyrac.dbc import E2EStatus, NodeState, load_protocol
from dyrac.hal.devices import BenchMaster, Commands, Measurements, Reading
from dyrac.hal.endpoint import Endpoint
from dyrac.harness.config import load_config
from dyrac.harness.rig import SimRig
from dyrac.loop.listener import LoopListener
from dyrac.loop.runner import HALT_CYCLES, Phase
from dyrac.loop.trace import COLUMNS, CycleRow

from .helpers import channel, inproc_bus

LOOP = Path(__file__).resolve().parents[1] / "loop"


def test_loop_never_sees_frames_codecs_or_e2e_counters():
    """No module of loop/ imports python-can, a codec, E2E or the endpoint, or touches receivers."""
    banned_modules = ("can", "dyrac.dbc.e2e", "dyrac.dbc.codec", "dyrac.hal.endpoint")
    banned_attrs = {"e2e", "codec", "values", "rx_joint", "rx_state", "rx_stiffness", "handler",
                    "Message"}
    found = []
    for path in sorted(LOOP.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(path.name, a.name) for a in node.names
                          if a.name.split(".")[0] == "can" or a.name in banned_modules]
            elif isinstance(node, ast.ImportFrom) and node.module:
                if node.module in banned_modules or node.module.split(".")[0] == "can":
                    found.append((path.name, node.module))
                found += [(path.name, a.name) for a in node.names if a.name == "E2EStatus"]
            elif isinstance(node, ast.Attribute) and node.attr in banned_attrs:
                found.append((path.name, node.attr))
    assert found == []


@pytest.fixture
def link():
    """The loop's master and a peer endpoint (the nodes' side, driven by hand) on one inproc bus."""
    protocol = load_protocol()
    out = master_and_peer(protocol)
    yield out
    out[0].endpoint.bus.shutdown()
    out[1].bus.shutdown()


def master_and_peer(protocol):
    name = channel("cycle")
    ep = Endpoint(inproc_bus(name), name="loop")
    master = BenchMaster(ep, protocol)
    peer = Endpoint(inproc_bus(name), name="peer")
    rx = {c.name: peer.receiver(c) for c in (protocol.SYNC, protocol.HANDLE_CMD, protocol.JOINT_CMD,
                                             protocol.STIFF_CMD, protocol.NODE_CTRL,
                                             protocol.ENV_CFG, protocol.MASTER_STATUS)}
    tx = {c.name: peer.transmitter(c) for c in (protocol.HANDLE_STATE, protocol.JOINT_STATE,
                                                protocol.STIFF_STATE, protocol.ACTUATOR_STATUS)}
    return master, peer, rx, tx


def test_write_takes_command_values_and_sends_their_frames(link):
    master, peer, rx, _ = link
    protocol = master.protocol
    sent = []
    real = master.endpoint.send
    master.endpoint.send = lambda msgs: (sent.extend(msgs), real(msgs))[1]
    master.write(0, Commands(handle_torque=1.5, joint_pos_set=0.25, k_set=40.0, b_set=0.3))
    db = cantools.database.load_file(str(protocol.path))
    by_name = {db.get_message_by_frame_id(m.arbitration_id).name: m for m in sent}
    # the exact bytes of each command decode (with cantools, not our codec) to the values given
    assert db.decode_message("HANDLE_CMD", by_name["HANDLE_CMD"].data)["TorqueCmd"] == pytest.approx(1.5, abs=1e-3)
    assert db.decode_message("JOINT_CMD", by_name["JOINT_CMD"].data)["PosSet"] == pytest.approx(0.25, abs=1e-4)
    stiff = db.decode_message("STIFF_CMD", by_name["STIFF_CMD"].data)
    assert stiff["KSet"] == pytest.approx(40.0, abs=0.01) and stiff["BSet"] == pytest.approx(0.3, abs=1e-3)
    # due frames come with them (cycle 0: environment and heartbeat), and nothing else
    assert set(by_name) == {"HANDLE_CMD", "JOINT_CMD", "STIFF_CMD", "ENV_CFG", "MASTER_STATUS"}
    peer.poll(0.0)
    assert rx["HANDLE_CMD"].updates == 1 and rx["STIFF_CMD"].updates == 1


def test_read_gives_typed_measurements_and_counts_missing_inputs_in_hal(link):
    master, peer, _, tx = link
    master.begin()
    master.sync(0)
    peer.send([tx["HANDLE_STATE"].message(0.1, 2.0, -0.5), tx["JOINT_STATE"].message(0.2, 0.3, 4.0, 1.0),
               tx["STIFF_STATE"].message(50.0, 0.4)])
    r = master.read(0)
    assert isinstance(r, Reading) and isinstance(r.measurements, Measurements)
    m = r.measurements
    assert r.missing == () and r.changes == ()
    assert m.handle_pos == pytest.approx(0.1, abs=1e-4) and m.handle_torque == pytest.approx(-0.5, abs=1e-3)
    assert m.tool_vel == pytest.approx(4.0, abs=1e-2) and m.k == pytest.approx(50.0, abs=0.01)
    # next cycle: only the handle answers; the actuator's inputs are missing, counted by hal
    for k in (1, 2):
        master.sync(k)
        peer.set_cycle(k)  # the peer answers this SYNC: its states carry cycle k
        peer.send([tx["HANDLE_STATE"].message(0.1, 2.0, -0.5)])
        r = master.read(k)
        assert r.missing == ("JOINT_STATE", "STIFF_STATE")
        assert master.missing_run == k
    assert master.stale_inputs() == ("JOINT_STATE", "STIFF_STATE")
    assert r.measurements.k == pytest.approx(50.0, abs=0.01)  # the last valid values stay
    assert master.actuator.rx_joint.e2e.counts[E2EStatus.NO_NEW_DATA] == 2
    assert master.handle.rx_state.e2e.counts[E2EStatus.NO_NEW_DATA] == 0
    # a status frame that changes the node's state is reported once, then not again
    master.sync(3)
    peer.set_cycle(3)
    peer.send([tx["HANDLE_STATE"].message(0.1, 2.0, -0.5), tx["JOINT_STATE"].message(0.2, 0.3, 4.0, 1.0),
               tx["STIFF_STATE"].message(50.0, 0.4), tx["ACTUATOR_STATUS"].message(int(NodeState.READY), 0)])
    r = master.read(3)
    assert [(c.node, c.status.state) for c in r.changes] == [("actuator", NodeState.READY)]
    assert master.missing_run == 0
    master.sync(4)
    peer.set_cycle(4)
    peer.send([tx["HANDLE_STATE"].message(0.1, 2.0, -0.5), tx["JOINT_STATE"].message(0.2, 0.3, 4.0, 1.0),
               tx["STIFF_STATE"].message(50.0, 0.4), tx["ACTUATOR_STATUS"].message(int(NodeState.READY), 0)])
    assert master.read(4).changes == ()
    # a state frame of another cycle is never fresh: one delayed by 256 ms (a whole counter
    # period: the counter a fresh frame would carry) included, and it does not move the sequence
    master.sync(5)
    peer.set_cycle(5 - 256)
    late = tx["HANDLE_STATE"].message(0.9, 0.0, 0.0)
    r = master.read(5)
    peer.send([late])
    r = master.read(5)
    assert r.missing == ("HANDLE_STATE", "JOINT_STATE", "STIFF_STATE")
    assert master.handle.rx_state.last_status == E2EStatus.STALE
    assert r.measurements.handle_pos == pytest.approx(0.1, abs=1e-4)
    master.sync(6)
    peer.set_cycle(6)
    peer.send([tx["HANDLE_STATE"].message(0.2, 0.0, 0.0)])
    assert master.read(6).measurements.handle_pos == pytest.approx(0.2, abs=1e-4)
    assert master.handle.rx_state.last_status == E2EStatus.OK_SOME_LOST  # one frame lost: the stale one


class Recorder(LoopListener):
    def __init__(self):
        self.calls = []
        self.rows = []
        self.phases = []

    def on_start(self, loop):
        self.loop = loop
        self.calls.append(("start",))

    def on_cycle(self, row):
        self.rows.append(row)
        self.phases.append(self.loop.phase)

    def on_node_state(self, cycle, node, status):
        self.calls.append(("node", cycle, node, status.state.name))

    def on_halt(self, cycle, reason):
        self.calls.append(("halt", cycle, reason))

    def on_end(self, result):
        self.calls.append(("end", result.cycles))


def test_listeners_hear_the_run_in_order_rows_are_typed():
    cfg = load_config(overrides={"operator.profile": "hold"})
    rec = Recorder()
    with SimRig(cfg) as rig:
        result = rig.run(cfg, 0.3, listeners=[rec])
    assert result.stop_reason is None and len(rec.rows) == result.cycles == 300
    row = rec.rows[-1]
    assert isinstance(row, CycleRow) and row._fields == COLUMNS and row.cycle == 299
    assert rec.calls[0] == ("start",) and rec.calls[-1] == ("end", 300)
    nodes = [c for c in rec.calls if c[0] == "node"]
    for name in ("actuator", "handle"):
        states = [c[3] for c in nodes if c[2] == name]
        assert states == ["DISABLED", "READY", "ENABLED", "DISABLED"], states
    assert not any(c[0] == "halt" for c in rec.calls)
    # the lifecycle: starting until both nodes are enabled, then active to the end
    first_active = rec.phases.index(Phase.ACTIVE)
    assert set(rec.phases[:first_active]) == {Phase.STARTING}
    assert set(rec.phases[first_active:]) == {Phase.ACTIVE}
    enabled = max(c[1] for c in nodes if c[3] == "ENABLED")
    assert first_active == enabled


def test_one_halt_path_records_its_reason_once():
    cfg = load_config(overrides={"operator.profile": "hold"})
    rec = Recorder()
    with SimRig(cfg, faults=["drop:JOINT_STATE@0.2-0.5"]) as rig:
        result = rig.run(cfg, 1.0, listeners=[rec])
    halts = [c for c in rec.calls if c[0] == "halt"]
    assert len(halts) == 1 and halts[0][2] == result.stop_reason
    assert result.stop_reason.startswith("feedback stale: JOINT_STATE missing for 3 cycles")
    safe = [e for e in result.safety_events if e["kind"] == "safe_state" and e["node"] == "loop"]
    assert [e["detail"] for e in safe] == [f"halted: {result.stop_reason}"]
    k = halts[0][1]
    # safe commands from the halt on, for HALT_CYCLES traced cycles, then done
    after = rec.rows[k:]
    assert len(after) == HALT_CYCLES and result.cycles == k + HALT_CYCLES
    assert all(r.handle_torque_cmd == 0.0 and r.k_set == cfg["limits"]["halt_stiffness"] for r in after)
    assert set(rec.phases[k:]) == {Phase.HALTING}


def test_a_stop_with_a_reason_halts_with_it():
    cfg = load_config(overrides={"operator.profile": "hold"})
    rec = Recorder()
    with SimRig(cfg) as rig:
        result = rig.run(cfg, 2.0, listeners=[rec],
                         stop=lambda: "interrupted (SIGINT)" if len(rec.rows) >= 500 else False)
    assert result.stop_reason == "interrupted (SIGINT)"
    assert [c for c in rec.calls if c[0] == "halt"] == [("halt", 500, "interrupted (SIGINT)")]
    assert result.node_states == {"actuator": "actuator DISABLED (no faults)",
                                  "handle": "handle DISABLED (no faults)"}


def test_only_overridden_hooks_are_called():
    class OnlyRows(LoopListener):
        n = 0

        def on_cycle(self, row):
            self.n += 1

    from dyrac.loop.listener import overridden

    a = OnlyRows()
    assert overridden([a], "on_cycle") == (a.on_cycle,)
    assert overridden([a], "on_node_state") == () and overridden([a], "on_start") == ()
