"""The passive monitor: decodes a live bus or a log, its recording read back against the trace."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import can
import numpy as np
import pytest

from dyrac.dbc import load_protocol
from dyrac.harness.rig import SimRig
from dyrac.cli.main import main
from dyrac.harness.config import load_config
from dyrac.loop.trace import Trace, read_csv
from dyrac.telemetry import paths
from dyrac.telemetry.monitor import BusMonitor, monitor_bus
from dyrac.telemetry.sinks import Sinks
from dyrac.telemetry.readback import Recording
from dyrac.telemetry.recording import close_recording, open_recording

from . import forkserver

PROTOCOL = load_protocol()
DYRAC = [sys.executable, "-m", "dyrac.cli.main"]


class ReadOnlyBus:
    """A bus wrapper whose send fails the test: the monitor must only ever receive."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self.recv = bus.recv

    def send(self, *a, **k):  # pragma: no cover - reaching it is the failure
        raise AssertionError("the monitor sent a frame")


def rig_on_virtual(seconds: float, mode: str = "A", operator: str = "step"):
    cfg = load_config(overrides={"bus.interface": "virtual", "operator.profile": operator})
    rig = SimRig(cfg)
    return cfg, rig, rig.buses[0].channel_id


def check_against_trace(rec: Recording, trace: Trace, cycles: int) -> None:
    d = trace.as_dict()
    pairs = [("JOINT_STATE", "ToolPos", "tool_pos"), ("JOINT_STATE", "MotorPos", "joint_pos"),
             ("JOINT_STATE", "ToolVel", "tool_vel"), ("JOINT_STATE", "SpringTorque", "spring_torque"),
             ("HANDLE_STATE", "Pos", "handle_pos"), ("HANDLE_STATE", "Vel", "handle_vel"),
             ("HANDLE_STATE", "Torque", "handle_torque"), ("STIFF_STATE", "K", "k"),
             ("STIFF_STATE", "B", "b")]
    for message, signal_name, column in pairs:
        t, v = rec.scalars(paths.signal_path(message, signal_name))
        k = np.round(t / 0.001).astype(int)
        # one state frame per SYNC, at the SYNC's bench time, the run's then the stop's
        assert np.array_equal(k[:cycles], np.arange(cycles)), message
        # the loop's trace holds the same decoded values, cycle for cycle
        assert np.array_equal(v[:cycles], d[column]), (message, signal_name)
    # commands: the trace holds them before encoding, the frame after (DBC scale)
    for message, signal_name, column, scale in [("JOINT_CMD", "PosSet", "joint_pos_set", 1e-6),
                                                ("HANDLE_CMD", "TorqueCmd", "handle_torque_cmd", 1e-3),
                                                ("STIFF_CMD", "KSet", "k_set", 0.01)]:
        t, v = rec.scalars(paths.signal_path(message, signal_name))
        k = np.round(t / 0.001).astype(int)
        assert np.array_equal(k[:cycles], np.arange(cycles))
        assert np.allclose(v[:cycles], np.clip(d[column], -30, 150), rtol=0, atol=scale / 2 + 1e-12)


