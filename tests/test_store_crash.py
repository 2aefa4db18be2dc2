"""The study store survives kills at any moment: SIGKILL and SIGTERM, random and at named writes.

A tiny study (2 participants, 8 task-switch blocks of one trial) runs as a
real ``dyrac experiment`` process. It is killed over and over (at random
moments, and through tests/store_kill.py at each write point: between a
block's trials, its trace and its blocks.csv row, and in the middle of a
trial row), resumed each time, and the final files must equal those of an
uninterrupted run row for row (blocks.csv's wall_time_s aside: it is a
wall-clock measurement). The counts are printed (docs/configuration.md,
"What the tool refuses and what survives").
"""

from __future__ import annotations

import csv
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

TINY = """[task_switch]
orders = [["PA", "DA", "PA", "DA"], ["PA", "DA", "PA", "DA"], ["PA", "DA", "PA", "DA"],
          ["PA", "DA", "PA", "DA"]]
"""
RUNNER = "import sys; from dyrac.cli.main import main; sys.exit(main(sys.argv[1:]))"


KILLER = str(Path(__file__).with_name("store_kill.py"))


def _cmd(out: Path, protocol: Path, kill: str | None = None) -> list[str]:
    runner = [sys.executable, KILLER, kill] if kill else [sys.executable, "-c", RUNNER]
    return [*runner, "experiment", "--protocol", str(protocol), "--out", str(out),
            "--participants", "2", "--phases", "task_switch", "--trials-per-block", "1",
            "--seed", "5", "--quiet"]


