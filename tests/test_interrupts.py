"""Signal -> stop flag -> exit status (dyrac/cli/interrupts.py)."""

from __future__ import annotations

import os
import signal

import pytest

from dyrac.cli.interrupts import interrupted_status, stop_on_signals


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
