"""The vcan tier: the bench as separate OS processes over a real kernel SocketCAN.

The simulated actuator and handle run as `dyrac sim-ecu` processes, the loop
as `dyrac run`, all on vcan0: the code paths of the bench. Run with
`scripts/vcan-guest .venv/bin/python -m pytest -m vcan` (native vcan where
the host has it, a guest kernel otherwise). Inside a guest, timing is not
real time, so these tests check behaviour; latency belongs to
benchmarks/bench_vcan.py on a native vcan.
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

from . import forkserver

from dyrac.dbc import Fault, NodeState, load_protocol
from dyrac.loop.trace import read_csv

pytestmark = pytest.mark.vcan
DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
PROTOCOL = load_protocol()


class SimEcu:
    """A `dyrac sim-ecu` process, started and ready (its buses are open)."""

    def __init__(self, *args: str, channel: str = "vcan0") -> None:
        self.proc = forkserver.Popen(DYRAC + ["sim-ecu", "--interface", "socketcan", "--channel",
                                              channel, *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._stderr: str | None = None
        line = self.proc.stderr.readline()
        if not line.startswith("dyrac sim-ecu: ") or ": error:" in line:  # its start line, not a refusal
            self.proc.kill()
            raise AssertionError(f"sim-ecu did not start: {line}{self.proc.stderr.read()}")

    def stop(self) -> str:
        if self._stderr is None:  # once: a fixture's clean-up may stop a node a test stopped
            self._stderr = str(forkserver.end(self.proc)[1])
        return self._stderr


def run_watching_boot(cmd: list[str], start, timeout: float = 300) -> subprocess.CompletedProcess:
    """``dyrac conformance ... --watch-boot`` as at a bench: it listens first, and ``start()`` starts
    the node when the suite says so (its prompt, the first line on stderr)."""
    proc = forkserver.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    prompt = proc.stderr.readline()
    if "power on (or start) the" in prompt:
        start()
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, prompt + stderr)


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


def dyrac_run(tmp_path: Path, *args: str, timeout: float = 600) -> tuple[subprocess.CompletedProcess, dict]:
    out = forkserver.run(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0", "--json",
                                  *args], capture_output=True, text=True, timeout=timeout)
    summary = json.loads(out.stdout) if out.stdout.strip().startswith("{") else {}
    return out, summary


@pytest.mark.parametrize("mode", ["H", "L", "A"])
def test_step_in_every_mode_across_processes(tmp_path, nodes, mode):
    nodes("--node", "actuator", "--relaxed-timing", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "step", "--relaxed-timing", "--sync-timeout", "5")
    trace = tmp_path / "t.csv"
    out, s = dyrac_run(tmp_path, "--clock", "lockstep", "--mode", mode, "--duration", "1.5",
                       "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    assert (s["cycles"] == 1500 and s["missing_inputs"] == 0 and s["stop_reason"] is None), \
        s["safety_events"]
    d = read_csv(trace)
    late = d["t"] > 1.2
    assert d["handle_pos"][late] == pytest.approx(0.3, abs=2e-3)
    assert d["joint_pos"][late] == pytest.approx(0.3, abs=5e-3)
    assert abs(np.mean(d["tool_pos"][late]) - 0.3) < 0.05
    accel = (d["t"] > 0.5) & (d["t"] <= 0.525)
    assert np.mean(d["handle_torque_cmd"][accel]) < 0  # feedback resists the motion


def test_lockstep_over_vcan_equals_lockstep_in_process(tmp_path, nodes):
    nodes("--node", "actuator", "--relaxed-timing", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "strike", "--relaxed-timing", "--sync-timeout", "5")
    over_vcan = tmp_path / "vcan.csv"
    out, _ = dyrac_run(tmp_path, "--clock", "lockstep", "--mode", "A", "--duration", "1.2",
                       "--trace", str(over_vcan))
    assert out.returncode == 0, out.stderr
    in_proc = tmp_path / "inproc.csv"
    sim = forkserver.run(DYRAC + ["sim", "--interface", "virtual", "--mode", "A", "--operator",
                                  "strike", "--duration", "1.2", "--trace", str(in_proc)],
                         capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    # identical, to the last digit written
    assert over_vcan.read_text() == in_proc.read_text()


def test_a_few_seconds_of_real_time_over_vcan(tmp_path, nodes):
    cfg = tmp_path / "guest.toml"
    # inside a guest kernel latencies reach tens of ms: keep the run going and report them
    cfg.write_text("[loop]\nstale_cycles = 10000\nread_timeout_realtime = 0.0008\n"
                   "[actuator]\nwatchdog_timeout = 5.0\n[handle]\nwatchdog_timeout = 5.0\n"
                   "[safety]\nrelaxed_timing = true\n")
    nodes("--node", "all", "--operator", "step", "--relaxed-timing", "--sync-timeout", "5", "--config", str(cfg))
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
    from dyrac.hal.bus import BusConfig, open_bus
    from dyrac.hal.endpoint import Endpoint
    from dyrac.hal.devices import BenchMaster

    # vcan1: no other node of the tier talks there, so only the frames sent here arrive
    cfg = BusConfig(interface="socketcan", channel="vcan1")
    tx, rx = open_bus(cfg), open_bus(cfg)
    try:
        ep = Endpoint(rx)
        master = BenchMaster(ep, PROTOCOL)
        assert ep.install_filters()
        # a frame the master receives (HANDLE_STATE, 16 bytes, CAN FD with BRS) passes ...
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
        assert got[0].is_fd and got[0].bitrate_switch and len(got[0].data) == 16
        assert got[1] is None
        assert master.handle.rx_state.accept(got[0]).name == "OK"
        assert master.handle.state.position == pytest.approx(0.1)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_error_frames_are_counted_and_do_not_disturb_the_loop(tmp_path, nodes):
    nodes("--node", "all", "--operator", "step", "--relaxed-timing", "--sync-timeout", "5")
    bus = can.Bus(interface="socketcan", channel="vcan0", fd=True)  # open before the loop starts
    proc = forkserver.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "1.5", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # CAN_ERR_BUSERROR / protocol violation, as a controller reports them
    error = can.Message(arbitration_id=0x88, is_error_frame=True, data=b"\x00" * 8, is_extended_id=False)
    try:
        # the loop's first frame (its IDENTIFY request) says its socket is open: every error
        # frame from then on is queued for it, however late it gets to read it
        t_end = time.monotonic() + 600
        while time.monotonic() < t_end:
            m = bus.recv(0.1)
            if m is not None and m.arbitration_id == PROTOCOL.NODE_CTRL.frame_id:
                break
        sent = 0
        while sent < 3 or proc.poll() is None:
            bus.send(error)
            sent += 1
            time.sleep(0.005)
        out, err = proc.communicate(timeout=600)
    finally:
        bus.shutdown()
        if proc.poll() is None:  # never leave a loop running into the next test
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    s = json.loads(out)
    assert s["link"]["error_frames"] > 0
    assert (s["missing_inputs"] == 0 and s["stop_reason"] is None and s["cycles"] == 1500), \
        s["safety_events"]


def test_log_of_a_run_over_vcan(tmp_path, nodes):
    nodes("--node", "all", "--operator", "step", "--relaxed-timing", "--sync-timeout", "5")
    log = tmp_path / "run.blf"
    out, s = dyrac_run(tmp_path, "--clock", "lockstep", "--duration", "0.5", "--log", str(log))
    assert out.returncode == 0, out.stderr
    frames = list(can.LogReader(str(log)))
    assert len(frames) == s["link"]["logged_frames"]
    per_id: dict[int, int] = {}
    for f in frames:
        PROTOCOL.by_id[f.arbitration_id].decode(bytes(f.data))
        per_id[f.arbitration_id] = per_id.get(f.arbitration_id, 0) + 1
    # every frame the loop sent is there: one SYNC and three commands per cycle, and
    # SYNC's cycle numbers count up without a gap
    cycles = [PROTOCOL.SYNC.decode(bytes(f.data))[0] for f in frames if f.arbitration_id == 0x80]
    assert cycles[:500] == list(range(500))
    assert per_id[0x100] == per_id[0x110] == per_id[0x120] == len(cycles)
    # and every state frame the nodes sent: one per SYNC they stepped on
    if s["missing_inputs"] == 0:
        assert per_id[0x180] >= 500 and per_id[0x190] >= 500 and per_id[0x1A0] >= 500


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
    act = nodes("--node", "actuator", "--relaxed-timing", "--sync-timeout", "5")
    nodes("--node", "handle", "--operator", "hold", "--relaxed-timing", "--sync-timeout", "5")
    # a node silent for 2 s is gone (a live one answers within milliseconds, even in a guest)
    cfg = tmp_path / "silent.toml"
    cfg.write_text("[loop]\nread_timeout_lockstep = 2.0\n")
    listener = can.Bus(interface="socketcan", channel="vcan0", fd=True, can_filters=[
        {"can_id": PROTOCOL.SYNC.frame_id, "can_mask": 0x7FF, "extended": False}])
    proc = forkserver.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "60", "--json", "--config",
                                     str(cfg)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        syncs, t_end = 0, time.monotonic() + 600
        while syncs < 300 and time.monotonic() < t_end:  # mid-run, whatever the machine's load
            syncs += listener.recv(0.1) is not None
        assert syncs == 300, "the loop never ran"
        act.proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=600)
    finally:
        listener.shutdown()
        if proc.poll() is None:  # never leave a loop running into the next test
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    s = json.loads(out)
    # the killed node's inputs name the halt, not the handle's: both, or STIFF_STATE alone when
    # the kill fell between the two frames of one answer (JOINT_STATE's run is then a cycle shorter)
    assert s["stop_reason"] in ("feedback stale: JOINT_STATE, STIFF_STATE missing for 3 cycles",
                                "feedback stale: STIFF_STATE missing for 3 cycles"), s["stop_reason"]
    assert "stopped: feedback stale" in err
    assert 300 <= s["cycles"] < 60000
    assert any(e["detail"] == "actuator silent: no answer to SYNC for 2 s" for e in s["safety_events"])
    assert s["node_states"]["handle"] == "handle DISABLED (no faults)"  # the live one, disabled


IN_GUEST = os.environ.get("DYRAC_VCAN_GUEST") == "1"


def kill_loop_once(nodes_start, sync_timeout: float, popen=forkserver.Popen) -> float | None:
    """Run the loop, SIGKILL it mid-motion; seconds from its last SYNC to the node's FAULT.

    Both instants are kernel receive timestamps of an independent listener socket.
    None if the node faulted before the kill (a stall longer than the sync timeout),
    which says nothing about the reaction to a kill. benchmarks/bench_vcan.py --kills
    measures the latency with the default supervision.
    """
    listener = can.Bus(interface="socketcan", channel="vcan0", fd=True, can_filters=[
        {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x080, 0x702)])
    ecu = nodes_start("--node", "actuator", "--relaxed-timing", "--sync-timeout", str(sync_timeout))
    hdl = nodes_start("--node", "handle", "--operator", "step", "--relaxed-timing", "--sync-timeout", "5")
    proc = popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                          "--clock", "lockstep", "--duration", "60"],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    codec = PROTOCOL.ACTUATOR_STATUS
    try:
        enabled_at = None
        last_sync = None
        syncs_enabled = 0
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            m = listener.recv(0.1)
            if m is not None and m.arbitration_id == 0x080:
                last_sync = m.timestamp
                syncs_enabled += enabled_at is not None
            elif m is not None and m.arbitration_id == 0x702:
                state, _ = codec.decode(bytes(m.data))
                if state == NodeState.ENABLED and enabled_at is None:
                    enabled_at = m.timestamp
                if state == NodeState.FAULT:
                    return None
            if syncs_enabled > 1000:
                break  # mid-motion: the step starts at 0.5 s of bench time
        assert enabled_at is not None, "the actuator never reported ENABLED"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            m = listener.recv(0.1)
            if m is None:
                continue
            if m.arbitration_id == 0x080:
                last_sync = m.timestamp
            elif codec.decode(bytes(m.data))[0] == NodeState.FAULT:
                assert Fault(codec.decode(bytes(m.data))[1]) & Fault.SYNC_LOST
                assert last_sync is not None
                return m.timestamp - last_sync
        raise AssertionError("the actuator never reported FAULT after the loop was killed")
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.shutdown()
        ecu.stop()
        hdl.stop()


def test_killed_loop_the_node_reports_its_safe_state_on_its_own(nodes):
    """SIGKILL of the loop mid-motion: the actuator reports FAULT (SYNC_LOST) without any loop.

    Behaviour, not timing: with a SYNC supervision of 2 s (no stall of a loaded machine
    comes near it) the FAULT comes after the supervision time and never before it. How
    fast it comes with the default 10 ms is a real-time figure: benchmarks/bench_vcan.py
    --kills measures it (25 ms at most on a native vcan).
    """
    timeout = 2.0
    got = kill_loop_once(nodes, timeout)
    assert got is not None, "the actuator faulted before the loop was killed"
    print(f"\nloop killed -> actuator FAULT on the bus after {got * 1e3:.1f} ms (SYNC supervision "
          f"{timeout * 1e3:g} ms{', guest kernel' if IN_GUEST else ''})")
    assert got >= timeout


def test_a_loop_slow_to_start_loses_no_frame_of_the_nodes_heartbeats(nodes):
    """The nodes beat (status frames, 100 Hz each, SYNC being absent) while the loop's bus is
    open and not read for 8 s (a run being set up on a loaded machine): the kernel queues all
    of them, so none is refused for a broken counter sequence (a full queue drops the newest;
    a socket's default queue holds about 290 CAN FD frames here)."""
    from dyrac.harness.config import load_config
    from dyrac.harness.rig import BusRig

    nodes("--node", "all", "--operator", "hold", "--relaxed-timing", "--sync-timeout", "0.05")
    time.sleep(0.5)  # the nodes are beating
    cfg = load_config(overrides={"bus.interface": "socketcan", "bus.channel": "vcan0"})
    with BusRig(cfg, realtime=False) as rig:
        time.sleep(8.0)  # about 1,600 heartbeats arrive unread (fewer on a loaded machine)
        ep = rig.master.endpoint
        ep.poll(0.0)
        time.sleep(0.2)
        ep.poll(0.0)  # and the ones after: their counters follow on
        assert ep.stats.rx_frames >= 350  # more than a default queue holds
        assert ep.refused() == 0, rig.events.as_list()