@pytest.mark.slow
def test_live_monitor_beside_a_running_bench(tmp_path):
    seconds = 1.0
    cfg, rig, channel = rig_on_virtual(seconds)
    path = tmp_path / "monitor.rrd"
    rec = open_recording(Sinks(rrd=path), app_id="dyrac-monitor")
    monitor = BusMonitor(PROTOCOL, rec)
    listen = can.Bus(interface="virtual", channel=channel)
    endpoints = (rig.master.endpoint, rig.actuator.endpoint, rig.handle.endpoint)
    booted = sum(ep.stats.tx_frames for ep in endpoints)  # the identities the nodes sent at boot
    stop = threading.Event()
    th = threading.Thread(target=monitor_bus, args=(monitor, ReadOnlyBus(listen), stop.is_set),
                          kwargs={"interval": 0.05}, daemon=True)
    th.start()
    trace = Trace()
    try:
        with rig:
            result = rig.run(cfg, seconds, trace=trace)
            sent = sum(ep.stats.tx_frames for ep in endpoints) - booted
        deadline = time.monotonic() + 30
        while monitor.frames < sent and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stop.set()
        th.join(10)
        listen.shutdown()
        close_recording(rec)
    assert not th.is_alive()
    assert result.stop_reason is None and result.cycles == 1000
    s = monitor.summary()
    assert s["frames"] == sent  # every frame any node sent, nothing sent by the monitor
    assert all(v == 0 for v in s["errors"].values()), s["errors"]
    syncs = s["messages"]["SYNC"]["valid"]
    assert syncs >= result.cycles and s["messages"]["JOINT_STATE"]["valid"] == syncs
    r = Recording(path)
    assert r.rows(paths.signal_path("SYNC", "Cycle")) == syncs
    check_against_trace(r, trace, result.cycles)
    # node states as events, the lifecycle seen on the bus
    _, texts = r.texts(paths.EVENTS)
    assert "actuator ENABLED" in texts and "handle ENABLED" in texts
    _, states = r.column(paths.state_path("actuator"), "StateChange:state")
    assert [x[0] for x in states] == ["DISABLED", "READY", "ENABLED", "DISABLED"]
    _, fps = r.scalar_batches(paths.BUS_RX_FPS)
    assert fps.shape[1] == len(PROTOCOL.messages)