def _rows(path: Path, drop: tuple[str, ...] = ()) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def _same_study(a: Path, b: Path, bus: bool = False) -> None:
    assert _rows(a / "trials.csv") == _rows(b / "trials.csv")
    # the bus path's blocks run 20 halt cycles longer (they belong to no trial)
    drop = ("wall_time_s", "sim_time_s") if bus else ("wall_time_s",)
    assert _rows(a / "blocks.csv", drop) == _rows(b / "blocks.csv", drop)
    assert _rows(a / "participants.csv") == _rows(b / "participants.csv")
    assert (a / "study.json").read_text() == (b / "study.json").read_text()
    ta = sorted(p.relative_to(a) for p in (a / "traces").rglob("*") if p.is_file())
    tb = sorted(p.relative_to(b) for p in (b / "traces").rglob("*") if p.is_file())
    assert ta == tb
    for rel in ta:
        with np.load(a / rel) as za, np.load(b / rel) as zb:
            assert za.files == zb.files
            for k in za.files:
                x, y = za[k], zb[k]
                if bus and x.ndim == 1 and len(x) == len(y) + 20:  # a trace column: its halt cycles
                    x = x[:len(y)]
                assert np.array_equal(x, y), (rel, k)
    names_a = sorted(p.name for p in a.iterdir())
    assert names_a == sorted(p.name for p in b.iterdir())
    assert not [p for p in a.rglob("*.tmp*")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("ref")
    protocol = d / "tiny.toml"
    protocol.write_text(TINY)
    out = d / "study"
    r = subprocess.run(_cmd(out, protocol), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(_rows(out / "trials.csv")) == 8
    return out, protocol


@pytest.mark.slow
def test_named_write_points(reference, tmp_path: Path) -> None:
    """A kill right after each write of a block, and in the middle of a trial row."""
    ref, protocol = reference
    kills = 0
    for point in ("trials", "trials_cut", "trace", "block"):
        for sig in ("KILL", "TERM"):
            out = tmp_path / f"{point}_{sig}"
            r = subprocess.run(_cmd(out, protocol, f"{point}:3:{sig}"), capture_output=True, text=True,
                               timeout=120)
            want = -signal.SIGKILL if sig == "KILL" else 143
            assert r.returncode == want, (point, sig, r.returncode, r.stderr)
            assert "Traceback" not in r.stderr
            kills += 1
            if point == "trials_cut":
                assert not (out / "trials.csv").read_bytes().endswith(b"\n")  # really cut
            r = subprocess.run(_cmd(out, protocol), capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr
            _same_study(out, ref)
    print(f"\nstore: {kills} kills at named write points survived, 0 rows lost")


@pytest.mark.slow
def _blocks_on_disk(out: Path) -> int:
    try:
        return max(0, len((out / "blocks.csv").read_text().splitlines()) - 1)
    except OSError:
        return 0


def test_random_kills(reference, tmp_path: Path) -> None:
    """SIGKILL and SIGTERM at random moments, resumed until done; then the same files."""
    ref, protocol = reference
    rng = random.Random(10)
    out = tmp_path / "study"
    kills = 0
    while True:
        p = subprocess.Popen(_cmd(out, protocol), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        if kills < 12:
            # a random moment of the run, found by its progress rather than by the clock (a
            # loaded machine starts slower, a quiet one finishes sooner): mostly while the next
            # block runs, sometimes one block further, then a random moment more
            target = _blocks_on_disk(out) + rng.choice((0, 0, 1))
            while p.poll() is None and _blocks_on_disk(out) < target:
                time.sleep(0.002)
            time.sleep(rng.uniform(0.0, 0.05))
            p.send_signal(rng.choice((signal.SIGKILL, signal.SIGTERM)))
        _, err = p.communicate(timeout=120)
        assert "Traceback" not in err
        if p.returncode == 0:
            break
        # -SIGTERM: killed while starting, before any handler (nothing written yet)
        assert p.returncode in (-signal.SIGKILL, 143, -signal.SIGTERM), (p.returncode, err)
        kills += 1
        assert kills <= 40
    assert kills >= 8  # most kills land during the run
    _same_study(out, ref)
    print(f"\nstore: {kills} random kills (SIGKILL/SIGTERM) survived, 0 rows lost")


@pytest.mark.slow
def test_second_run_refused(reference, tmp_path: Path) -> None:
    ref, protocol = reference
    out = tmp_path / "study"
    # the first on the bus path (the same trials, seconds rather than a fraction of one on the
    # compiled batch), so that it still holds the lock when the second starts
    first = subprocess.Popen(_cmd(out, protocol) + ["--bus"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(200):  # until the first holds the lock
            if (out / "study.json").exists():
                break
            time.sleep(0.02)
        r = subprocess.run(_cmd(out, protocol), capture_output=True, text=True, timeout=60)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "another dyrac experiment is writing" in lines[0]
    finally:
        first.communicate(timeout=120)
    assert first.returncode == 0
    _same_study(out, ref, bus=True)


def test_a_cut_line_is_dropped_never_merged(tmp_path: Path) -> None:
    """The bench keeps a block's trials: a cut last row must go before the next is appended."""
    from dyrac.experiment.domain.store import StudyDir, StudyLocked
    from dyrac.experiment.domain.task import TrialRecord

    def rec(trial: int) -> TrialRecord:
        return TrialRecord("reference", 1, "PR", "precision", "H", trial, 0.3, trial % 2 == 0,
                           t_start=2.0 * trial, t_end=2.0 * trial + 2.0, dead_time=0.2,
                           travel_time=0.25, itae=0.01, settled=True, note="")

    with StudyDir(tmp_path) as s:
        s.open({"seed": 1}, keep_partial=True)
        s.append_trials(1, 1, [rec(1), rec(2)])
        with pytest.raises(StudyLocked):  # one writer
            StudyDir(tmp_path).open({"seed": 1}, keep_partial=True)
    data = (tmp_path / "trials.csv").read_bytes()
    (tmp_path / "trials.csv").write_bytes(data[:-25])  # a kill in the middle of trial 2's row
    with StudyDir(tmp_path) as s:
        s.open({"seed": 1}, keep_partial=True)
        assert s.cut_lines == ["trials.csv"]
        assert s.trials_of(1, "reference", 1) == [1]
        s.append_trials(1, 1, [rec(2), rec(3)])
    rows = _rows(tmp_path / "trials.csv")
    assert [r["trial"] for r in rows] == ["1", "2", "3"]
    assert all(None not in r and r["note"] == "" and r["t_end"] for r in rows)


SWEEP = ["sweep", "--participants", "2", "--trials", "2", "--seed", "2", "--jobs", "1", "--batch-width", "4",
         "--chunk", "2", "--grid", "hold_decay=0.3", "--quiet"]


def _units(out: Path) -> list[dict[str, str]]:
    return sorted(_rows(out / "units.csv"), key=lambda r: (r["point"], r["participant"], r["task"]))


@pytest.mark.slow
def test_a_sweep_killed_at_its_writes_resumes_to_the_same_units(tmp_path: Path) -> None:
    """The sweep's results go through the study store's writes: a kill right after a batch of
    units is synced, or in the middle of its rows, and the resumed sweep holds the units of an
    uninterrupted one."""
    ref = tmp_path / "ref"
    r = subprocess.run([sys.executable, "-c", RUNNER, *SWEEP, "--out", str(ref)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    kills = 0
    for point in ("units", "units_cut"):
        for sig in ("KILL", "TERM"):
            out = tmp_path / f"{point}_{sig}"
            r = subprocess.run([sys.executable, KILLER, f"{point}:2:{sig}", *SWEEP, "--out", str(out)],
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == (-signal.SIGKILL if sig == "KILL" else 143), (point, sig, r.stderr)
            assert "Traceback" not in r.stderr
            kills += 1
            if point == "units_cut":
                assert not (out / "units.csv").read_bytes().endswith(b"\n")  # really cut
            r = subprocess.run([sys.executable, "-c", RUNNER, *SWEEP, "--out", str(out)],
                               capture_output=True, text=True, timeout=300)
            assert r.returncode == 0, r.stderr
            assert _units(out) == _units(ref), (point, sig)
    print(f"\nsweep: {kills} kills at named write points survived, 0 units lost")


#: a fit small enough for a test: two samples of two participants, two trials per block
FIT = ["fit", "--participants", "2", "--trials", "2", "--iterations", "1", "--jobs", "1",
       "--seeds", "101,102"]


@pytest.mark.slow
def test_a_fit_killed_at_its_writes_leaves_a_whole_fit(tmp_path: Path) -> None:
    """A fit writes its file after every improvement: a kill right after a write leaves that
    fit, a kill in the middle of one leaves the one before, whole, never a part; the file is one
    ``dyrac fit --start`` takes."""
    from dyrac.experiment.runs.fit import FIT_HEADER, read_fit

    for point, sig in (("fit", "KILL"), ("fit", "TERM"), ("fit_cut", "KILL")):
        out = tmp_path / f"{point}_{sig}.toml"
        r = subprocess.run([sys.executable, KILLER, f"{point}:2:{sig}", *FIT, "--out", str(out)],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == (-signal.SIGKILL if sig == "KILL" else 143), (point, sig, r.stderr)
        assert "Traceback" not in r.stderr
        text = out.read_text()
        assert text.startswith(FIT_HEADER) and text.endswith("\n") and "[reached]" in text, (point, sig)
        assert read_fit(out, strict=True), (point, sig)
        # which write it is, its cost line says: the first (the second was cut) or the second
        evaluation = int(text.split("at evaluation ")[1].split()[0].rstrip(","))
        assert (evaluation == 1) == (point == "fit_cut"), (point, sig, evaluation)
