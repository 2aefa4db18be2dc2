"""``dyrac`` with a signal sent at one of the study store's writes: the crash tests' launcher.

    python tests/store_kill.py POINT:N:SIGNAL COMMAND [ARGS...]

runs ``dyrac COMMAND ARGS...`` in this process with the store's writes
wrapped, so that the Nth time the run reaches write point POINT the process
sends itself SIGNAL (``KILL``, ``TERM`` or ``INT``). The points: ``trials``
(after a block's trial rows are synced), ``trials_cut`` (instead of writing
them: half of the rows' bytes, synced, then the signal), ``trace`` (after a
block's trace is renamed into place), ``block`` (after its ``blocks.csv`` row
is synced); for a sweep, ``units`` (after a batch of units' rows is synced) and
``units_cut`` (half of those rows' bytes, then the signal); for a fit, ``fit`` (after its
file is renamed into place) and ``fit_cut`` (in the middle of writing it: its bytes synced in
the temporary file beside it, the signal before the rename). Nothing of this is
in the package: the wrappers replace the store's functions here only
(tests/test_store_crash.py, tests/test_interrupts.py).
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable

POINTS = ("trials", "trials_cut", "trace", "block", "units", "units_cut", "fit", "fit_cut")


def arm(spec: str) -> None:
    """Wrap the store's writes for ``POINT:N:SIGNAL``."""
    from dyrac.experiment.domain import store
    from dyrac.experiment.runs import fit, lab_session, study, sweep

    point, n, name = spec.split(":")
    if point not in POINTS:
        raise SystemExit(f"store_kill: unknown write point {point!r} (one of {', '.join(POINTS)})")
    sig = getattr(signal, "SIG" + name)
    hits = [0]

    def due() -> bool:
        hits[0] += 1
        return hits[0] == int(n)

    def fire() -> None:
        os.kill(os.getpid(), sig)

    def after(fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*args: Any, **kwargs: Any) -> Any:
            out = fn(*args, **kwargs)
            if due():
                fire()
            return out
        return wrapped

    if point == "trials":
        store.StudyDir.append_trials = after(store.StudyDir.append_trials)
    elif point == "units":
        sweep.SweepDir.append = after(sweep.SweepDir.append)
    elif point == "fit":
        fit.write_fit = after(fit.write_fit)
    elif point == "fit_cut":
        # the fit's own write, stopped after its bytes are synced in the temporary file and
        # before the rename: the moment a kill would cut a file written in place
        real_replace = os.replace

        class _Os:
            def __getattr__(self, name: str) -> Any:
                return getattr(os, name)

            @staticmethod
            def replace(src: Any, dst: Any) -> None:
                if Path(dst).suffix == ".toml" and due():
                    fire()
                real_replace(src, dst)

        fit.files.os = _Os()  # type: ignore[assignment]
    elif point == "block":
        store.StudyDir.block_done = after(store.StudyDir.block_done)
    elif point == "trace":
        wrapped = after(store.save_trace)
        for module in (store, study, lab_session):  # every module that holds the name
            module.save_trace = wrapped
    else:
        append_lines = store._append_lines
        table = "trials.csv" if point == "trials_cut" else "units.csv"

        def cut(path: Path, text: str) -> None:
            if path.name == table and due():
                data = text.encode()
                fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
                try:
                    os.write(fd, data[: max(1, len(data) // 2)])
                    os.fsync(fd)
                finally:
                    os.close(fd)
                fire()
            append_lines(path, text)

        store._append_lines = cut
        sweep._append_lines = cut


def main(argv: list[str]) -> int:
    arm(argv[0])
    from dyrac.cli.main import main as dyrac

    return dyrac(argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