def write_log(path, seconds: float = 0.6):
    """A frame log of a bench run, written here with python-can's writer (by extension)."""
    cfg, rig, channel = rig_on_virtual(seconds, operator="strike")
    listen = can.Bus(interface="virtual", channel=channel)
    trace = Trace()
    with rig:
        result = rig.run(cfg, seconds, trace=trace)
    frames = []
    msg = listen.recv(0)
    while msg is not None:
        frames.append(msg)
        msg = listen.recv(0)
    listen.shutdown()
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)
    return trace, result, frames


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
@pytest.mark.slow
def test_monitor_reads_a_log_file_through_the_cli(tmp_path, capsys, suffix):
    log = tmp_path / f"run{suffix}"
    trace, result, frames = write_log(log)
    rrd = tmp_path / "log.rrd"
    assert main(["monitor", "--log", str(log), "--rrd", str(rrd), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == len(frames)
    assert all(v == 0 for v in s["errors"].values())
    check_against_trace(Recording(rrd), trace, result.cycles)


@pytest.mark.slow
def test_health_counts_crc_counter_unknown_and_error_frames(tmp_path):
    path = tmp_path / "bad.rrd"
    rec = open_recording(Sinks(rrd=path), app_id="dyrac-monitor")
    monitor = BusMonitor(PROTOCOL, rec)
    codec = PROTOCOL.JOINT_STATE

    def frame(counter, t, corrupt=False, arbitration_id=codec.frame_id):
        data = bytearray(codec.encode(counter, 0.1, 0.2, 0.5, 1.0))
        if corrupt:
            data[5] ^= 0xFF
        return can.Message(timestamp=t, arbitration_id=arbitration_id, data=data, is_fd=True,
                           is_extended_id=False)

    sync = PROTOCOL.SYNC
    monitor.feed(can.Message(timestamp=0.0, arbitration_id=sync.frame_id, data=sync.encode(0, 0),
                             is_fd=True, is_extended_id=False))
    # one SYNC only: gaps count in capture time, a period at least CAPTURE_PERIOD_FLOOR
    for ctr, t, bad in [(0, 0.001, False), (1, 0.002, False), (1, 0.003, False),
                        (2, 0.004, True), (9, 0.005, False), (2, 0.006, False),
                        (4, 0.5, False)]:
        monitor.feed(frame(ctr, t, bad))
    monitor.feed(frame(0, 0.51, arbitration_id=0x7AB))
    monitor.feed(can.Message(timestamp=0.52, is_error_frame=True, arbitration_id=0x20000004, data=b""))
    monitor.flush()
    close_recording(rec)
    e = monitor.errors()
    st = monitor.summary()["messages"]["JOINT_STATE"]["e2e"]
    assert st == {"OK": 3, "REPEATED": 1, "ERROR": 1, "WRONG_SEQUENCE": 1, "OK_SOME_LOST": 1}
    # timeouts: JOINT_STATE's 0.494 s gap, and SYNC silent since 0 while the bus went on to 0.52 s
    assert e == {"crc_errors": 1, "counter_errors": 2, "lost_frames": 1, "timeouts": 2,
                 "error_frames": 1, "unknown_ids": 1}
    assert monitor.summary()["messages"]["SYNC"]["timeouts"] == 1
    r = Recording(path)
    # refused frames are not decoded: 4 applied of 7, every one has its E2E status row
    assert r.rows(paths.signal_path("JOINT_STATE", "ToolPos")) == 4
    # each frame's E2E status as a label where it changes (OK, OK, REPEATED, ERROR, ...)
    _, status = r.column(paths.e2e_path("JOINT_STATE"), "StateChange:state")
    assert [x[0] for x in status] == ["OK", "REPEATED", "ERROR", "WRONG_SEQUENCE", "OK", "OK_SOME_LOST"]
    _, errors = r.scalar_batches(paths.BUS_ERRORS)
    assert list(errors[-1]) == [1, 2, 1, 2, 1, 1]


@pytest.mark.slow
def test_monitor_process_ends_on_duration_and_on_signals(tmp_path):
    ch = f"mon-{os.getpid()}"
    out = subprocess.run(DYRAC + ["monitor", "--interface", "virtual", "--channel", ch,
                                  "--duration", "0.3", "--json"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["frames"] == 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        rrd = tmp_path / f"sig{int(sig)}.rrd"
        proc = subprocess.Popen(DYRAC + ["monitor", "--interface", "virtual", "--channel", ch,
                                         "--rrd", str(rrd), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stderr.readline()
            assert "listening on virtual" in line, line + proc.stderr.read()
            proc.send_signal(sig)
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 128 + sig, stderr  # 143 SIGTERM, 130 SIGINT
        s = json.loads(stdout)
        assert s["frames"] == 0 and s["interrupted"] is True
        assert s["stop_reason"] == f"interrupted ({signal.Signals(sig).name})"
        assert len(Recording(rrd).recordings) == 1  # the file was closed properly


def test_monitor_usage_errors(capsys, tmp_path, no_can_config_files):
    for argv, text in [(["monitor"], "no CAN interface: give -i/--interface"),
                       (["monitor", "--interface", "virtual"], "interface virtual needs a channel"),
                       (["monitor", "--interface", "virtual", "--channel", "x", "--log", "a.asc"],
                        "not both"),
                       (["monitor", "--log", str(tmp_path / "none.asc")], "no such log file")]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("dyrac monitor: error: ") and text in err, err


@pytest.mark.vcan
def test_monitor_watches_a_run_in_other_processes_over_vcan(vcan, tmp_path):
    """`dyrac sim-ecu` and `dyrac run` as processes on vcan0, `dyrac monitor` as a third."""
    rrd, csv, run_rrd = tmp_path / "mon.rrd", tmp_path / "run.csv", tmp_path / "run.rrd"
    mon = forkserver.Popen(DYRAC + ["monitor", "--interface", "socketcan", "--channel", vcan,
                                    "--rrd", str(rrd), "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # a guest kernel is not real time: a generous SYNC timeout, as the vcan tier uses
    ecu = forkserver.Popen(DYRAC + ["sim-ecu", "--interface", "socketcan", "--channel", vcan,
                                    "--relaxed-timing", "--sync-timeout", "5"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening" in mon.stderr.readline()
        line = ecu.stderr.readline()
        assert line.startswith("dyrac sim-ecu: ") and ": error:" not in line, line
        run = forkserver.run(DYRAC + ["run", "--interface", "socketcan", "--channel", vcan,
                                      "--clock", "lockstep", "--duration", "1.0", "--mode", "H",
                                      "--trace", str(csv), "--rrd", str(run_rrd)],
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr
    finally:
        # on SIGTERM the monitor still takes every frame queued in its socket
        try:
            forkserver.end(ecu)
        finally:
            stdout, stderr = forkserver.end(mon)
    assert mon.returncode == 143, stderr  # ended by SIGTERM
    s = json.loads(stdout)
    assert s["errors"]["crc_errors"] == 0 and s["errors"]["unknown_ids"] == 0
    d = read_csv(csv)
    r = Recording(rrd)
    t, v = r.scalars(paths.signal_path("JOINT_STATE", "ToolPos"))
    by_cycle = dict(zip(np.round(t / 0.001).astype(int), v))
    # lockstep waits for every input: every cycle of the trace is complete, and the monitor
    # decoded the same frames
    fresh = d["missing"] == 0
    assert fresh.all()
    cycles = d["cycle"][fresh].astype(int)
    absent = [int(c) for c in cycles if c not in by_cycle]
    assert not absent, (len(absent), absent[:20], s)
    assert np.allclose([by_cycle[c] for c in cycles], d["tool_pos"][fresh], rtol=0, atol=1e-9)
    # `dyrac run --rrd`: the loop's own recording, on the same bench-time timeline
    run_t, run_v = Recording(run_rrd).scalars(paths.trace_path("tool_pos"))
    assert len(run_t) == len(d["cycle"])
    k = np.round(run_t / 0.001).astype(int)
    assert np.array_equal(k, d["cycle"].astype(int))
    assert np.allclose(run_v, d["tool_pos"], rtol=0, atol=1e-12)  # the CSV holds 10 digits


@pytest.mark.slow
def test_monitor_shows_enumerations_statuses_and_identities_as_labels(tmp_path):
    log, rrd = tmp_path / "run.blf", tmp_path / "bus.rrd"
    cfg = load_config(overrides={"operator.profile": "step"})
    with SimRig(cfg, log=str(log)) as rig:
        rig.run(cfg, 0.3)
    assert main(["monitor", "--log", str(log), "--rrd", str(rrd)]) == 0
    r = Recording(rrd)
    _, commands = r.column(paths.signal_path("NODE_CTRL", "Command"), "StateChange:state")
    assert {"CONFIGURE", "ENABLE", "DISABLE"} <= {c[0] for c in commands}
    _, state = r.column(paths.signal_path("ACTUATOR_STATUS", "State"), "StateChange:state")
    assert [s[0] for s in state] == ["DISABLED", "READY", "ENABLED", "DISABLED"]
    # sent at boot, before the first SYNC: on the capture timeline only
    _, ident = r.column(paths.signal_path("ACTUATOR_IDENTITY", "identity"), "StateChange:state",
                        paths.CAPTURE_TIMELINE)
    assert ident == [[f"{PROTOCOL.identity.major}.{PROTOCOL.identity.minor} "
                      f"#{PROTOCOL.identity.dbc_hash:08x} firmware 1"]]
    # no enumeration, version or hash is plotted as a number
    for message, signal_name in [("NODE_CTRL", "Command"), ("ACTUATOR_STATUS", "State"),
                                 ("ACTUATOR_STATUS", "Faults"), ("ACTUATOR_IDENTITY", "DbcHash"),
                                 ("ACTUATOR_IDENTITY", "ProtocolMajor"), ("ENV_CFG", "WallEnable")]:
        for timeline in (paths.TIMELINE, paths.CAPTURE_TIMELINE):
            t, _ = r.scalars(paths.signal_path(message, signal_name), timeline)
            assert len(t) == 0, (message, signal_name)
    _, wall = r.column(paths.signal_path("ENV_CFG", "WallEnable"), "StateChange:state")
    assert wall == [["OFF"]]
    assert r.rows(paths.signal_path("JOINT_STATE", "ToolPos")) > 200  # quantities still plotted
    guide = r.static_value(paths.GUIDE, "TextDocument:text")
    assert "JOINT_STATE (rad)" in (guide[0] if isinstance(guide, list) else guide)
