"""vcan tier: `dyrac run` against `dyrac sim-ecu` processes, interrupted by a real signal.

The loop halts into its safe state (the nodes say DISABLED), the trace and the
frame log read back whole, `--json` names the interrupt, the status is 130/143.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from dyrac.hal.log import read_log
from dyrac.loop.trace import read_csv

from . import forkserver
from .test_vcan import SimEcu

pytestmark = pytest.mark.vcan
DYRAC = [sys.executable, "-m", "dyrac.cli.main"]


@pytest.fixture
def two_nodes(vcan):
    started = [SimEcu("--node", "actuator", "--relaxed-timing", "--sync-timeout", "5"),
               SimEcu("--node", "handle", "--operator", "hold", "--relaxed-timing", "--sync-timeout", "5")]
    yield started
    for n in started:
        n.stop()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_on_vcan_interrupted_halts_safely_and_keeps_its_files(tmp_path, two_nodes, sig):
    trace, log = tmp_path / "t.csv", tmp_path / "f.blf"
    # lockstep: a guest kernel's latencies (tens of ms) would halt a real-time run as stale
    proc = forkserver.Popen(DYRAC + ["run", "--interface", "socketcan", "--channel", "vcan0",
                                     "--clock", "lockstep", "--duration", "600", "--trace",
                                     str(trace), "--log", str(log), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600  # a guard against a hang, not a time the run may take
        while time.monotonic() < deadline and proc.poll() is None:
            if trace.exists() and trace.read_bytes().count(b"\n") > 1100:  # a batch is out: mid-run
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:  # never leave a loop running into the next test
            proc.kill()
            proc.wait()
    assert proc.returncode == {signal.SIGINT: 130, signal.SIGTERM: 143}[sig], err
    s = json.loads(out)
    assert s["stop_reason"] == f"interrupted ({signal.Signals(sig).name})"
    assert s["node_states"] == {"actuator": "actuator DISABLED (no faults)",
                                "handle": "handle DISABLED (no faults)"}
    d = read_csv(trace)
    assert len(d["cycle"]) == s["cycles"] and trace.read_text().endswith("\n")
    assert d["handle_torque_cmd"][-1] == 0.0  # the halt's safe commands were the last sent
    assert len(list(read_log(log))) == s["link"]["logged_frames"] > 0
    assert "Traceback" not in err
