"""Signal -> stop flag -> exit status (hal/interrupts.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from dyrac.hal.interrupts import interrupted_status, stop_on_signals


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_flag_and_status(sig: int, status: int) -> None:
    before = signal.getsignal(sig)
    with stop_on_signals() as stop:
        assert not stop.is_set() and stop.status == 0
        os.kill(os.getpid(), sig)
        assert stop.is_set()
        assert stop.status == status
        assert stop.reason == f"interrupted ({signal.Signals(sig).name})"
        with pytest.raises(KeyboardInterrupt):  # a second signal means it
            os.kill(os.getpid(), sig)
    assert signal.getsignal(sig) is before
    assert interrupted_status() == status


def test_raise_mode() -> None:
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(raise_=True):
            os.kill(os.getpid(), signal.SIGTERM)
    assert interrupted_status() == 143


# A signal lands between two bytecodes of the main thread, possibly while it is inside the stop's
# own wait with that wait's lock held (a busy node thread delays the main thread's wake-ups, so a
# SIGTERM often arrives there). A profile hook raises SIGTERM the moment Condition.wait's body
# starts, its lock held: with a threading.Event the handler's set() waited for that lock forever.
_SIGNAL_INSIDE_WAIT = """
import os, signal, sys, threading
from dyrac.hal.interrupts import stop_on_signals
signal.signal(signal.SIGINT, signal.default_int_handler)
body = threading.Condition.wait.__code__
fired = []
def hook(frame, event, arg):
    if event == "call" and frame.f_code is body and not fired:
        fired.append(1)
        os.kill(os.getpid(), signal.SIGTERM)
with stop_on_signals() as stop:
    sys.setprofile(hook)
    woke = stop.wait(30.0)
    sys.setprofile(None)
