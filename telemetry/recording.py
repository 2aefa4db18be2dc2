"""Opening a Rerun recording with its sinks: a file, a spawned viewer, a running viewer.

``--rrd FILE``, ``--viewer`` and ``--connect URL`` may be combined; every
sink receives the same stream, the default blueprint included. Failures
are :class:`TelemetryError` with a one-line message, raised before the run
starts:

* ``--viewer`` starts the ``rerun`` viewer (the one installed with the
  rerun-sdk package) on port 9876, or uses the viewer already listening
  there. Where no viewer can open a window (Linux without ``DISPLAY`` or
  ``WAYLAND_DISPLAY``) it says so instead of starting a viewer that dies.
* ``--connect URL`` streams to a viewer already running, e.g. one started
  by hand with ``rerun`` (default URL ``rerun+http://127.0.0.1:9876/proxy``).
  The address is checked for a listener first.

Rerun's own environment convention holds: ``RERUN=off`` disables logging.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import rerun as rr

from . import TelemetryError
from .sinks import DEFAULT_PORT, DEFAULT_URL, Sinks, viewer_url

APP_ID = "dyrac"

__all__ = ["APP_ID", "DEFAULT_PORT", "DEFAULT_URL", "Sinks", "TelemetryError", "close_recording",
           "open_recording", "spawn_viewer", "viewer_url"]


def _listening(host: str, port: int, timeout: float = 0.5) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _host_port(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise TelemetryError(f"--connect: {url!r} is not a Rerun viewer URL "
                             f"(like {DEFAULT_URL})")
    try:
        port = u.port
    except ValueError:
        raise TelemetryError(f"--connect: {url!r} has an invalid port") from None
    if port is None:
        port = 443 if u.scheme == "rerun+https" else (DEFAULT_PORT if u.scheme == "rerun+http" else 443)
    return u.hostname, port


def _viewer_executable() -> str | None:
    beside = Path(sys.executable).with_name("rerun")  # installed with rerun-sdk in this environment
    if beside.exists():
        return str(beside)
    return shutil.which("rerun")


def spawn_viewer(recording: rr.RecordingStream, port: int = DEFAULT_PORT,
                 wait: float = 15.0) -> str:
    """A viewer listening on ``port`` (started unless one is there); returns its URL."""
    url = viewer_url(port)
    if _listening("127.0.0.1", port):
        return url
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise TelemetryError("--viewer: no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY "
                             "are unset); write a recording with --rrd FILE, or stream to a viewer "
                             "running elsewhere with --connect URL")
    exe = _viewer_executable()
    if exe is None:
        raise TelemetryError("--viewer: the rerun viewer executable is not installed "
                             "(it comes with the rerun-sdk package)")
    try:
        rr.spawn(port=port, connect=False, executable_path=exe, recording=recording)
    except Exception as exc:  # the SDK raises RuntimeError with several lines
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TelemetryError(f"--viewer: cannot start the viewer: {first}") from None
    deadline = time.monotonic() + wait
    while not _listening("127.0.0.1", port):
        if time.monotonic() > deadline:
            raise TelemetryError(f"--viewer: the viewer did not start listening on port {port} "
                                 f"within {wait:g} s")
        time.sleep(0.1)
    return url


def open_recording(sinks: Sinks, blueprint: Any = None, app_id: str = APP_ID,
                   recording_id: str | None = None, name: str | None = None) -> rr.RecordingStream:
    """A recording stream writing to ``sinks``, with ``blueprint`` as its default layout.

    :param app_id: Rerun's application id: ``dyrac`` for runs of the loop,
        ``dyrac-monitor`` for the bus monitor (the viewer groups recordings by it).
    :param name: the recording's name in the viewer (:func:`recording_name`).
    """
    rec = rr.RecordingStream(app_id, recording_id=recording_id or uuid.uuid4().hex)
    # one timeline, bench time, set explicitly on everything (no wall-clock log_time/log_tick)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    targets: list[Any] = []
    if sinks.rrd:
        path = Path(sinks.rrd)
        if not path.parent.is_dir():
            raise TelemetryError(f"--rrd: folder {path.parent} does not exist")
        targets.append(rr.FileSink(str(path)))
    if sinks.viewer:
        targets.append(rr.GrpcSink(spawn_viewer(rec, sinks.port)))
    if sinks.connect:
        host, port = _host_port(sinks.connect)
        if not _listening(host, port, timeout=2.0):
            raise TelemetryError(f"--connect: no Rerun viewer is listening at {sinks.connect}")
        if not (sinks.viewer and port == sinks.port and host in ("127.0.0.1", "localhost")):
            targets.append(rr.GrpcSink(sinks.connect))
    rr.set_sinks(*targets, recording=rec)
    if name:
        rec.send_recording_name(name)
    if blueprint is not None:
        rec.send_blueprint(blueprint)
    return rec


def close_recording(rec: rr.RecordingStream, path: str | Path | None = None) -> None:
    """Flush everything and close the sinks (an .rrd gets its footer).

    The SDK's file writer stops when its file cannot be written (a full disk, an I/O error)
    and the flush says so with a :class:`RuntimeError`: that is
    :class:`dyrac.hal.files.WriteError` here (exit status 3 in the commands), naming ``path``.
    """
    try:
        rec.flush()
    except RuntimeError as exc:
        from dyrac.hal.files import WriteError

        raise WriteError(5, f"{path or 'the recording'}: writing the Rerun recording failed "
                            f"({exc}: a full disk or an I/O error); it ends where the write failed") from None
    finally:
        rec.disconnect()
