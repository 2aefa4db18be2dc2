"""dyrac check (bring-up) and the identity gate of dyrac run, against nodes served by threads."""

from __future__ import annotations

import json
import threading

import pytest

from dyrac.cli.main import main
from dyrac.hal.bus import BusConfig, open_bus
from dyrac.harness.bringup import bring_up, parse_ip_link
from dyrac.harness.config import load_config
from dyrac.harness.parts import bus_config, protocol_from
from dyrac.harness.rig import BusRig, IdentityError
from dyrac.sim_ecu.runner import RunnerSettings

from .helpers import channel, serve_nodes

BEATING = RunnerSettings(sync_timeout=0.01, idle_heartbeat=0.01)  # heartbeats without SYNC


def other_dbc(tmp_path, protocol):
    """The shipped DBC with one cycle time changed: another wire layout, another identity."""
    text = protocol.path.read_text().replace('BA_ "GenMsgCycleTime" BO_ 160 100;',
                                             'BA_ "GenMsgCycleTime" BO_ 160 50;')
    path = tmp_path / "other.dbc"
    path.write_text(text)
    return path


@pytest.fixture
def served():
    """Nodes on a virtual channel, served until the test ends; yields (cfg, start)."""
    stops = []

    def start(node_cfg=None, cfg=None):
        stop = threading.Event()
        nodes, th, errors = serve_nodes(node_cfg or cfg, stop, settings=BEATING)
        stops.append((stop, th))
        return nodes

    yield start
    for stop, th in stops:
        stop.set()
        th.join()


@pytest.mark.slow
def test_check_reports_ready_nodes_cycle_and_identity(served, capsys):
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": channel("chk")})
    served(cfg)
    assert main(["check", "--interface", "virtual", "--channel", cfg["bus"]["channel"], "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    # node threads share this interpreter with the check: on a loaded machine their heartbeats
    # may come late, the only reason allowed here
    assert all("status every" in reason for reason in r["reasons"]), r["reasons"]
    assert r["ready"] == (not r["reasons"])
    for name in ("actuator", "handle"):
        n = r["nodes"][name]
        assert n["present"] and n["state"] == "DISABLED" and n["faults"] == []
        assert n["identity_matches"] is True and n["identity"] == r["identity"]
        assert 8 < n["cycle_ms"] < 30  # idle heartbeat of the served nodes, 10 ms plus polling


@pytest.mark.slow
def test_check_not_ready_reasons_one_per_line(served, tmp_path, protocol, capsys):
    ch = channel("chk")
    node_cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": ch,
                                  "bus.dbc": str(other_dbc(tmp_path, protocol))})
    served(node_cfg)
    assert main(["check", "--interface", "virtual", "--channel", ch]) == 1
    out = capsys.readouterr().out.splitlines()
    bad = [line for line in out if line.startswith("not ready:") and "status every" not in line]
    assert len(bad) == 2 and all("implements protocol" in line for line in bad)
    n = sum(line.startswith("not ready:") for line in out)
    assert out[-1] == f"not ready ({n} reasons)"


def test_check_absent_nodes_and_bad_input(capsys):
    ch = channel("chk")
    assert main(["check", "--interface", "virtual", "--channel", ch, "--listen", "0.05"]) == 1
    out = capsys.readouterr().out
    assert "not ready: actuator: absent" in out and "not ready: handle: absent" in out
    for bad in (["--listen", "nan"], ["--listen", "0"], ["--listen", "-1"]):
        assert main(["check", "--interface", "virtual", "--channel", ch, *bad]) == 2
        assert "--listen must be" in capsys.readouterr().err


def test_another_master_and_a_fault_are_not_ready(served):
    from dyrac.hal.endpoint import Endpoint
    from dyrac.dbc import Fault

    ch = channel("chk")
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": ch})
    nodes = served(cfg)
    nodes["actuator"].fault(Fault.INTERNAL)
    protocol = protocol_from(cfg)
    intruder_bus = open_bus(BusConfig(interface="virtual", channel=ch))
    bus = open_bus(bus_config(cfg, protocol))
    try:
        Endpoint(intruder_bus).send([Endpoint(intruder_bus).transmitter(protocol.SYNC).message(7)])
        report = bring_up(bus, bus_config(cfg, protocol), protocol, listen=0.2)
    finally:
        bus.shutdown()
        intruder_bus.shutdown()
    text = "\n".join(report.reasons)
    assert "actuator: in FAULT (INTERNAL)" in text
    assert "another master" in text


def test_run_refuses_a_node_with_another_identity(served, tmp_path, protocol):
    ch = channel("run")
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": ch})
    served(load_config(None, {"bus.interface": "virtual", "bus.channel": ch,
                             "bus.dbc": str(other_dbc(tmp_path, protocol))}))
    with BusRig(cfg, realtime=False) as rig:
        with pytest.raises(IdentityError, match="implements protocol .* refusing to enable it"):
            rig.verify_identity()
        # nothing was enabled: no lifecycle request but IDENTIFY went out
        assert rig.master.actuator.status.state.name in ("DISABLED", "BOOT")


