"""A signal that lands while a file is being written never leaves half a file.

The interrupt is held until the file is whole (renamed into place) and raised
then; the stop flag is set at once.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from dyrac.hal.interrupts import stop_on_signals
from dyrac.experiment.domain import store
from dyrac.experiment.domain.task import TrialRecord
from dyrac.hal.files import atomic_folder, atomic_path
from dyrac.loop.trace import COLUMNS, Trace


def test_interrupt_waits_for_the_rename(tmp_path: Path) -> None:
    final = tmp_path / "out.csv"
    seen = []
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(raise_=True) as stop:
            with atomic_path(final) as tmp:
                with open(tmp, "x") as f:
                    f.write("a,b\n")
                    os.kill(os.getpid(), signal.SIGINT)
                    seen.append(stop.is_set())  # the handler has run: the flag is set, nothing raised
                    f.write("1,2\n")
    assert seen == [True]
    assert final.read_text() == "a,b\n1,2\n"
    assert stop.status == 130
    assert not list(tmp_path.glob(".*tmp*"))


def test_interrupt_waits_for_a_folder(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(raise_=True):
            with atomic_folder(tmp_path / "fig") as tmp:
                (tmp / "a.txt").write_text("a")
                os.kill(os.getpid(), signal.SIGTERM)
                (tmp / "b.txt").write_text("b")
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == ["a.txt", "b.txt"]


def test_an_error_during_the_write_stays_that_error(tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError):
        with stop_on_signals(raise_=True) as stop:
            with atomic_path(tmp_path / "x.txt") as tmp:
                tmp.write_text("x")
                os.kill(os.getpid(), signal.SIGINT)
                raise ZeroDivisionError("an error of the writer's own")
    assert stop.is_set()
    assert not (tmp_path / "x.txt").exists()


def test_outside_a_write_the_interrupt_is_at_once(tmp_path: Path) -> None:
    after = []
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(raise_=True):
            os.kill(os.getpid(), signal.SIGINT)
            after.append(1)
    assert after == []


def test_a_block_trace_is_whole_after_a_signal_mid_write(tmp_path: Path, monkeypatch) -> None:
    # the signal lands inside numpy's zip writer: before, its KeyboardInterrupt met the open zip
    # member and the run ended with "Can't close the ZIP file while there is an open writing handle"
    real = np.savez_compressed

    def signalled(path, **data):
        os.kill(os.getpid(), signal.SIGINT)
        real(path, **data)

    monkeypatch.setattr(store.np, "savez_compressed", signalled)
    rows = np.zeros((50, len(COLUMNS)))
    rows[:, COLUMNS.index("t")] = np.arange(50) * 1e-3
    trace = Trace.from_array(rows)
    path = tmp_path / "P01" / "b.npz"
    rec = TrialRecord(phase="task_switch", block=1, condition="PA", task="step", mode="PA", trial=1,
                      target=0.5, counted=True, t_start=0.0, t_end=0.04)
    with pytest.raises(KeyboardInterrupt):
        with stop_on_signals(raise_=True):
            store.save_trace(path, trace, [rec], 1e-3)
    back = store.load_trace(path)
    assert len(back["t"]) == 50 and list(back["trial"]) == [1]
