"""Every Rerun recording is named for what it holds; RERUN=off runs quietly. Read back with the SDK."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time

import pytest

from dyrac.telemetry.readback import Recording

WHEN = re.compile(r", (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d) UTC$")


def dyrac(*args, env=None):
    return subprocess.run([sys.executable, "-m", "dyrac", *args], capture_output=True, text=True,
                          timeout=120, env=env)


def started_now(name: str) -> bool:
    m = WHEN.search(name)
    if not m:
        return False
    t = time.mktime(time.strptime(m[1], "%Y-%m-%d %H:%M:%S")) - time.timezone
    return abs(t - time.time()) < 120


@pytest.mark.slow
def test_sim_recording_is_named_for_command_mode_operator_and_start(tmp_path):
    rrd = tmp_path / "strike.rrd"
    out = dyrac("sim", "--mode", "L", "--operator", "strike", "--wall", "0.3", "--duration", "0.3",
                "--rrd", str(rrd))
    assert out.returncode == 0, out.stderr
    rec = Recording(rrd)
    assert rec.application_id == "dyrac"
    assert rec.name.startswith("dyrac sim, mode L, operator strike, wall 0.3 rad, lockstep, "), rec.name
    assert started_now(rec.name), rec.name


@pytest.mark.slow
def test_monitor_recording_names_its_source(tmp_path):
    log = tmp_path / "run.blf"
    assert dyrac("sim", "--duration", "0.2", "--log", str(log)).returncode == 0
    rrd = tmp_path / "bus.rrd"
    out = dyrac("monitor", "--log", str(log), "--rrd", str(rrd))
    assert out.returncode == 0, out.stderr
    rec = Recording(rrd)
    assert rec.application_id == "dyrac-monitor"
    assert rec.name.startswith(f"dyrac monitor, log {log}, "), rec.name
    assert started_now(rec.name)


@pytest.mark.slow
def test_experiment_block_recording_names_participant_block_and_condition(tmp_path):
    from dyrac.cli.experiment import _telemetry_factory
    from dyrac.experiment.domain.study_protocol import load_study_protocol

    args = argparse.Namespace(viewer=False, connect=None, rrd=str(tmp_path), bench=False)
    protocol = load_study_protocol(None)
    spec = next(s for s in protocol.blocks(3) if s.task == "dynamic")
    tele = _telemetry_factory(args, realtime=False)(3, spec)
    tele.close()
    rec = Recording(tmp_path / f"P03_{spec.key}.rrd")
    assert rec.name.startswith(f"dyrac experiment, simulated, participant P03, {spec.phase} block "
                               f"{spec.block}, condition {spec.condition} (mode {spec.mode}), "), rec.name


@pytest.mark.slow
def test_rerun_off_runs_quietly_and_writes_nothing(tmp_path):
    rrd = tmp_path / "x.rrd"
    env = dict(os.environ, RERUN="off")
    out = dyrac("sim", "--duration", "0.2", "--rrd", str(rrd), "--json", env=env)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""
    assert not rrd.exists()
    log = tmp_path / "r.log"
    assert dyrac("sim", "--duration", "0.1", "--log", str(log)).returncode == 0
    out = dyrac("monitor", "--log", str(log), "--rrd", str(rrd), env=env)
    assert out.returncode == 0 and "WARN" not in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert not rrd.exists()
