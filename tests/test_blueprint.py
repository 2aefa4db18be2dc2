"""The default layouts say what each view is, and a plot holds one kind of quantity.

The blueprints are walked as the SDK builds them (containers and views); each time-series
view's entities are traced back to their unit: a trace column's (loop/trace.py's table), a
signal's (the DBC), or the health series' own.
"""

from __future__ import annotations

import pytest
import rerun.blueprint as rrb

from dyrac.dbc import load_protocol
from dyrac.loop.trace import COLUMN_INFO
from dyrac.telemetry import paths
from dyrac.telemetry.blueprint import monitor_blueprint, run_blueprint
from dyrac.telemetry.labels import message_view, unit_name

PROTOCOL = load_protocol()
#: the unit of every non-trace, non-signal series a layout may plot
SERIES_UNITS = {paths.BUS_RX_FPS: "frames/s", paths.BUS_TX_FPS: "frames/s", paths.BUS_ERRORS: "count",
                paths.TIMING_PERIOD: "us", paths.TIMING_LATENESS: "us", paths.TIMING_OVERRUNS: "count",
                paths.TIMING_SPEED: "bench s per wall s"}


def views(bp: rrb.Blueprint) -> list:
    out, todo = [], [bp.root_container]
    while todo:
        item = todo.pop()
        if isinstance(item, rrb.Container):
            todo.extend(item.contents)
        else:
            out.append(item)
    return out


def entities(view) -> list[str]:
    contents = view.contents if isinstance(view.contents, list) else [view.contents]
    return [c.removeprefix("+ ").removeprefix("/") for c in contents]


def unit_of(entity: str) -> str:
    if entity.startswith(paths.TRACE + "/"):
        return COLUMN_INFO[entity.split("/", 1)[1]][0]
    if entity in SERIES_UNITS:
        return SERIES_UNITS[entity]
    _, message, signal_name = entity.split("/")
    codec = next(m for m in PROTOCOL.messages if m.name == message)
    return unit_name(next(s for s in codec.signals if s.name == signal_name).unit)


def check_layout(bp: rrb.Blueprint) -> list:
    vs = views(bp)
    names = [v.name for v in vs]
    assert all(names) and len(set(names)) == len(names), names  # every view named, once
    for v in vs:
        if v.class_identifier == "TimeSeries":
            units = {unit_of(e) for e in entities(v)}
            assert len(units) == 1, (v.name, units)  # one axis: one kind of quantity
    return vs


@pytest.mark.parametrize("realtime", [False, True])
@pytest.mark.slow
def test_run_layout_one_unit_per_plot_and_every_view_named(realtime):
    vs = check_layout(run_blueprint(realtime=realtime))
    names = {v.name for v in vs}
    kinds = {v.class_identifier for v in vs}
    assert {"TimeSeries", "StateTimeline", "TextLog", "TextDocument", "2D"} <= kinds
    assert any("E2E status" in n for n in names) and any("Node states" in n for n in names)
    timing = {"Cycle period (us)", "Lateness behind the deadline (us)", "Overruns since the start (count)"}
    assert timing <= names if realtime else (not timing & names and "Clock" in names)


@pytest.mark.slow
def test_monitor_layout_one_unit_per_plot_and_labels_apart():
    views_ = [message_view(c) for c in PROTOCOL.messages]
    vs = check_layout(monitor_blueprint(views_))
    plotted = {e for v in vs if v.class_identifier == "TimeSeries" for e in entities(v)}
    for hidden in ("ACTUATOR_IDENTITY/DbcHash", "ACTUATOR_IDENTITY/ProtocolMajor", "NODE_CTRL/Command",
                   "ACTUATOR_STATUS/State", "ACTUATOR_STATUS/Faults"):
        assert f"{paths.BUS}/{hidden}" not in plotted, hidden
    labels = next(v for v in vs if v.class_identifier == "StateTimeline" and "Labels" in v.name)
    assert {f"{paths.BUS}/ACTUATOR_IDENTITY/identity", f"{paths.BUS}/NODE_CTRL/Command",
            f"{paths.BUS}/HANDLE_STATUS/State"} <= set(entities(labels))


def test_the_check_fails_a_plot_that_mixes_quantities():
    # the monitor's layout before: a message's signals on one plot (hash and version together)
    mixed = rrb.Blueprint(rrb.TimeSeriesView(name="ACTUATOR_IDENTITY", origin="/", contents=[
        f"+ /{paths.signal_path('JOINT_STATE', 'ToolPos')}", f"+ /{paths.signal_path('JOINT_STATE', 'ToolVel')}"]))
    with pytest.raises(AssertionError):
        check_layout(mixed)
