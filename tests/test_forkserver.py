"""The tests' fork server (tests/forkserver.py): what a hung or forgotten child does to the next test.

The vcan tier forks its ``dyrac`` processes from this server; these checks run it on the host
with a virtual bus, where no kernel CAN is needed.
"""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from . import forkserver

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture
def server(tmp_path, monkeypatch):
    sock = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "tests.forkserver", str(sock)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    monkeypatch.setenv(forkserver.ENV, str(sock))
    yield sock
    proc.terminate()
    proc.wait(60)


def _node(tag: str) -> forkserver.Popen:
    p = forkserver.Popen(DYRAC + ["sim-ecu", "--interface", "virtual", "--channel", f"fs-{os.getpid()}-{tag}"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.forked
    assert p.stderr is not None and p.stderr.readline().startswith("dyrac sim-ecu: ")
    return p


def test_a_child_that_outlives_its_wait_fails_the_test_with_its_stacks(server):
    p = _node("hang")
    # SIGCONT changes nothing: the node goes on serving, as a hung one would
    with pytest.raises(AssertionError) as err:
        forkserver.end(p, signal.SIGCONT, timeout=1.0)
    assert p.returncode == -signal.SIGABRT
    text = str(err.value)
    assert "did not end within 1 s" in text
    assert "Current thread" in text or "Thread 0x" in text  # faulthandler's dump of every thread
    assert "sim_ecu/runner.py" in text  # where the node was


def test_a_child_that_ends_gives_its_status_and_output(server):
    p = _node("ends")
    _, err = forkserver.end(p)
    assert p.returncode == 143 and "interrupted (SIGTERM)" in err


def test_a_forgotten_running_child_is_killed_not_left_on_the_bus(server):
    p = _node("forgotten")
    pid = p.pid
    del p  # a test that failed before its clean-up
    gc.collect()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped by the server: gone, not a zombie
    # and later processes start as usual: nothing polls a connection that is gone
    later = _node("later")
    forkserver.end(later)
    assert later.returncode == 143
