"""The dyrac command as a user meets it: outputs, files, exit statuses, one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dyrac.loop.trace import COLUMNS, read_csv

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]


def dyrac(*args, timeout=120):
    return subprocess.run(DYRAC + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_sim_json_and_trace(tmp_path):
    trace = tmp_path / "t.csv"
    out = dyrac("sim", "--mode", "H", "--operator", "step", "--duration", "1.5",
                "--trace", str(trace), "--json")
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    for key in ("cycles", "sim_time_s", "wall_time_s", "realtime_factor", "mode", "overruns"):
        assert key in s
    assert s["cycles"] == 1500 and s["mode"] == "H" and s["overruns"] == 0
    assert s["sim_time_s"] == pytest.approx(1.5)
    # the factor is what was measured (its size is a benchmark's figure: load alone halves it)
    assert s["realtime_factor"] == pytest.approx(s["sim_time_s"] / s["wall_time_s"], rel=0.01, abs=1e-3)
    header = trace.read_text().splitlines()[0].split(",")
    assert tuple(header) == COLUMNS
    d = read_csv(trace)
    assert len(d["t"]) == 1500
    assert np.allclose(np.diff(d["t"]), 0.001)
    assert d["handle_pos"][-1] == pytest.approx(0.3, abs=1e-3)
    assert s["final"]["handle_pos"] == pytest.approx(d["handle_pos"][-1], abs=1e-9)


@pytest.mark.slow
def test_sim_default_prints_a_readable_summary():
    out = dyrac("sim", "--duration", "1")
    assert out.returncode == 0, out.stderr
    assert "mode A, operator step" in out.stdout and "real time" in out.stdout


@pytest.mark.parametrize("args,needle", [
    (["sim", "--mode", "Q"], "argument --mode: invalid choice"),
    (["sim", "--operator", "dance"], "argument --operator: invalid choice"),
    (["sim", "--duration", "-1"], "--duration must be a positive"),
    (["run", "--interface", "socketcan"], "interface socketcan needs a channel: give -c/--channel"),
    (["run", "--interface", "nosuchbus", "--channel", "x", "--duration", "0.1"],
     "unknown interface 'nosuchbus'"),
    (["busload", "--dbc", "/nonexistent.dbc"], "no such DBC file"),
    (["sim-ecu", "--interface", "virtual"], "interface virtual needs a channel"),
    (["sweep", "--laws", "x"], "dyrac sweep: error: unrecognized arguments: --laws x (see dyrac sweep --help)"),
    (["sim", "--duration", "0.1", "extra"], "dyrac sim: error: unrecognized arguments: extra"),
])
@pytest.mark.slow
def test_bad_input_is_one_line_exit_2(args, needle, no_can_config_files):
    out = dyrac(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert needle in lines[0]
    assert "Traceback" not in out.stderr


@pytest.mark.slow
def test_bad_config_and_bad_dbc(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\ncm_kp = -3\n")
    out = dyrac("sim", "--config", str(cfg))
    assert out.returncode == 2 and out.stderr.count("\n") == 1
    assert "controller.cm_kp: must be >= 0" in out.stderr
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a dbc\n")
    cfg.write_text(f"[bus]\ndbc = '{bad}'\n")
    out = dyrac("sim", "--config", str(cfg))
    assert out.returncode == 2 and "does not parse as DBC" in out.stderr
    assert out.stderr.count("\n") == 1


@pytest.mark.slow
def test_sim_ecu_ends_cleanly_on_sigterm():
    proc = subprocess.Popen(DYRAC + ["sim-ecu", "--interface", "virtual", "--channel", "cli-sigterm"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        assert "actuator, handle on virtual cli-sigterm" in line
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rest = proc.stderr.read()
    assert rc == 143, rest  # 128 + SIGTERM, as a shell reports it
    assert "actuator ended DISABLED" in rest and "Traceback" not in rest
    assert "interrupted (SIGTERM)" in rest


@pytest.mark.slow
def test_sim_ecu_duration():
    t0 = time.monotonic()
    out = dyrac("sim-ecu", "--interface", "virtual", "--channel", "cli-dur", "--node", "handle",
                "--operator", "hold", "--duration", "0.5")
    assert out.returncode == 0, out.stderr
    assert 0.4 < time.monotonic() - t0 < 30
    assert "handle ended" in out.stderr and "actuator" not in out.stderr.split("\n", 1)[1]


@pytest.mark.slow
def test_busload_text():
    out = dyrac("busload")
    assert out.returncode == 0
    assert "worst-case load" in out.stdout
    assert "CAN FD, 1 Mbit/s arbitration, 5 Mbit/s data" in out.stdout
    # without bit-rate switching the same frames would not fit: exit 1
    assert dyrac("busload", "--data-bitrate", "1000000").returncode == 1


def test_console_script_is_installed():
    exe = os.path.join(os.path.dirname(sys.executable), "dyrac")
    out = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "sim-ecu" in out.stdout


@pytest.mark.parametrize("cmd", [DYRAC + ["experiment", "--out", "OUT"], DYRAC + ["sweep", "--out", "OUT"],
                                 DYRAC + ["analyze", "OUT"], DYRAC + ["fit", "--out", "OUT/fit.toml"]])
@pytest.mark.parametrize("seed", ["-1", "1.5", "nan"])
@pytest.mark.slow
def test_a_seed_numpy_cannot_take_is_one_line_exit_2(cmd, seed, tmp_path):
    """Every command that draws from a seed refuses one numpy's generators would reject (a
    negative seed raised a traceback after the set-up)."""
    argv = [str(tmp_path) + a[3:] if a.startswith("OUT") else a for a in cmd] + ["--seed", seed]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and "--seed" in p.stderr.strip().splitlines()[-1]
    assert list(tmp_path.iterdir()) == []  # nothing written


@pytest.mark.slow
def test_sim_ecu_that_ran_its_duration_ends_with_its_nodes_lines_only():
    out = dyrac("sim-ecu", "--interface", "virtual", "--channel", "duration-end", "--duration", "0.1")
    assert out.returncode == 0, out.stderr
    lines = out.stderr.splitlines()
    assert lines[0] == "dyrac sim-ecu: actuator, handle on virtual duration-end"
    assert [line.split(" ended ")[0] for line in lines[1:]] == ["dyrac sim-ecu: actuator", "dyrac sim-ecu: handle"]


@pytest.mark.parametrize("argv, text", [
    (["--sync-timeout", "0.05"], "--sync-timeout 0.05 is beyond the safety envelope's "
                                 "timing.watchdog_timeout = 0.01"),
    (["--relaxed-timing", "--sync-timeout", "6"], "is beyond the safety envelope's "
                                                  "override.watchdog_timeout = 5"),
    (["--relaxed-timing", "--sync-timeout", "1", "--interface", "socketcan", "--channel", "can0"],
     "--relaxed-timing applies only on a bus without hardware"),
])
def test_sim_ecu_sync_timeout_stays_within_the_envelope(argv, text, capsys):
    """SYNC supervision is a safety figure: no option loosens it beyond the envelope (the C
    node's rule); --relaxed-timing, on a bus without hardware only, up to the override."""
    from dyrac.cli.main import main

    base = ["sim-ecu", "--duration", "0.1"]
    if "--interface" not in argv:
        base += ["--interface", "virtual", "--channel", "sync-envelope"]
    assert main(base + argv) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1, err


def test_sim_ecu_relaxed_timing_on_a_virtual_bus_runs(capsys):
    from dyrac.cli.main import main

    assert main(["sim-ecu", "--interface", "virtual", "--channel", "sync-relaxed", "--duration", "0.1",
                 "--relaxed-timing", "--sync-timeout", "5"]) == 0
    assert main(["sim-ecu", "--interface", "virtual", "--channel", "sync-default", "--duration", "0.1",
                 "--sync-timeout", "0.01"]) == 0
