"""Real-time settings of a run, and the hand-off of telemetry and frame log to another process."""

from __future__ import annotations

import gc
import json
import os
import threading

import can
import numpy as np
import pytest

from dyrac.cli.main import main
from dyrac.hal.bus import BusConfig, open_bus
from dyrac.harness.config import ConfigError, load_config
from dyrac.harness.realtime import RealtimePhase, RealtimeSettings, parse_cpus, settings_from
from dyrac.harness.rig import SimRig
from dyrac.loop.trace import Trace
from dyrac.telemetry import paths
from dyrac.telemetry.offload import SLOT, HEADER, Offload, OffloadTargets, RingWriter
from dyrac.telemetry.readback import Recording

from .helpers import channel, serve_nodes


def test_cpu_lists():
    assert parse_cpus("1") == (1,) and parse_cpus("0-2") == (0, 1, 2) and parse_cpus("3,0-1") == (0, 1, 3)
    for bad in ("", "a", "1-", "2-1", "1,,2", "-1"):
        with pytest.raises(ValueError):
            parse_cpus(bad)
    with pytest.raises(ConfigError, match="realtime.cpus"):
        settings_from(load_config(None, {"realtime.cpus": "x"}))


def test_phase_applies_and_restores_or_warns_in_one_line():
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled())
    s = RealtimeSettings(priority=1, cpus=(min(os.sched_getaffinity(0)),), lock_memory=False, freeze_gc=True)
    with RealtimePhase(s) as ph:
        assert not gc.isenabled()
        assert os.sched_getaffinity(0) == {s.cpus[0]}
        if ph.warnings:  # no privilege here: one line that says so, and normal scheduling in effect
            assert len(ph.warnings) == 1 and "SCHED_FIFO priority 1 not applied" in ph.warnings[0]
            assert ph.in_effect["scheduler"] == "SCHED_OTHER"
        else:
            assert ph.in_effect["scheduler"] == "SCHED_FIFO 1"
            assert os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled()) == before


def test_a_cpu_that_does_not_exist_is_a_warning_not_an_error():
    with RealtimePhase(RealtimeSettings(cpus=(4095,), freeze_gc=False)) as ph:
        assert len(ph.warnings) == 1 and ph.warnings[0].startswith("CPU affinity 4095 not applied")


def test_the_ring_never_waits_it_drops_and_counts():
    buf = memoryview(bytearray(HEADER + 4 * SLOT))
    ring = RingWriter(buf, 4)
    row = tuple(float(i) for i in range(17))
    for _ in range(10):
        ring.row(row, 0.0)
    assert ring.rows == 4 and ring.dropped_rows == 6
    buf[8:16] = (2).to_bytes(8, "little")  # the consumer took two
    ring.row(row, 0.0)
    ring.frame(can.Message(arbitration_id=0x100, data=b"\x01" * 7, is_fd=True))
    ring.frame(can.Message(arbitration_id=0x100, data=b"\x01" * 7, is_fd=True))
    assert ring.rows == 5 and ring.frames == 1 and ring.dropped_frames == 1


def _run_offloaded(tmp_path, targets: OffloadTargets, slots: int, seconds: float = 0.5):
    cfg = load_config(None, {"operator.profile": "step"})
    trace = Trace()
    with SimRig(cfg) as rig:
        tap = open_bus(BusConfig(interface="inproc", channel=rig.buses[0]._channel_name))
        off = Offload(targets, slots=slots, tap=tap)
        off.wait_ready()
        res = rig.run(cfg, seconds, trace=trace, listeners=[off])
        stats = off.finish()
    return res, trace, stats


@pytest.mark.slow
def test_telemetry_and_log_in_another_process_hold_every_cycle_and_frame(tmp_path):
    rrd, blf = tmp_path / "r.rrd", tmp_path / "r.blf"
    res, trace, st = _run_offloaded(tmp_path, OffloadTargets(rrd=str(rrd), log=str(blf)), 65536)
    assert st.error == "" and st.dropped_rows == st.dropped_frames == 0
    assert st.consumed_rows == res.cycles == trace.rows
    frames = list(can.LogReader(str(blf)))
    assert len(frames) == st.frames == st.logged_frames > 7 * res.cycles - 10
    t, v = Recording(rrd).scalars(paths.trace_path("handle_pos"))
    assert len(t) == res.cycles and np.array_equal(v, trace.as_dict()["handle_pos"])


@pytest.mark.slow
def test_a_consumer_that_falls_behind_costs_drops_never_a_wait(tmp_path):
    # a 64-slot ring and a consumer that sleeps 50 ms per batch: the loop does not wait for it
    res, trace, st = _run_offloaded(tmp_path, OffloadTargets(rrd=str(tmp_path / "s.rrd"), slow=0.05,
                                                             interval=0.0), 64, seconds=1.0)
    assert res.cycles == 1000 and res.stop_reason is None
    assert st.dropped_rows > 0 and st.consumed_rows + st.dropped_rows == res.cycles


@pytest.mark.slow
def test_run_realtime_with_settings_and_offloaded_outputs(tmp_path, capsys):
    ch = channel("rt")
    cfg = load_config(None, {"bus.interface": "virtual", "bus.channel": ch})
    conf = tmp_path / "c.toml"
    conf.write_text("[loop]\nstale_cycles = 10000\n[safety]\nrelaxed_timing = true\n")  # node threads share this interpreter's lock
    stop = threading.Event()
    _, th, _ = serve_nodes(cfg, stop)
    blf = tmp_path / "run.blf"
    try:
        code = main(["run", "--interface", "virtual", "--channel", ch, "--duration", "0.3", "--json",
                     "--config", str(conf), "--cpus", str(min(os.sched_getaffinity(0))),
                     "--log", str(blf), "--rrd", str(tmp_path / "run.rrd")])
    finally:
        stop.set()
        th.join()
    assert code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["realtime"]["gc"] == "frozen and disabled" and s["realtime"]["cpus"] == [min(os.sched_getaffinity(0))]
    tp = s["telemetry_process"]
    assert tp["consumed_rows"] == s["cycles"] == 300 and tp["dropped_rows"] == 0
    assert len(list(can.LogReader(str(blf)))) == tp["logged_frames"] > 0


@pytest.mark.parametrize("args, needle", [
    (["--rt-priority", "100"], "--rt-priority must be a SCHED_FIFO priority, from 0 to 99"),
    (["--cpus", "0-100000000"], "CPU numbers are 0 to 1023"),
    (["--cpus", "1-0"], "realtime.cpus"),
    (["--log", "x.unknown"], "unknown log format"),
    (["--rrd", "/nonexistent/x.rrd"], "does not exist"),
])
def test_run_bad_realtime_input_is_one_line_exit_2(capsys, args, needle):
    assert main(["run", "--interface", "virtual", "--channel", channel("rt"), "--duration", "0.1", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
