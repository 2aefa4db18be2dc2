"""Progress on long work: one redrawn line on a terminal, a line every few seconds otherwise."""

from __future__ import annotations

import io
import subprocess
import sys

import pytest

from dyrac.experiment.runs.study import Progress
from dyrac.harness.progress import ProgressLine


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_not_a_terminal_gets_a_whole_line_every_few_seconds():
    out, clock = io.StringIO(), FakeClock()
    bar = ProgressLine("work", 60.0, stream=out, every=5.0, clock=clock)
    for k in range(1, 121):  # 60 s of work in 0.5 s steps, one wall second each
        clock.t += 1.0
        bar.update(k * 0.5, "step")
    bar.finish("done")
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    # one line per 5 s of wall time over 120 s, plus the last
    assert len(lines) == 120 // 5 + 1, lines
    assert all(line.startswith("work: ") for line in lines)
    assert "30/60 s ( 50 %)" in lines[11] and "elapsed 1:00" in lines[11]
    assert lines[-1].startswith("work: done  60/60 s (100 %)") and "left 0:00" in lines[-1]


def test_a_terminal_gets_one_line_redrawn():
    out, clock = io.StringIO(), FakeClock()
    bar = ProgressLine("work", 10.0, stream=out, clock=clock, tty=True)
    for k in range(1, 11):
        clock.t += 1.0
        bar.update(k)
    bar.finish()
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.count("\r") == 11 and text.startswith("\r")


@pytest.mark.slow
def test_sysid_progress_without_a_terminal(tmp_path):
    out = subprocess.run([sys.executable, "-m", "dyrac", "sysid", "--mode", "L", "H", "--sweep-time", "2",
                          "--tail", "0.5", "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stderr.splitlines()
    assert lines and "\r" not in out.stderr
    assert all(line.startswith("dyrac sysid: ") for line in lines), lines
    assert "(100 %)" in lines[-1] and "modes L H" in lines[-1]
    assert out.stdout.startswith("{")  # stdout stays for the results


def test_experiment_progress_without_a_terminal():
    out = io.StringIO()
    bar = Progress(3, 30.0, stream=out, every=0.0)
    for i in range(3):
        bar.update(f"P01 b{i + 1}", 10.0, 10.0)
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and len(lines) == 3
    assert lines[-1].startswith("[" + "#" * 24 + "] 3/3 blocks")
