"""The vcan tier: the bench as separate OS processes over a real kernel SocketCAN.

The simulated actuator and handle run as `dyrac sim-ecu` processes, the loop
as `dyrac run`, all on vcan0: the code paths of the bench. Run with
`scripts/vcan-guest .venv/bin/python -m pytest -m vcan` (native vcan where
the host has it, a guest kernel otherwise). Inside a guest, timing is not
real time, so these tests check behaviour; latency belongs to
bench/bench_vcan.py on a native vcan.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import Fault, NodeState, load_protocol
from loop.trace import read_csv

pytestmark = pytest.mark.vcan
DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
PROTOCOL = load_protocol()


class SimEcu:
    """A `dyrac sim-ecu` process, started and ready (its buses are open)."""

    def __init__(self, *args: str, channel: str = "vcan0") -> None:
        self.proc = subprocess.Popen(DYRAC + ["sim-ecu", "--interface", "socketcan", "--channel",
                                              channel, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stderr.readline()
        if "dyrac sim-ecu:" not in line:
            self.proc.kill()
            raise AssertionError(f"sim-ecu did not start: {line}{self.proc.stderr.read()}")

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.proc.stderr.read()


@pytest.fixture
def nodes(vcan, request):
    started: list[SimEcu] = []

    def start(*args: str) -> SimEcu:
        n = SimEcu(*args)
        started.append(n)
        return n

    yield start
    for n in started:
        n.stop()


def dyrac_run(tmp_path: Path, *args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, dict]:
    out = subprocess.run(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                  *args], capture_output=True, text=True, timeout=timeout)
    summary = json.loads(out.stdout) if out.stdout.strip().startswith("{") else {}
    return out, summary


@pytest.mark.parametrize("mode", ["H", "L", "A"])
def test_step_in_every_mode_across_processes(tmp_path, nodes, mode):
    nodes("--node", "actuator", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "step", "--sync-timeout", "5")
    trace = tmp_path / "t.csv"
    out, s = dyrac_run(tmp_path, "--clock", "lockstep", "--mode", mode, "--duration", "1.5",
                       "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    assert s["cycles"] == 1500 and s["missing_inputs"] == 0 and s["stop_reason"] is None
    d = read_csv(trace)
    late = d["t"] > 1.2
    assert d["handle_pos"][late] == pytest.approx(0.3, abs=2e-3)
    assert d["joint_pos"][late] == pytest.approx(0.3, abs=5e-3)
    assert abs(np.mean(d["tool_pos"][late]) - 0.3) < 0.05
    accel = (d["t"] > 0.5) & (d["t"] <= 0.525)
    assert np.mean(d["handle_torque_cmd"][accel]) < 0  # feedback resists the motion


def test_lockstep_over_vcan_equals_lockstep_in_process(tmp_path, nodes):
    nodes("--node", "actuator", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "strike", "--sync-timeout", "5")
    over_vcan = tmp_path / "vcan.csv"
    out, _ = dyrac_run(tmp_path, "--clock", "lockstep", "--mode", "A", "--duration", "1.2",
                       "--trace", str(over_vcan))
    assert out.returncode == 0, out.stderr
    in_proc = tmp_path / "inproc.csv"
    sim = subprocess.run(DYRAC + ["sim", "--interface", "virtual", "--mode", "A", "--operator",
                                  "strike", "--duration", "1.2", "--trace", str(in_proc)],
                         capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    # identical, to the last digit written
    assert over_vcan.read_text() == in_proc.read_text()


def test_a_few_seconds_of_real_time_over_vcan(tmp_path, nodes):
    cfg = tmp_path / "guest.toml"
    # inside a guest kernel latencies reach tens of ms: keep the run going and report them
    cfg.write_text("[loop]\nstale_cycles = 10000\nread_timeout_realtime = 0.0008\n"
                   "[actuator]\nwatchdog_timeout = 5.0\n[handle]\nwatchdog_timeout = 5.0\n")
    nodes("--node", "all", "--operator", "step", "--sync-timeout", "10", "--config", str(cfg))
    out, s = dyrac_run(tmp_path, "--clock", "realtime", "--duration", "2", "--config", str(cfg))
    assert out.returncode == 0, out.stderr
    t = s["timing"]
    assert s["cycles"] == 2000
    for key in ("overruns", "period_p50", "period_p99", "lateness_p99", "lateness_max"):
        assert key in t or key in s
    print(f"\nreal time over vcan: overruns {s['overruns']}, period p50 {t['period_p50'] * 1e6:.0f} us, "
          f"p99 {t['period_p99'] * 1e6:.0f} us, lateness p99 {t['lateness_p99'] * 1e6:.0f} us, "
          f"missing inputs {s['missing_inputs']}")


def test_can_fd_frames_and_kernel_filters_from_the_dbc(vcan):
    from hal.bus import BusConfig, open_bus
    from hal.endpoint import Endpoint
    from hal.devices import BenchMaster

    cfg = BusConfig(interface="socketcan", channel="vcan0")
    tx, rx = open_bus(cfg), open_bus(cfg)
    try:
        ep = Endpoint(rx)
        master = BenchMaster(ep, PROTOCOL)
        assert ep.install_filters()
        # a frame the master receives (HANDLE_STATE, 12 bytes, CAN FD with BRS) passes ...
        state = PROTOCOL.HANDLE_STATE.encode(0, 0.1, 0.2, 0.3)
        tx.send(can.Message(arbitration_id=0x1A0, data=state, is_extended_id=False, is_fd=True,
                            bitrate_switch=True))
        # ... one it does not (its own JOINT_CMD, an unknown id) is dropped by the kernel
        tx.send(can.Message(arbitration_id=0x100, data=PROTOCOL.JOINT_CMD.encode(0, 0.0),
                            is_extended_id=False, is_fd=True, bitrate_switch=True))
        tx.send(can.Message(arbitration_id=0x555, data=b"\x00" * 8, is_extended_id=False))
        got = [rx.recv(1.0)]
        got.append(rx.recv(0.3))
        assert got[0] is not None and got[0].arbitration_id == 0x1A0
        assert got[0].is_fd and got[0].bitrate_switch and len(got[0].data) == 12
        assert got[1] is None
        assert master.handle.rx_state.accept(got[0]).name == "OK"
        assert master.handle.state.position == pytest.approx(0.1)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_error_frames_are_counted_and_do_not_disturb_the_loop(tmp_path, nodes):
    nodes("--node", "all", "--operator", "step", "--sync-timeout", "5")
    proc = subprocess.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "1.5", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bus = can.Bus(interface="socketcan", channel="vcan0", fd=True)
    try:
        sent = 0
        t_end = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < t_end:
            # CAN_ERR_BUSERROR / protocol violation, as a controller reports them
            bus.send(can.Message(arbitration_id=0x88, is_error_frame=True, data=b"\x00" * 8,
                                 is_extended_id=False))
            sent += 1
            time.sleep(0.005)
        out, err = proc.communicate(timeout=60)
    finally:
        bus.shutdown()
    assert proc.returncode == 0, err
    s = json.loads(out)
    assert sent > 5
    assert s["link"]["error_frames"] > 0
    assert s["missing_inputs"] == 0 and s["stop_reason"] is None and s["cycles"] == 1500


def test_log_of_a_run_over_vcan(tmp_path, nodes):
    nodes("--node", "all", "--operator", "step", "--sync-timeout", "5")
    log = tmp_path / "run.blf"
    out, s = dyrac_run(tmp_path, "--clock", "lockstep", "--duration", "0.5", "--log", str(log))
    assert out.returncode == 0, out.stderr
    frames = list(can.LogReader(str(log)))
    assert len(frames) == s["link"]["logged_frames"] > 500 * 7
    ids = {f.arbitration_id for f in frames}
    assert {0x80, 0x100, 0x110, 0x120, 0x180, 0x190, 0x1A0} <= ids
    for f in frames:
        PROTOCOL.by_id[f.arbitration_id].decode(bytes(f.data))


def listen_status(bus: can.BusABC, frame_id: int, until: float,
                  stop_on: NodeState | None = None) -> list[tuple[float, NodeState, Fault]]:
    codec = PROTOCOL.by_id[frame_id]
    seen = []
    while time.monotonic() < until:
        m = bus.recv(0.05)
        if m is not None and m.arbitration_id == frame_id:
            state, faults = codec.decode(bytes(m.data))
            seen.append((time.monotonic(), NodeState(state), Fault(faults)))
            if state == stop_on:
                break
    return seen


def test_killed_node_the_loop_halts_and_says_why(tmp_path, nodes):
    act = nodes("--node", "actuator", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "hold", "--sync-timeout", "5")
    proc = subprocess.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "60", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    act.proc.send_signal(signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    s = json.loads(out)
    assert "feedback stale" in s["stop_reason"] and "JOINT_STATE" in s["stop_reason"]
    assert "STIFF_STATE" in s["stop_reason"] and "HANDLE_STATE" not in s["stop_reason"]
    assert "stopped: feedback stale" in err
    assert s["cycles"] < 60000


def test_killed_loop_the_node_goes_to_its_safe_state(tmp_path, nodes):
    nodes("--node", "all", "--operator", "step", "--sync-timeout", "0.05")
    listener = can.Bus(interface="socketcan", channel="vcan0", fd=True,
                       can_filters=[{"can_id": 0x702, "can_mask": 0x7FF, "extended": False}])
    proc = subprocess.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        enabled = listen_status(listener, 0x702, time.monotonic() + 30.0, stop_on=NodeState.ENABLED)
        assert any(s == NodeState.ENABLED for _, s, _ in enabled)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        t_kill = time.monotonic()
        after = listen_status(listener, 0x702, t_kill + 2.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.shutdown()
    faults = [(t, f) for t, s, f in after if s == NodeState.FAULT]
    assert faults, after[:5]
    assert Fault.SYNC_LOST in faults[0][1]
    # the node keeps telling its safe state without a loop (idle heartbeat)
    assert len(faults) >= 5
