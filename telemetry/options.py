"""The telemetry options of ``dyrac sim``, ``dyrac run`` and ``dyrac monitor``.

Kept apart from the Rerun code: adding the options to a parser imports no
Rerun, so commands that do not use telemetry never pay for it.
"""

from __future__ import annotations

import argparse
from typing import Any

from .sinks import DEFAULT_PORT, DEFAULT_URL, sinks_from

def add_telemetry_options(p: argparse.ArgumentParser, subject: str = "run",
                          interval_type: Any = float) -> None:
    """``--rrd``, ``--viewer``, ``--connect``, ``--telemetry-interval`` (``subject``: run or bus;
    ``interval_type``: the argparse type of the interval, the command line's bounded one)."""
    g = p.add_argument_group("telemetry (Rerun)")
    g.add_argument("--rrd", metavar="FILE.rrd", help=f"save a Rerun recording of the {subject}")
    g.add_argument("--viewer", action="store_true",
                   help=f"show the {subject} live in a Rerun viewer: the one listening on port "
                        f"{DEFAULT_PORT}, else a new one")
    g.add_argument("--connect", metavar="URL", nargs="?", const=DEFAULT_URL,
                   help=f"stream to a Rerun viewer already running (default URL {DEFAULT_URL})")
    interval_help = ("wall time between telemetry batches (default 0.25; lockstep runs writing "
                     "only --rrd send one batch at the end)") if subject == "run" else \
        "time between batches: wall time on a bus, capture time in a log (default 0.25)"
    g.add_argument("--telemetry-interval", type=interval_type, metavar="SECONDS", help=interval_help)


def run_telemetry(args: argparse.Namespace, realtime: bool,
                  name: str | None = None):  # -> RunTelemetry | None
    """The run's telemetry for the options given, or None; Rerun is imported only then.

    :param name: the recording's name (:func:`dyrac.telemetry.recording.recording_name`).
    """
    if not sinks_from(args).any:
        return None
    from .session import RunTelemetry

    return RunTelemetry.start(args, realtime, name)
