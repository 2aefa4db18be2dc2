"""Where a recording goes: a file, a spawned viewer, a viewer at a URL.

Plain values without Rerun, shared by the command-line options
(:mod:`dyrac.telemetry.options`) and the recording (:mod:`dyrac.telemetry.recording`).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

DEFAULT_PORT = 9876


def viewer_url(port: int = DEFAULT_PORT, host: str = "127.0.0.1") -> str:
    return f"rerun+http://{host}:{port}/proxy"


DEFAULT_URL = viewer_url()


@dataclass(frozen=True)
class Sinks:
    """Where a recording goes.

    :param rrd: write a recording file (``.rrd``).
    :param viewer: spawn a live viewer (or use the one already on ``port``).
    :param connect: stream to a viewer running at this URL.
    :param port: the port of a spawned viewer.
    """

    rrd: str | Path | None = None
    viewer: bool = False
    connect: str | None = None
    port: int = DEFAULT_PORT

    @property
    def any(self) -> bool:
        return bool(self.rrd or self.viewer or self.connect)

    @property
    def live(self) -> bool:
        return bool(self.viewer or self.connect)


def rerun_off() -> bool:
    """Rerun's own switch: ``RERUN=off`` (or 0, false, no) turns every recording off.

    The SDK would then ignore each call with a warning (and refuse a blueprint);
    the bench instead asks for no telemetry at all, so the run is the same and
    quiet, and nothing is written.
    """
    return os.environ.get("RERUN", "").strip().lower() in ("0", "false", "off", "no")


def sinks_from(args: argparse.Namespace) -> Sinks:
    if rerun_off():
        return Sinks()
    return Sinks(rrd=getattr(args, "rrd", None), viewer=bool(getattr(args, "viewer", False)),
                 connect=getattr(args, "connect", None))


def recording_name(command: str, *parts: str | None, start: float | None = None) -> str:
    """What a recording holds, as the viewer lists it: ``dyrac sim, mode A, operator step,
    2026-12-15 20:55:01 UTC`` (the command, what it ran, its start in UTC)."""
    when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(time.time() if start is None else start))
    return ", ".join([f"dyrac {command}", *(p for p in parts if p), when])
