"""The vcan tier of bring-up and conformance: `dyrac sim-ecu` as a separate process on vcan0.

Lockstep only (the guest kernel is not real time): the suite waits for each
answer, so what it judges is behaviour, as for the rest of the vcan tier.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from . import forkserver
from .test_check import other_dbc
from .test_vcan import DYRAC, SimEcu, run_watching_boot

pytestmark = pytest.mark.vcan


@pytest.fixture
def sim_ecu(vcan):
    started: list[SimEcu] = []

    def start(*args: str) -> SimEcu:
        started.append(SimEcu(*args))
        return started[-1]

    yield start
    for n in started:
        n.stop()


@pytest.mark.parametrize("node", ["actuator", "handle"])
def test_conformance_of_a_sim_ecu_process(tmp_path, sim_ecu, node):
    # the SYNC timeout relaxed to 5 s on both sides (a guest kernel's pauses are no lost SYNC), and
    # the timing without SYNC judged with 2 s of slack (not real time); the suite listens first and
    # the process is started when it says so: the boot checks run too
    relaxed = ("--relaxed-timing", "--sync-timeout", "5")
    xml = tmp_path / "junit.xml"
    out = run_watching_boot(DYRAC + ["conformance", "--node", node, "--interface", "socketcan", "--channel",
                                     "vcan0", "--clock", "lockstep", "--junit", str(xml), *relaxed,
                                     "--timing-slack", "2", "--watch-boot", "120"],
                            lambda: sim_ecu("--node", node, *relaxed))
    assert out.returncode == 0, out.stdout + out.stderr
    suite = ET.parse(xml).getroot().find("testsuite")
    assert suite.get("failures") == "0" and suite.get("skipped") == "0" and len(suite.findall("testcase")) > 40
    print("\n" + "\n".join(line for line in out.stdout.splitlines() if line.startswith(
        ("PASS  sync", "PASS  watchdog: FAULT within", "PASS  boot", "PASS  status: idle"))))


def test_check_over_vcan(sim_ecu):
    sim_ecu("--node", "all", "--sync-timeout", "0.01")
    # listening 2 s (and as long at most for the identities): the nodes are heard however loaded
    out = forkserver.run(DYRAC + ["check", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                  "--listen", "2"], capture_output=True, text=True, timeout=600)
    r = json.loads(out.stdout)
    # a guest kernel is not real time: its idle heartbeats may come late, the only reason allowed
    assert all("status every" in reason for reason in r["reasons"]), r["reasons"]
    assert out.returncode == (1 if r["reasons"] else 0), out.stderr
    assert r["interface"]["link"]["mtu"] == 72 and r["interface"]["link"]["kind"] == "vcan"
    assert any("is a vcan" in w for w in r["warnings"])
    assert all(n["present"] and n["identity_matches"] and n["state"] == "DISABLED" for n in r["nodes"].values())


def test_run_refuses_a_sim_ecu_built_from_another_dbc(tmp_path, sim_ecu, protocol):
    cfg = tmp_path / "other.toml"
    cfg.write_text(f'[bus]\ndbc = "{other_dbc(tmp_path, protocol)}"\n')
    sim_ecu("--node", "all", "--relaxed-timing", "--sync-timeout", "5", "--config", str(cfg))
    out = forkserver.run(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0", "--clock",
                                  "lockstep", "--duration", "0.2"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 2
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and "refusing to enable it" in err[0], out.stderr


def _idle_heartbeat(frame_id: int, wait: float = 120.0) -> bool:
    """Listen on vcan0 until the node's status frame comes (none goes out between the end of a run
    and the SYNC timeout's expiry: the first one heard is the idle heartbeat, sent as the node
    forgets the last master's counters, NODE-E2E-9)."""
    import time

    import can

    with can.Bus(interface="socketcan", channel="vcan0", fd=True, can_filters=[
            {"can_id": frame_id, "can_mask": 0x7FF, "extended": False}]) as bus:
        end = time.monotonic() + wait
        while time.monotonic() < end:
            msg = bus.recv(1.0)
            if msg is not None and msg.arbitration_id == frame_id:
                return True
    return False


def test_a_second_conformance_run_and_a_second_lockstep_run_against_live_nodes(sim_ecu, protocol):
    """Against one `dyrac sim-ecu` process: `dyrac conformance` twice, then `dyrac run --clock
    lockstep` twice. Each new master starts once the nodes forgot the last one's counters (their
    idle heartbeat heard), so its first SYNC is answered: every check passes again, and the second
    run misses no input (a node that kept them left the first two SYNCs unanswered: a lockstep
    master waited for them until it called the node silent)."""
    relaxed = ("--relaxed-timing", "--sync-timeout", "5")
    sim_ecu("--node", "all", *relaxed)
    status = protocol.ACTUATOR_STATUS.frame_id
    for _ in range(2):
        out = forkserver.run(DYRAC + ["conformance", "--node", "actuator", "--interface", "socketcan", "--channel",
                                      "vcan0", "--clock", "lockstep", *relaxed, "--timing-slack", "2", "--json"],
                             capture_output=True, text=True, timeout=900)
        doc = json.loads(out.stdout)
        assert out.returncode == 0, [(c["name"], c["figure"], c["detail"]) for c in doc["checks"]
                                     if c["verdict"] == "FAIL"]
        assert _idle_heartbeat(status)
    for _ in range(2):
        out = forkserver.run(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0", "--clock",
                                      "lockstep", "--duration", "0.3", "--json"],
                             capture_output=True, text=True, timeout=600)
        s = json.loads(out.stdout)
        assert out.returncode == 0 and s["missing_inputs"] == 0 and s["stop_reason"] is None, s["safety_events"]
        assert not [e for e in s["safety_events"] if "silent" in e["detail"]]
        assert _idle_heartbeat(status)
