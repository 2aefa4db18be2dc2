"""The recordings looked at with the real Rerun viewer: every view of the layout shows data.

The viewer that comes with rerun-sdk runs headless (drawn offscreen with Mesa's software
Vulkan driver: Debian's ``mesa-vulkan-drivers``, installed by scripts/test), opens the
recording, and each view of the recording's own layout is photographed twice: with the
recording's data, and as its empty panel (the same layout with the view's contents emptied).
A view that shows nothing looks like its empty panel; the test fails it, and keeps both
pictures for a person to see. Skipped where the viewer cannot draw (no Vulkan driver).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.telemetry.render import RenderError, software_vulkan, view_report, viewer_executable

from .test_blueprint import views

try:
    viewer_executable()
    _why = None if software_vulkan() else "no Vulkan driver for the viewer (apt-get install mesa-vulkan-drivers)"
except RenderError as exc:
    _why = str(exc)
pytestmark = pytest.mark.skipif(_why is not None, reason=f"cannot render: {_why}")

#: a view whose picture differs from its empty panel in fewer pixels than this shows nothing
SHOWS_DATA = 0.005
DYRAC = [sys.executable, "-m", "dyrac"]
#: the faulted strike: every 4th JOINT_STATE corrupted for 100 ms, then a set-point blackout
FAULTED = ["sim", "--operator", "strike", "--wall", "0.3", "--mode", "A", "--duration", "2",
           "--fault", "flip:JOINT_STATE@0.6-0.7,every=4", "--fault", "drop:JOINT_CMD@1.0-1.2"]


def _dyrac(*args: str) -> None:
    out = subprocess.run(DYRAC + list(args), capture_output=True, text=True, timeout=300)
    assert out.returncode in (0, 1), out.stderr


def _check(shots, keep: Path, expected: set[str]) -> None:
    keep.mkdir(exist_ok=True)
    assert {s.name for s in shots} == expected  # every view of the layout was looked at
    empty = []
    for s in shots:
        s.save(keep)
        assert not s.reports, (s.name, s.reports)
        if s.differing < SHOWS_DATA:
            empty.append(f"{s.name} ({s.differing:.4f})")
    assert not empty, f"views that show nothing: {empty}; pictures in {keep}"


@pytest.mark.slow
def test_every_view_of_a_faulted_run_shows_data(tmp_path):
    from dyrac.telemetry.blueprint import run_blueprint

    rrd = tmp_path / "faulted.rrd"
    _dyrac(*FAULTED, "--rrd", str(rrd))
    _check(view_report(rrd), tmp_path / "views", {v.name for v in views(run_blueprint(realtime=False))})


@pytest.mark.slow
def test_every_view_of_the_monitor_shows_data(tmp_path):
    from dyrac.dbc import load_protocol
    from dyrac.telemetry.blueprint import monitor_blueprint
    from dyrac.telemetry.labels import message_view

    log, rrd = tmp_path / "faulted.blf", tmp_path / "bus.rrd"
    _dyrac(*FAULTED, "--log", str(log))
    _dyrac("monitor", "--log", str(log), "--rrd", str(rrd))
    layout = monitor_blueprint([message_view(c) for c in load_protocol().messages])
    _check(view_report(rrd), tmp_path / "views", {v.name for v in views(layout)})


@pytest.mark.slow
def test_a_view_without_its_data_is_caught(tmp_path, monkeypatch):
    # the same run with the node states left out of the recording: their view is an empty panel
    from dyrac.harness.config import load_config
    from dyrac.harness.rig import SimRig
    from dyrac.telemetry.session import RunTelemetry
    from dyrac.telemetry.sinks import Sinks
    from dyrac.telemetry.writer import RunWriter

    monkeypatch.setattr(RunWriter, "state", lambda self, t, lane, text: None)
    rrd = tmp_path / "no-states.rrd"
    cfg = load_config(overrides={"operator.profile": "step"})
    tele = RunTelemetry(Sinks(rrd=rrd), interval=None)
    with SimRig(cfg) as rig:
        result = rig.run(cfg, 0.6, listeners=[tele.listener])
    tele.finish(result)
    shots = view_report(rrd, only={"Node states and mode", "Position (rad)"})
    by_name = {s.name: s.differing for s in shots}
    assert by_name["Node states and mode"] < SHOWS_DATA <= by_name["Position (rad)"], by_name
