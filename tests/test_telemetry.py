"""Rerun recordings of a run, read back with the Rerun SDK: entities, row counts, values."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dyrac.harness.rig import BusRig, SimRig
from dyrac.cli.main import main
from dyrac.harness.config import load_config
from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import COLUMNS, Trace, read_csv
from dyrac.telemetry import paths
from dyrac.telemetry.labels import E2E_COLORS, STATE_COLORS
from dyrac.telemetry.sinks import Sinks
from dyrac.telemetry.readback import Recording
from dyrac.telemetry.session import RunTelemetry
from dyrac.telemetry.taskview import CURSOR_RADIUS, BOX_HALF_SIZE

from .helpers import channel, serve_nodes

TRACED = [c for c in COLUMNS if c != "t"]


def sim_with_telemetry(tmp_path, interval, seconds=1.5, operator="step", **over):
    o = {"operator.profile": operator}
    o.update(over)
    cfg = load_config(overrides=o)
    path = tmp_path / "run.rrd"
    tele = RunTelemetry(Sinks(rrd=path), interval=interval)
    tele.show_sim_task(cfg)
    trace = Trace()
    with SimRig(cfg) as rig:
        result = rig.run(cfg, seconds, trace=trace, listeners=[tele.listener])
    tele.finish(result)
    return Recording(path), trace, result, tele


@pytest.mark.parametrize("interval", [None, 0.02])
@pytest.mark.slow
def test_recording_holds_every_trace_column_row_for_row(tmp_path, interval):
    rec, trace, result, tele = sim_with_telemetry(tmp_path, interval)
    assert result.stop_reason is None and result.cycles == 1500
    if interval is not None:
        assert tele.consumer.batches >= 2  # the thread sent while the loop ran, then the rest
    assert len(rec.recordings) == 1 and len(rec.blueprints) == 1
    d = trace.as_dict()
    for col in TRACED:
        t, v = rec.scalars(paths.trace_path(col))
        assert len(t) == result.cycles, col
        assert np.array_equal(v, d[col]), col
        # one timeline: bench time, cycle * period, exactly
        assert np.allclose(t, d["t"], rtol=0, atol=1e-12), col
    assert rec.static_value(paths.trace_path("tool_pos"), "SeriesLines:names") == ["tool_pos"]


@pytest.mark.slow
def test_events_states_timing_and_bus_health(tmp_path):
    rec, trace, result, _ = sim_with_telemetry(tmp_path, None, seconds=1.0)
    t, texts = rec.texts(paths.EVENTS)
    assert texts[0].startswith("mode A") and t[0] == 0.0
    assert texts[-1].startswith("run ended after 1000 cycles")
    for node in ("actuator", "handle"):
        st_t, states = rec.column(paths.state_path(node), "StateChange:state")
        states = [s[0] for s in states]
        # the lifecycle as the loop saw it on the bus, then the end-of-run disable
        assert states == ["DISABLED", "READY", "ENABLED", "DISABLED"], states
        assert st_t[0] == 0.0 and st_t[2] < 0.02 and st_t[3] == pytest.approx(1.0)
        assert f"{node} ENABLED" in texts
    _, mode = rec.column(paths.state_path("mode"), "StateChange:state")
    assert mode == [["A (self-adapting impedance)"]]
    # each label in its state's colour: FAULT red, ENABLED green (the lanes' static configuration)
    values = rec.static_value(paths.state_path("actuator"), "StateConfiguration:values")
    colors = rec.static_value(paths.state_path("actuator"), "StateConfiguration:colors")
    assert dict(zip(values, colors))["ENABLED"] == STATE_COLORS["ENABLED"]
    # lockstep: no wall-clock deadlines, so no per-cycle period or lateness, and a note saying so
    assert rec.rows(paths.TIMING_PERIOD) == 0 and rec.rows(paths.TIMING_LATENESS) == 0
    note = rec.static_value(paths.TIMING_CLOCK, "TextDocument:text")
    assert "Lockstep: no wall-clock timing" in (note[0] if isinstance(note, list) else note)
    # the health series over time: one row per 50 ms of bench time, not one at the end
    names = rec.static_value(paths.BUS_RX_FPS, "SeriesLines:names")
    t, fps = rec.scalar_batches(paths.BUS_RX_FPS)
    assert len(t) == 20 and np.allclose(t, np.arange(1, 21) * 0.05 - 0.001)
    st, speed = rec.scalars(paths.TIMING_SPEED)
    assert len(st) == 19 and np.all(speed > 0)
    by_name = dict(zip(names, fps[-1]))
    assert by_name["JOINT_STATE"] == pytest.approx(1000, rel=0.01)
    assert by_name["HANDLE_STATE"] == pytest.approx(1000, rel=0.01)
    assert by_name["ACTUATOR_STATUS"] == pytest.approx(100, rel=0.1)
    tx_names = rec.static_value(paths.BUS_TX_FPS, "SeriesLines:names")
    _, tx = rec.scalar_batches(paths.BUS_TX_FPS)
    assert dict(zip(tx_names, tx[-1]))["SYNC"] == pytest.approx(1000, rel=0.01)
    _, errors = rec.scalar_batches(paths.BUS_ERRORS)
    assert rec.static_value(paths.BUS_ERRORS, "SeriesLines:names") == list(paths.ERROR_SERIES)
    assert np.all(errors == 0)
    # every received message's E2E status, a label: all OK in a clean run
    for name in ("JOINT_STATE", "STIFF_STATE", "HANDLE_STATE", "ACTUATOR_STATUS"):
        _, labels = rec.column(paths.e2e_path(name), "StateChange:state")
        assert labels == [["OK"]], name


@pytest.mark.slow
def test_task_view_cursor_ring_and_lines(tmp_path):
    rec, trace, result, _ = sim_with_telemetry(tmp_path, None, seconds=1.2)
    d = trace.as_dict()
    t, pos = rec.column(paths.TASK_CURSOR, "Points2D:positions")
    step = 10  # 100 Hz screen, 1 kHz loop
    assert len(t) == result.cycles // step
    xy = np.array([p[0] for p in pos])
    # screen y points down; 2-D positions are float32 in Rerun
    assert np.allclose(xy[:, 1], -d["tool_pos"][::step], rtol=0, atol=1e-7)
    assert np.all(xy[:, 0] == 0)
    assert rec.static_value(paths.TASK_CURSOR, "Points2D:radii") == [pytest.approx(CURSOR_RADIUS)]
    # the ring: at the start position, then at the step's target when it jumps (0.5 s)
    rt, strips = rec.column(paths.TASK_RING, "LineStrips2D:strips")
    assert list(rt) == [0.0, 0.5]
    centre = np.mean(np.array(strips[1][0])[:-1], axis=0)
    assert centre == pytest.approx([0.0, -0.3], abs=1e-6)
    _, instruction = rec.texts(paths.TASK_INSTRUCTION, "TextDocument:text")
    assert instruction == ["Follow the target!"]
    rt, result_line = rec.texts(paths.TASK_RESULT, "TextDocument:text")
    assert rt[0] == pytest.approx(1.2) and "target +0.300 rad" in result_line[0]
    assert rec.static[paths.TASK_SCREEN]


@pytest.mark.slow
def test_dynamic_task_shows_the_box_at_the_wall(tmp_path):
    rec, trace, result, _ = sim_with_telemetry(tmp_path, None, seconds=1.5, operator="strike",
                                               **{"environment.wall_enabled": True,
                                                  "environment.wall_position": 0.3})
    t, centres = rec.column(paths.TASK_BOX, "Boxes2D:centers")
    assert list(t) == [0.0]
    # the box's lower edge one cursor radius above the wall: cursor touches it at contact
    lower = -(centres[0][0][1]) - BOX_HALF_SIZE[1]
    assert lower == pytest.approx(0.3 + CURSOR_RADIUS)
    _, line = rec.texts(paths.TASK_RESULT, "TextDocument:text")
    assert line[0].startswith("hit: peak tool velocity")


@pytest.mark.slow
def test_cli_sim_rrd_matches_its_trace_csv(tmp_path):
    rrd, csv = tmp_path / "sim.rrd", tmp_path / "sim.csv"
    assert main(["sim", "--duration", "0.8", "--mode", "L", "--rrd", str(rrd), "--trace", str(csv)]) == 0
    d = read_csv(csv)
    rec = Recording(rrd)
    for col in TRACED:
        _, v = rec.scalars(paths.trace_path(col))
        assert len(v) == len(d[col]) == 800
        assert np.allclose(v, d[col], rtol=1e-9, atol=1e-12), col
    _, mode = rec.column(paths.state_path("mode"), "StateChange:state")
    assert mode == [["L (low impedance)"]]


@pytest.mark.slow
def test_real_time_run_records_period_and_lateness_per_cycle(tmp_path):
    # `dyrac run`'s path: the loop on the real-time clock against node threads on the
    # virtual bus, the consumer thread sending while it runs. Node threads share the GIL
    # with the loop here, so inputs may come late; staleness is not the point.
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("tele-rt"),
                                 "loop.read_timeout_realtime": 0.0008, "loop.stale_cycles": 10000,
                                 "safety.relaxed_timing": True,
                                 "operator.profile": "step"})
    stop = threading.Event()
    _, th, _ = serve_nodes(cfg, stop)
    path = tmp_path / "rt.rrd"
    tele = RunTelemetry(Sinks(rrd=path), interval=0.05, realtime=True)
    captured = {}

    class Clock(LoopListener):  # another listener, beside telemetry
        def on_start(self, loop):
            captured["clock"] = loop.clock

    trace = Trace()
    try:
        with BusRig(cfg, realtime=True) as rig:
            result = rig.run(cfg, 0.4, trace=trace, listeners=[Clock(), tele.listener])
    finally:
        tele.finish(None)
        stop.set()
        th.join(5)
    assert result.cycles == 400 and tele.consumer.batches >= 3
    rec = Recording(path)
    assert rec.rows(paths.trace_path("handle_pos")) == 400
    wake = captured["clock"].wake_times()[:400]
    t, lateness = rec.scalars(paths.TIMING_LATENESS)
    assert len(t) == 400
    assert np.allclose(lateness, (wake - np.arange(400) * 0.001) * 1e6)
    _, period = rec.scalars(paths.TIMING_PERIOD)
    assert np.allclose(period[1:], np.diff(wake) * 1e6)
    assert np.all(lateness >= -1e-6)


def test_telemetry_errors_are_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    cases = [
        (["sim", "--rrd", str(tmp_path / "missing" / "x.rrd")], "--rrd: folder"),
        (["sim", "--connect", "http://example"], "is not a Rerun viewer URL"),
        (["sim", "--connect", "rerun+http://127.0.0.1:9/proxy"], "no Rerun viewer is listening"),
        (["sim", "--rrd", str(tmp_path / "x.rrd"), "--telemetry-interval", "0"], "--telemetry-interval"),
    ]
    for argv, text in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("dyrac sim: error: ") and text in err and err.count("\n") == 1, err


def test_viewer_without_a_display_says_so(capsys, monkeypatch):
    import dyrac.telemetry.recording as recording

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(recording, "_listening", lambda host, port, timeout=0.5: False)
    monkeypatch.setattr(recording.sys, "platform", "linux")
    assert main(["sim", "--viewer", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dyrac sim: error: --viewer: no display") and err.count("\n") == 1


@pytest.mark.slow
def test_cli_run_rrd_against_node_threads(tmp_path):
    # `dyrac run --rrd` as a user runs it, the simulated nodes serving in threads on the
    # same virtual channel (the vcan tier does the same across processes)
    ch = channel("tele-run")
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": ch,
                                 "operator.profile": "step"})
    stop = threading.Event()
    _, th, _ = serve_nodes(cfg, stop)
    rrd, csv = tmp_path / "run.rrd", tmp_path / "run.csv"
    try:
        code = main(["run", "--interface", "virtual", "--channel", ch, "--clock", "lockstep",
                     "--duration", "0.6", "--mode", "H", "--rrd", str(rrd), "--trace", str(csv)])
    finally:
        stop.set()
        th.join(5)
    assert code == 0
    d = read_csv(csv)
    rec = Recording(rrd)
    t, v = rec.scalars(paths.trace_path("handle_pos"))
    assert len(t) == 600 and np.allclose(v, d["handle_pos"], rtol=0, atol=1e-12)
    _, mode = rec.column(paths.state_path("mode"), "StateChange:state")
    assert mode == [["H (high impedance)"]]
    _, texts = rec.texts(paths.EVENTS)
    assert "lockstep clock" in texts[0] and texts[-1].startswith("run ended after 600 cycles")


def test_a_faulted_run_shows_its_faults_over_time(tmp_path):
    # every 4th JOINT_STATE frame corrupted from 0.3 s to 0.5 s (the loop refuses them: E2E ERROR),
    # then a set-point blackout from 0.8 s (the actuator faults 10 ms later, the loop halts)
    cfg = load_config(overrides={"operator.profile": "step"})
    path = tmp_path / "fault.rrd"
    tele = RunTelemetry(Sinks(rrd=path), interval=None)
    with SimRig(cfg, faults=["flip:JOINT_STATE@0.3-0.5,every=4", "drop:JOINT_CMD@0.8-inf"]) as rig:
        result = rig.run(cfg, 1.5, listeners=[tele.listener])
    tele.finish(result)
    rec = Recording(path)
    assert result.stop_reason and "FAULT" in result.stop_reason
    t, labels = rec.column(paths.e2e_path("JOINT_STATE"), "StateChange:state")
    labels = [x[0] for x in labels]
    assert labels[:3] == ["OK", "ERROR", "OK"], labels
    assert t[1] == pytest.approx(0.3, abs=0.051) and t[2] == pytest.approx(0.5, abs=0.051)
    # the CRC error count rises during the corruption, not only at the end
    et, errors = rec.scalar_batches(paths.BUS_ERRORS)
    crc = errors[:, paths.ERROR_SERIES.index("crc_errors")]
    assert crc[et < 0.3].max() == 0 and crc[(et > 0.35) & (et < 0.5)].min() > 0
    assert crc[(et > 0.5) & (et < 0.55)].max() == pytest.approx(50, abs=2)  # 200 frames, every 4th
    _, states = rec.column(paths.state_path("actuator"), "StateChange:state")
    assert [s[0] for s in states][-1].startswith("FAULT (SETPOINT_TIMEOUT")
    values = rec.static_value(paths.state_path("actuator"), "StateConfiguration:values")
    colors = rec.static_value(paths.state_path("actuator"), "StateConfiguration:colors")
    fault = [c for v, c in zip(values, colors) if v.startswith("FAULT")]
    assert fault and set(fault) == {STATE_COLORS["FAULT"]}
    assert rec.static_value(paths.e2e_path("JOINT_STATE"), "StateConfiguration:values") == list(E2E_COLORS)
    _, texts = rec.texts(paths.EVENTS)
    _, levels = rec.texts(paths.EVENTS, "TextLog:level")
    events = list(zip(texts, levels))
    assert ("fault injected: actuator: flip:JOINT_STATE@0.3-0.5,every=4", "WARN") in events or \
        any(x.startswith("fault injected:") and "flip:JOINT_STATE" in x for x in texts), texts
    assert any(x.startswith("detected: loop: JOINT_STATE ERROR") for x in texts), texts
    assert any(x.startswith("halt: actuator FAULT") and lv == "ERROR" for x, lv in events), events
    assert texts[-1].startswith("run stopped after")


@pytest.mark.slow
def test_the_real_time_consumer_process_writes_the_same_recording(tmp_path):
    from dyrac.telemetry.offload import Offload, OffloadTargets

    cfg = load_config(None, {"operator.profile": "step"})
    rrd = tmp_path / "rt.rrd"
    trace = Trace()
    with SimRig(cfg, faults=["drop:JOINT_CMD@0.4-inf"]) as rig:
        rig.realtime = True  # the in-process bench paced by the wall clock, as bench_realtime runs it
        off = Offload(OffloadTargets(rrd=str(rrd), name="dyrac run, a test"))
        off.wait_ready()
        result = rig.run(cfg, 0.6, trace=trace, listeners=[off])
        st = off.finish()
    assert st.error == "" and st.dropped_rows == st.dropped_blobs == 0 and st.blobs > 10
    rec = Recording(rrd)
    assert rec.name == "dyrac run, a test" and len(rec.blueprints) == 1
    n = result.cycles
    _, v = rec.scalars(paths.trace_path("tool_pos"))
    assert np.array_equal(v, trace.as_dict()["tool_pos"])
    assert rec.rows(paths.TIMING_LATENESS) == rec.rows(paths.TIMING_PERIOD) == rec.rows(paths.TIMING_OVERRUNS) == n
    t, fps = rec.scalar_batches(paths.BUS_RX_FPS)
    assert len(t) >= n // 50 - 1 and fps.shape[1] == len(rec.static_value(paths.BUS_RX_FPS, "SeriesLines:names"))
    _, states = rec.column(paths.state_path("actuator"), "StateChange:state")
    assert [s[0] for s in states][:3] == ["DISABLED", "READY", "ENABLED"]
    assert [s[0] for s in states][-1].startswith("FAULT")
    _, texts = rec.texts(paths.EVENTS)
    assert texts[0].startswith("mode A") and "real-time clock" in texts[0]
    late_t, late = rec.scalars(paths.TIMING_LATENESS)
    assert np.allclose(late_t, np.arange(n) * 0.001) and np.all(late > -1e-3)
    assert any(x.startswith("fault injected:") for x in texts)
    assert any(x.startswith("halt: ") for x in texts) and texts[-1].startswith("run stopped after")
    _, labels = rec.column(paths.e2e_path("JOINT_STATE"), "StateChange:state")
    assert labels[0] == ["OK"]


def test_frames_per_second_count_frames_not_missing_inputs(tmp_path):
    # a corrupted state frame is still a frame received; the loop's NO_NEW_DATA count is not
    cfg = load_config(overrides={"operator.profile": "hold"})
    path = tmp_path / "flip.rrd"
    tele = RunTelemetry(Sinks(rrd=path), interval=None)
    with SimRig(cfg, faults=["flip:JOINT_STATE@0.1-0.3,every=4"]) as rig:
        result = rig.run(cfg, 0.4, listeners=[tele.listener])
    tele.finish(result)
    rec = Recording(path)
    names = rec.static_value(paths.BUS_RX_FPS, "SeriesLines:names")
    t, fps = rec.scalar_batches(paths.BUS_RX_FPS)
    joint = fps[:, names.index("JOINT_STATE")]
    assert np.allclose(joint, 1000.0), joint


def test_a_packed_health_sample_is_the_sample_packed(monkeypatch):
    """The hand-off packs a sample in one step: the same bytes as a sample object packed."""
    from dyrac.telemetry import health
    from dyrac.telemetry.health import HealthSample, HealthSampler

    cfg = load_config()
    with SimRig(cfg) as rig:
        rig.run(cfg, 0.3)
        ep = rig.master.endpoint
        ep.stats.error_frames, ep.stats.unknown_ids = 3, 5
        sampler = HealthSampler(ep, rig.master.period)
        monkeypatch.setattr(health.time, "perf_counter", lambda: 12.5)
        packed = sampler.take_packed(2**32 + 49)
        assert packed == sampler.take(2**32 + 49).pack()
        back = HealthSample.unpack(packed, sampler.layout)
        assert back.rx == tuple(tuple(rx.e2e.counts) for rx in ep.receivers())
        assert any(sum(c) for c in back.rx) and back.tx[0] > 0
        assert (back.cycle, back.wall, back.error_frames, back.unknown_ids) == (49, 12.5, 3, 5)