print(bool(fired), woke, stop.status)
"""


def test_a_signal_inside_the_stops_own_wait_sets_it() -> None:
    proc = subprocess.Popen([sys.executable, "-c", _SIGNAL_INSIDE_WAIT], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=120)  # a deadlock, not slowness, would reach this
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert out.split() == ["True", "True", "143"]


def test_a_body_that_outlives_its_grace_is_ended_with_its_stacks() -> None:
    code = ("import signal, time\n"
            "from dyrac.hal.interrupts import stop_on_signals\n"
            "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
            "with stop_on_signals(grace=0.5) as stop:\n"
            "    print('ready', flush=True)\n"
            "    while True:\n"
            "        time.sleep(0.01)  # a body that never looks at the flag\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert "Timeout (0:00:00.500000)!" in err and "in <module>" in err  # the stuck thread's stack


def test_a_body_that_ends_in_its_grace_is_not_ended_later() -> None:
    with stop_on_signals(grace=0.2) as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.is_set()
    time.sleep(0.4)  # the grace was cancelled with the body: this process is still here
    assert stop.status == 143


# -- the commands, as processes -----------------------------------------------------------
import json  # noqa: E402
from pathlib import Path  # noqa: E402

DYRAC = [sys.executable, "-c", "import sys; from dyrac.cli.main import main; sys.exit(main(sys.argv[1:]))"]


def _stop(proc: subprocess.Popen, sig: int, after: float) -> tuple[str, str]:
    time.sleep(after)
    proc.send_signal(sig)
    try:
        return proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.slow
def test_replay_ends_with_the_signal_status(tmp_path: Path, sig: int) -> None:
    log = tmp_path / "slow.asc"
    lines = ["date Tue Dec 15 20:30:49.120 2026", "base hex  timestamps absolute",
             "internal events logged", "Begin Triggerblock"]
    lines += [f"   {t:.6f} 1  100             Tx   d 2 00 01" for t in (0.0, 0.1, 30.0)]
    log.write_text("\n".join(lines + ["End TriggerBlock"]) + "\n")
    proc = subprocess.Popen(DYRAC + ["replay", str(log), "--interface", "virtual", "--channel",
                                     f"replay-{os.getpid()}-{int(sig)}", "--classic"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "onto virtual" in proc.stderr.readline()
    _, err = _stop(proc, sig, 0.5)  # waiting for the frame at 30 s
    assert proc.returncode == 128 + sig, err
    assert f"2 frames sent, 0 error frames skipped, interrupted ({signal.Signals(sig).name})" in err
    assert "Traceback" not in err


@pytest.mark.slow
def test_sim_ecu_sigint(tmp_path: Path) -> None:
    proc = subprocess.Popen(DYRAC + ["sim-ecu", "--interface", "virtual", "--channel", f"ecu-{os.getpid()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "dyrac sim-ecu:" in proc.stderr.readline()
    _, err = _stop(proc, signal.SIGINT, 0.2)
    assert proc.returncode == 130 and "interrupted (SIGINT)" in err and "Traceback" not in err


@pytest.mark.slow
def test_sysid_interrupted_writes_nothing_half(tmp_path: Path) -> None:
    out = tmp_path / "sysid"
    out.mkdir()
    (out / "bode.csv").write_text("f_hz,H_z_mag\n1,2\n")  # a previous result
    proc = subprocess.Popen(DYRAC + ["sysid", "--mode", "H", "L", "--sweep-time", "60", "--out", str(out),
                                     "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "mode H" in proc.stderr.readline()
    outp, err = _stop(proc, signal.SIGTERM, 0.5)
    assert proc.returncode == 143, err
    s = json.loads(outp)
    assert s["interrupted"] is True and s["stop_reason"] == "interrupted (SIGTERM)"
    assert (out / "bode.csv").read_text() == "f_hz,H_z_mag\n1,2\n"
    assert sorted(p.name for p in out.iterdir()) == ["bode.csv"]


@pytest.mark.slow
def test_experiment_sigint_json(tmp_path: Path) -> None:
    protocol = tmp_path / "tiny.toml"
    protocol.write_text('[task_switch]\norders = [["PA", "DA", "PA", "DA", "PA", "DA"]]\n')
    out = tmp_path / "study"
    argv = DYRAC + ["experiment", "--protocol", str(protocol), "--out", str(out), "--participants", "1",
                    "--phases", "task_switch", "--trials-per-block", "1", "--quiet", "--json"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:  # until the first block is on disk
        if (out / "blocks.csv").exists() and len((out / "blocks.csv").read_text().splitlines()) >= 2:
            break
        time.sleep(0.02)
    outp, err = _stop(proc, signal.SIGINT, 0.0)
    if proc.returncode == 0:
        pytest.skip("the study finished before the interruption landed")
    assert proc.returncode == 130, err
    s = json.loads(outp)
    assert s["interrupted"] is True and s["stop_reason"] == "interrupted (SIGINT)"
    assert s["blocks_run"] >= 1
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and json.loads(again.stdout)["blocks_skipped"] == s["blocks_run"]


@pytest.mark.slow
def test_experiment_interrupted_just_after_a_block_reached_the_disk_counts_it(tmp_path: Path) -> None:
    """SIGINT between a block's row reaching blocks.csv and the run counting it (tests/store_kill.py
    sends it there): the summary says what is on disk, and the resumed run skips just that."""
    protocol = tmp_path / "tiny.toml"
    protocol.write_text('[task_switch]\norders = [["PA", "DA", "PA", "DA", "PA", "DA"]]\n')
    out = tmp_path / "study"
    argv = DYRAC + ["experiment", "--protocol", str(protocol), "--out", str(out), "--participants", "1",
                    "--phases", "task_switch", "--trials-per-block", "2", "--quiet", "--json"]
    killer = [sys.executable, str(Path(__file__).with_name("store_kill.py")), "block:1:INT"]
    first = subprocess.run(killer + argv[len(DYRAC):], capture_output=True, text=True, timeout=120)
    assert first.returncode == 130, first.stderr
    s = json.loads(first.stdout)
    blocks = (out / "blocks.csv").read_text().splitlines()[1:]
    trials = (out / "trials.csv").read_text().splitlines()[1:]
    assert s["interrupted"] is True and s["blocks_run"] == len(blocks) == 1
    assert s["trials"] == len(trials) == 2
    again = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and json.loads(again.stdout)["blocks_skipped"] == 1
