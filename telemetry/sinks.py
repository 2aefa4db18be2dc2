"""Where a recording goes: a file, a spawned viewer, a viewer at a URL.

Plain values without Rerun, shared by the command-line options
(:mod:`dyrac.telemetry.options`) and the recording (:mod:`dyrac.telemetry.recording`).
"""

from __future__ import annotations

import argparse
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


def sinks_from(args: argparse.Namespace) -> Sinks:
    return Sinks(rrd=getattr(args, "rrd", None), viewer=bool(getattr(args, "viewer", False)),
                 connect=getattr(args, "connect", None))