def test_run_warns_about_a_silent_node_unless_identity_is_required(served):
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": channel("run")})
    with BusRig(cfg, realtime=False) as rig:
        lines = rig.verify_identity(timeout=0.05)
        assert len(lines) == 2 and "did not announce" in lines[0]
        with pytest.raises(IdentityError, match="--require-identity"):
            rig.verify_identity(require=True, timeout=0.05)


@pytest.mark.slow
def test_run_cli_exit_2_on_identity_mismatch(served, tmp_path, protocol, capsys):
    ch = channel("run")
    served(load_config(None, {"bus.interface": "virtual", "bus.channel": ch,
                             "bus.dbc": str(other_dbc(tmp_path, protocol))}))
    assert main(["run", "--interface", "virtual", "--channel", ch, "--clock", "lockstep",
                 "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refusing to enable it" in err[0]


def test_ip_link_json_is_read():
    # iproute2's JSON for a CAN FD controller (the shape `ip -details -statistics -json link show
    # dev can0` prints; no CAN controller exists on this machine, so the document is written here)
    doc = [{"ifname": "can0", "mtu": 72, "operstate": "UP", "linkinfo": {
        "info_kind": "can",
        "info_data": {"ctrlmode": ["FD"], "state": "ERROR-PASSIVE", "berr_counter": {"tx": 128, "rx": 3},
                      "restart_ms": 100, "bittiming": {"bitrate": 1000000, "sample_point": "0.800"},
                      "data_bittiming": {"bitrate": 5000000, "sample_point": "0.750"}},
        "info_xstats": {"restarts": 2, "bus_error": 5, "error_warning": 1, "error_passive": 1, "bus_off": 0}}}]
    got = parse_ip_link(doc)
    assert got["can_state"] == "ERROR-PASSIVE" and got["error_counters"] == {"tx": 128, "rx": 3}
    assert got["bitrate"] == 1000000 and got["data_bitrate"] == 5000000 and got["ctrlmode"] == ["FD"]
    assert got["xstats"]["restarts"] == 2
    assert parse_ip_link([]) == {} and parse_ip_link({"x": 1}) == {}


def _recrc(node, codec, data_id: int | None = None, counter_stuck: bool = False) -> None:
    """The node's ``codec`` frames from now on with their CRC over another data id, or with a
    counter that never moves (and a CRC that matches it)."""
    from dyrac.dbc.e2e import crc16
    from dyrac.hal.endpoint import Frame

    ep = node.endpoint
    send = ep.send
    did = (codec.data_id if data_id is None else data_id).to_bytes(2, "little")

    def patched(messages):
        out = []
        for m in messages:
            if m.arbitration_id == codec.frame_id:
                d = bytearray(m.data)
                if counter_stuck:
                    d[2] = 7
                crc = crc16(bytes(d[2:]), did)
                d[0], d[1] = crc & 0xFF, crc >> 8
                m = Frame(m.arbitration_id, bytes(d), m.is_fd, m.bitrate_switch)
            out.append(m)
        return send(out)

    ep.send = patched


def test_check_tells_frames_failing_e2e_from_an_absent_or_old_node(served, capsys):
    """An identity frame under another data id is not 'absent or older firmware'; status frames that
    fail E2E (a wrong data id, a counter that never moves) are named, with the requirement."""
    ch = channel("chk")
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": ch})
    nodes = served(cfg)
    p = protocol_from(cfg)
    _recrc(nodes["actuator"], p.ACTUATOR_IDENTITY, data_id=p.HANDLE_IDENTITY.data_id)
    _recrc(nodes["handle"], p.HANDLE_STATUS, counter_stuck=True)
    assert main(["check", "--interface", "virtual", "--channel", ch, "--listen", "0.3"]) == 1
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("not ready:")]
    ident = [line for line in lines if "ACTUATOR_IDENTITY" in line]
    assert len(ident) == 1 and "answered IDENTIFY" in ident[0] and "ERROR: a wrong data id" in ident[0] \
        and "breaks NODE-E2E-1" in ident[0] and "not an absent or older node" in ident[0], lines
    assert not any("actuator did not announce" in line for line in out.splitlines()), out
    status = [line for line in lines if "HANDLE_STATUS frames failed E2E" in line]
    assert len(status) == 1 and "REPEATED: a repeated counter" in status[0] and "NODE-E2E-1" in status[0], lines
    assert "actuator: DISABLED (no faults)" in out and "identity frames fail E2E" in out
    assert out.splitlines()[-1].startswith("not ready (")


def test_the_status_cycle_is_the_median_interval():
    """A machine's stall (here 50 ms, four beats lost) moves the mean and the max, not the cycle;
    a node sending every 20 ms is off however steady it is."""
    from dyrac.harness.bringup import CYCLE_TOLERANCE, status_cycle

    beats = [k * 0.010 for k in range(100)]
    stalled = beats[:50] + beats[54:]
    cycle, mean, worst = status_cycle(stalled)
    assert cycle == pytest.approx(10.0) and worst == pytest.approx(50.0) and mean == pytest.approx(990 / 95)
    assert abs(cycle - 10.0) <= CYCLE_TOLERANCE * 10.0
    cycle, _, _ = status_cycle([k * 0.020 for k in range(50)])
    assert abs(cycle - 10.0) > CYCLE_TOLERANCE * 10.0
