"""`dyrac sim` and `dyrac run` interrupted by real signals: a safe halt, whole files, the exit status.

Each test starts the real command in a subprocess, waits until its trace file
shows the run is under way, sends SIGINT or SIGTERM, and then reads every file
back with the project's own readers (and the Rerun SDK for the recording).
`dyrac run` needs nodes in another place on the bus: on the host tier they
serve in threads of the same subprocess on python-can's `virtual` bus (the
`dyrac run` code path is the command's own: `dyrac.cli.main.main`); the vcan
tier repeats it with `dyrac sim-ecu` in its own process over SocketCAN.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dyrac.hal.log import read_log
from dyrac.loop.trace import COLUMNS, read_csv

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}

#: `dyrac run` with the simulated nodes in threads beside it (argv after the script: run's own)
RUN_WITH_NODES = r"""
import sys, threading
from dyrac.harness.config import load_config
from dyrac.cli.main import main
sys.path.insert(0, sys.argv[1])
from tests.helpers import serve_nodes
cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": "sig-run"})
stop = threading.Event()
serve_nodes(cfg, stop)
code = main(sys.argv[2:])
stop.set()
sys.exit(code)
"""


def wait_for_rows(path: Path, proc: subprocess.Popen, rows: int = 2, timeout: float = 60.0) -> None:
    """Until ``path`` holds a header and ``rows`` more lines: the run is under way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the command ended before the signal: {proc.returncode} {err}")
        if path.exists() and path.read_bytes().count(b"\n") > rows:
            return
        time.sleep(0.05)
    proc.kill()
    pytest.fail("the run never started writing its trace")


def interrupt(cmd: list[str], trace: Path, sig: int) -> tuple[int, dict, str]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        wait_for_rows(trace, proc)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err, err
    return proc.returncode, json.loads(out), err


def check_trace(path: Path, cycles: int) -> None:
    text = path.read_text()
    assert text.endswith("\n")  # whole rows only
    d = read_csv(path)
    assert tuple(d) == COLUMNS
    assert len(d["cycle"]) == cycles and list(d["cycle"][:3]) == [0, 1, 2]
    assert d["cycle"][-1] == cycles - 1


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_sim_interrupted_keeps_trace_log_and_recording_whole(tmp_path, sig):
    trace, log, rrd = tmp_path / "t.csv", tmp_path / "f.blf", tmp_path / "r.rrd"
    code, summary, err = interrupt(
        DYRAC + ["sim", "--duration", "600", "--trace", str(trace), "--log", str(log),
                 "--rrd", str(rrd), "--json"], trace, sig)
    name = signal.Signals(sig).name
    assert code == STATUS[sig]
    assert summary["stop_reason"] == f"interrupted ({name})"
    assert f"interrupted ({name})" in err
    cycles = summary["cycles"]
    assert 0 < cycles < 600_000
    check_trace(trace, cycles)
    # the loop halted into its safe state before the end: nodes disabled, safe commands traced
    assert summary["node_states"] == {"actuator": "actuator DISABLED (no faults)",
                                      "handle": "handle DISABLED (no faults)"}
    d = read_csv(trace)
    assert d["handle_torque_cmd"][-1] == 0.0 and d["k_set"][-1] == 10.0
    frames = list(read_log(log))
    assert len(frames) == summary["link"]["logged_frames"] > 7 * cycles
    from dyrac.telemetry import paths
    from dyrac.telemetry.readback import Recording

    assert Recording(rrd).rows(paths.trace_path("handle_pos")) == cycles


@pytest.mark.parametrize("ext", [".asc", ".log", ".log.gz", ".asc.gz"])
@pytest.mark.slow
def test_sim_interrupted_frame_log_reads_back_in_every_text_format(tmp_path, ext):
    trace, log = tmp_path / "t.csv", tmp_path / f"f{ext}"
    code, summary, _ = interrupt(DYRAC + ["sim", "--duration", "600", "--trace", str(trace),
                                          "--log", str(log), "--json"], trace, signal.SIGINT)
    assert code == 130
    assert len(list(read_log(log))) == summary["link"]["logged_frames"] > 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_run_interrupted_halts_safely_and_says_so(tmp_path, sig):
    trace = tmp_path / "t.csv"
    root = str(Path(__file__).resolve().parents[1])
    code, summary, err = interrupt(
        [sys.executable, "-c", RUN_WITH_NODES, root, "run", "--interface", "virtual", "--channel",
         "sig-run", "--clock", "lockstep", "--duration", "600", "--trace", str(trace), "--json"],
        trace, sig)
    assert code == STATUS[sig]
    assert summary["stop_reason"] == f"interrupted ({signal.Signals(sig).name})"
    check_trace(trace, summary["cycles"])
    assert summary["node_states"]["actuator"] == "actuator DISABLED (no faults)"


@pytest.mark.slow
def test_bad_trace_path_fails_before_the_run(tmp_path):
    for bad in (tmp_path / "missing" / "t.csv", tmp_path):
        r = subprocess.run(DYRAC + ["sim", "--duration", "600", "--trace", str(bad)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("dyrac sim: error: --trace"), r.stderr
        assert r.stdout == ""


@pytest.mark.slow
def test_trace_streams_during_the_run(tmp_path):
    """Rows are on disk while the run goes on (and only whole ones)."""
    trace = tmp_path / "t.csv"
    proc = subprocess.Popen(DYRAC + ["sim", "--duration", "600", "--trace", str(trace)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_for_rows(trace, proc, rows=2000)
        data = trace.read_bytes()
        assert proc.poll() is None  # still running
        assert data.endswith(b"\n") and data.count(b"\n") > 2000
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert proc.returncode == 130
