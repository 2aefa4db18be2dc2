"""The C reference actuator firmware in the loop, over a real kernel SocketCAN (vcan tier).

The C node (firmware/build/dyrac-actuator) is the actuator; the handle stays
the Python simulated node (`dyrac sim-ecu --node handle`); the loop is
`dyrac run` in lockstep. Its trace must match the run against the Python
actuator node within the tolerance the host tests hold the model to.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import time

import can
import numpy as np
import pytest

from dyrac.dbc import NodeCommand, NodeState, NodeTarget
from dyrac.loop.trace import read_csv

from . import forkserver
from . import firmware as fw
from .test_firmware import TOLERANCE
from .test_vcan import DYRAC, PROTOCOL, dyrac_run, nodes, run_watching_boot  # noqa: F401  (nodes is a fixture)

pytestmark = pytest.mark.vcan


class CNode:
    """The C actuator node process, started and ready (its socket is bound)."""

    def __init__(self, *args: str, channel: str = "vcan0") -> None:
        fw.build()
        self.proc = subprocess.Popen([str(fw.NODE_BINARY), "--channel", channel, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stderr.readline()
        if "dyrac-actuator: actuator on" not in line:
            self.proc.kill()
            raise AssertionError(f"dyrac-actuator did not start: {line}{self.proc.stderr.read()}")

    def stop(self, sig: int = signal.SIGTERM) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.proc.returncode, self.proc.stderr.read()


@pytest.fixture
def c_node(vcan):
    started: list[CNode] = []

    def start(*args: str) -> CNode:
        n = CNode(*args)
        started.append(n)
        return n

    yield start
    for n in started:
        n.stop()


CASES = [("H", "step", "1.0"), ("L", "reach", "1.0"), ("A", "strike", "1.5")]  # mode, operator, seconds


@pytest.mark.parametrize("mode,operator,seconds", CASES)
def test_run_against_the_c_actuator_matches_the_python_actuator(tmp_path, c_node, nodes, mode, operator,  # noqa: F811 (a fixture)
                                                               seconds):
    c_node("--relaxed-timing", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", operator, "--relaxed-timing", "--sync-timeout", "5")
    wall = ["--wall", "0.3"] if operator == "strike" else []
    trace = tmp_path / "c.csv"
    out, s = dyrac_run(tmp_path, "--clock", "lockstep", "--mode", mode, "--duration", seconds,
                       "--trace", str(trace), *wall)
    assert out.returncode == 0, out.stderr
    assert (s["cycles"] == round(float(seconds) * 1000) and s["missing_inputs"] == 0 and s["stop_reason"] is None), \
        s["safety_events"]
    assert s["node_states"]["actuator"] == "actuator DISABLED (no faults)"  # disabled at the end
    ref = tmp_path / "py.csv"
    sim = forkserver.run(DYRAC + ["sim", "--mode", mode, "--operator", operator, "--duration", seconds,
                                  "--trace", str(ref), *wall], capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    c, py = read_csv(trace), read_csv(ref)
    assert set(c) == set(py)
    for col in py:
        err = float(np.max(np.abs(c[col] - py[col])))
        assert err <= TOLERANCE, f"{col}: {err:.3g}"
    if operator == "strike":
        assert np.max(c["tool_pos"]) > 0.3 - 1e-3  # it reached the wall
        # the comparison can fail: a model with fewer contact sub-steps is told apart
        coarse = tmp_path / "coarse.toml"
        coarse.write_text("[actuator]\ncontact_substeps = 5\n")
        other = tmp_path / "other.csv"
        sim = forkserver.run(DYRAC + ["sim", "--mode", mode, "--operator", operator, "--duration", seconds,
                                      "--trace", str(other), "--config", str(coarse), *wall],
                             capture_output=True, text=True)
        assert sim.returncode == 0, sim.stderr
        o = read_csv(other)
        assert max(float(np.max(np.abs(c[k] - o[k]))) for k in py) > TOLERANCE


def _recv_until(bus: can.BusABC, frame_id: int, timeout: float) -> can.Message | None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == frame_id:
            return msg
    return None


def test_boot_identify_heartbeat_sync_lost_and_a_clean_exit(vcan, c_node):
    p = PROTOCOL
    with can.Bus(interface="socketcan", channel=vcan, fd=True) as bus:
        node = c_node("--relaxed-timing", "--sync-timeout", "0.05")
        boot = _recv_until(bus, p.ACTUATOR_IDENTITY.frame_id, 60.0)
        assert boot is not None and boot.is_fd and boot.bitrate_switch
        assert p.ACTUATOR_IDENTITY.decode(boot.data)[:3] == (p.identity.major, p.identity.minor,
                                                             p.identity.dbc_hash)
        ctrl = [p.NODE_CTRL.encode(i, t, c) for i, (t, c) in enumerate(
            [(NodeTarget.ACTUATOR, NodeCommand.IDENTIFY), (NodeTarget.ALL, NodeCommand.CONFIGURE),
             (NodeTarget.ALL, NodeCommand.ENABLE)])]
        bus.send(can.Message(arbitration_id=p.NODE_CTRL.frame_id, data=ctrl[0], is_fd=True,
                             is_extended_id=False))
        assert _recv_until(bus, p.ACTUATOR_IDENTITY.frame_id, 60.0) is not None  # on request
        # idle heartbeat before any SYNC, DISABLED
        st = _recv_until(bus, p.ACTUATOR_STATUS.frame_id, 60.0)
        assert st is not None and p.ACTUATOR_STATUS.decode(st.data)[0] == NodeState.DISABLED
        for data in ctrl[1:]:
            bus.send(can.Message(arbitration_id=p.NODE_CTRL.frame_id, data=data, is_fd=True,
                                 is_extended_id=False))
        # enabled, and no SYNC ever comes: FAULT with SYNC_LOST, latched
        end = time.monotonic() + 60.0
        seen = []
        while time.monotonic() < end:
            msg = _recv_until(bus, p.ACTUATOR_STATUS.frame_id, 1.0)
            if msg is not None:
                seen.append(p.ACTUATOR_STATUS.decode(msg.data))
                if seen[-1][0] == NodeState.FAULT:
                    break
        assert (NodeState.ENABLED, 0) in seen and seen[-1] == (NodeState.FAULT, 4), seen
    rc, err = node.stop(signal.SIGINT)
    assert rc == 0 and "actuator ended FAULT" in err, err


def test_sigterm_ends_the_node_cleanly(vcan, c_node):
    node = c_node()
    rc, err = node.stop(signal.SIGTERM)
    assert rc == 0 and "actuator ended DISABLED at cycle -1, 0 frames refused" in err, err


#: the C node as the conformance tests start it, and what the suite is told of it: a SYNC timeout
#: relaxed to 5 s (so that a guest kernel's pauses between two lockstep SYNCs are not a lost SYNC)
RELAXED = ("--relaxed-timing", "--sync-timeout", "5")
#: a guest kernel is not real time: the node's timing without SYNC is judged with 2 s of slack
SLACK = ("--timing-slack", "2")


def _conformance(tmp_path, *args: str, start=None) -> subprocess.CompletedProcess:
    """``dyrac conformance`` against the C node; with ``start``, the suite watches the boot: it is
    told to listen first, and the node is started when it says so."""
    # lockstep: every answer is awaited, however long a guest kernel stalls a process
    junit = tmp_path / "c.xml"
    cmd = DYRAC + ["conformance", "--node", "actuator", "--interface", "socketcan", "--channel", "vcan0",
                   "--clock", "lockstep", "--junit", str(junit), *RELAXED, *SLACK, *args]
    if start is None:
        out = forkserver.run(cmd, capture_output=True, text=True, timeout=300)
    else:
        out = run_watching_boot([*cmd, "--watch-boot", "120"], start)
    out.junit = junit.read_text() if junit.exists() else ""
    return out


def test_conformance_passes_against_the_c_node(tmp_path, vcan):
    # the suite starts the node itself once it listens (--launch), and stops it at the end
    fw.build()
    out = _conformance(tmp_path, "--launch", " ".join([str(fw.NODE_BINARY), "--channel", vcan, *RELAXED]))
    print(out.stdout)
    assert "dyrac-actuator: actuator ended" in out.stderr, out.stderr  # stopped by the suite
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'failures="0"' in out.junit and 'skipped="0"' in out.junit and "checks passed" in out.stdout
    for name in ("boot: the identity frame once", "boot: DISABLED by itself", "status: idle heartbeat",
                 "sync supervision: FAULT (SYNC_LOST) 5000 ms"):
        assert f"PASS  {name}" in out.stdout, name


def test_conformance_fails_a_c_node_with_a_slow_watchdog(tmp_path, c_node):
    c_node(*RELAXED, "--watchdog-timeout", "0.05")
    out = _conformance(tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    failed = [line for line in out.stdout.splitlines() if line.startswith("FAIL")]
    assert any(line.startswith("FAIL  watchdog: FAULT within") for line in failed), failed
    # the node ran before the suite: the boot checks are not run, and said so
    assert sum(line.startswith("SKIP  boot: ") for line in out.stdout.splitlines()) == 2, out.stdout


def test_check_reports_the_c_nodes_identity(tmp_path, c_node, nodes):  # noqa: F811 (a fixture)
    c_node()
    nodes("--node", "handle")
    out = forkserver.run(DYRAC + ["check", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                  "--listen", "2"], capture_output=True, text=True, timeout=600)
    report = json.loads(out.stdout)
    # the C node must be ready; a heartbeat may drift past the 20 % check of its cycle on a
    # loaded machine (inside a guest kernel, not real time), which is not what this test is about
    timing = re.compile(r"^(actuator|handle): status every ")
    assert not [r for r in report["reasons"] if not timing.match(r)], report["reasons"]
    assert out.returncode == (1 if report["reasons"] else 0)
    act = report["nodes"]["actuator"]
    assert act["present"] and act["identity_matches"] and act["state"] == "DISABLED"
    assert act["identity"] == str(PROTOCOL.identity) and act["firmware_version"] == 1
    # against another DBC (one cycle time changed) the same firmware is not ready
    other = tmp_path / "other.dbc"
    other.write_text(PROTOCOL.path.read_text().replace('BA_ "GenMsgCycleTime" BO_ 160 100;',
                                                       'BA_ "GenMsgCycleTime" BO_ 160 50;'))
    cfg = tmp_path / "other.toml"
    cfg.write_text(f'[bus]\ndbc = "{other}"\n')
    out = forkserver.run(DYRAC + ["check", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                  "--listen", "2", "--config", str(cfg)], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 1, out.stdout + out.stderr
    assert not json.loads(out.stdout)["nodes"]["actuator"]["identity_matches"]
