"""The default layouts the viewer opens with: nobody has to arrange panels.

A run (``dyrac sim``, ``dyrac run``)::

    +--------------------+-----------------------------+-------------------------------+
    |  task view         | Position (rad): handle,     | tabs:                         |
    |  (cursor, target,  |   joint set, joint, tool    |  Loop timing (period,         |
    |   instruction and  | Velocity (rad/s)            |    lateness, overruns; or the |
    |   result lines)    | Torque (N m)                |    lockstep note and speed)   |
    +--------------------+ Stiffness | Damping         |  Bus health: E2E status per   |
    |  node states       |                             |    message, errors (count)    |
    +--------------------+                             |  Frame rates: received, sent  |
    |  events            |                             |  Missing inputs, Guide        |
    +--------------------+-----------------------------+-------------------------------+

Every view is named for what it shows and in which unit; one plot holds one
kind of quantity (its y axis has one unit). The ``Guide`` tab says the same
in words (:func:`run_guide`, logged as the recording's ``guide`` document).

The monitor (``dyrac monitor``): one plot per message and unit of its
signals, a timeline of the enumerated signals' labels (node statuses,
commands, identities), each message's E2E status, the bus health, events.
"""

from __future__ import annotations

from typing import Iterable

import rerun.blueprint as rrb

from dyrac.loop.trace import COLUMN_INFO, COLUMNS

from . import paths
from .labels import MessageView
from .taskview import SCREEN_X, SCREEN_Y

#: plots of the central column: (title, trace columns)
KEY_PLOTS = (
    ("Position (rad)", ("handle_pos", "joint_pos_set", "joint_pos", "tool_pos")),
    ("Velocity (rad/s)", ("handle_vel", "tool_vel", "handle_speed_f")),
    ("Torque (N m)", ("handle_torque_cmd", "handle_torque", "spring_torque")),
)
IMPEDANCE_PLOTS = (
    ("Stiffness (N m/rad)", ("k_set", "k")),
    ("Damping (N m s/rad)", ("b_set", "b")),
)
#: trace columns no plot shows: the cycle number is the timeline itself
NOT_PLOTTED = ("t", "cycle")
#: short titles of the other columns' plots (a tab's title must fit)
SHORT_TITLES = {"missing": "Missing inputs per cycle (count)"}

E2E_VIEW = "E2E status of each message received (worst frame per 50 ms)"
RX_VIEW = "Frames received per second, per message"
TX_VIEW = "Frames sent per second, per message"
ERRORS_VIEW = "Bus errors since the start (count)"
STATES_VIEW = "Node states and mode"
PERIOD_VIEW = "Cycle period (us)"
LATENESS_VIEW = "Lateness behind the deadline (us)"
OVERRUNS_VIEW = "Overruns since the start (count)"
CLOCK_VIEW = "Clock"
SPEED_VIEW = "Speed (bench s per wall s)"


def _series(name: str, columns: Iterable[str]) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/",
                              contents=[f"+ /{paths.trace_path(c)}" for c in columns])


def _plot(name: str, *entity_paths: str, legend: bool = True) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ /{p}" for p in entity_paths],
                              plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop, visible=legend))


def events_view() -> rrb.TextLogView:
    """The events: level and text (the entity is always ``events``)."""
    from rerun.blueprint.encodings import TextLogColumn

    return rrb.TextLogView(name="Events", origin=f"/{paths.EVENTS}", columns=rrb.TextLogColumns(
        text_log_columns=[TextLogColumn("LogLevel"), TextLogColumn("Body"),
                          TextLogColumn("EntityPath", visible=False)]))


def task_view() -> rrb.Spatial2DView:
    return rrb.Spatial2DView(name="Task view", origin=f"/{paths.TASK}",
                             visual_bounds=rrb.VisualBounds2D(x_range=SCREEN_X, y_range=SCREEN_Y))


def other_plots(columns: tuple[str, ...] = COLUMNS) -> list[tuple[str, tuple[str, ...]]]:
    """(title, columns) of the trace columns the central plots leave out, one plot per unit."""
    shown = {c for _, cols in KEY_PLOTS + IMPEDANCE_PLOTS for c in cols} | set(NOT_PLOTTED)
    by_unit: dict[str, list[str]] = {}
    for c in columns:
        if c not in shown:
            by_unit.setdefault(COLUMN_INFO.get(c, ("1", c))[0], []).append(c)
    out = []
    for unit, cols in by_unit.items():
        if len(cols) == 1 and cols[0] in SHORT_TITLES:
            out.append((SHORT_TITLES[cols[0]], tuple(cols)))
            continue
        what = COLUMN_INFO[cols[0]][1] if len(cols) == 1 and cols[0] in COLUMN_INFO else ", ".join(cols)
        out.append((f"{what[:1].upper()}{what[1:]} ({'count' if unit == '1' else unit})", tuple(cols)))
    return out


def run_guide(realtime: bool, columns: tuple[str, ...] = COLUMNS) -> str:
    """What each view of :func:`run_blueprint` shows, as a Markdown document."""
    timing = (f"* **{PERIOD_VIEW}**, **{LATENESS_VIEW}**: per cycle, from the real-time clock's "
              "wake-ups; lateness is the wake-up after the cycle's deadline (t0 + k ms).\n"
              f"* **{OVERRUNS_VIEW}**: cycles that started after the next deadline.\n") if realtime else (
              f"* **{CLOCK_VIEW}**: lockstep: simulated time, cycle k at k ms whenever it runs; "
              "there is no wall-clock timing to show.\n"
              f"* **{SPEED_VIEW}**: how fast the simulation ran, per 50 ms of bench time "
              "(10 means ten times real time).\n")
    others = "".join(f"* **{title}**: the trace's `{'`, `'.join(cols)}`.\n" for title, cols in other_plots(columns))
    return (
        "# What each view shows\n\n"
        "Time is `bench_time`: cycle x 1 ms (simulated in lockstep, real on the bench).\n\n"
        "## Left and centre\n\n"
        "* **Task view**: the participant's screen: the tool as the cursor, the target ring "
        "(precision task) or box (dynamic task), the instruction and the result.\n"
        f"* **{STATES_VIEW}**: each node's lifecycle state and fault bits as it reported them "
        "(FAULT red, ENABLED green, READY amber, DISABLED grey), and the impedance mode.\n"
        "* **Events**: the mode, every node state change with its faults, injected faults and "
        "what detected them, limits applied, the halt and its reason, the end of the run.\n"
        "* **Position**, **Velocity**, **Torque**, **Stiffness**, **Damping**: the trace "
        "columns, as the loop read them from the bus and commanded them (set points `*_set`, "
        "`handle_torque_cmd`).\n\n"
        "## Bus health\n\n"
        f"* **{E2E_VIEW}**: per message the loop receives, the worst E2E Profile 5 status of "
        "its frames in each 50 ms: OK; OK_SOME_LOST (counter jumped, frames lost); REPEATED, "
        "WRONG_SEQUENCE (refused counters); ERROR (CRC or length: corruption, wrong data id); "
        "NO_NEW_DATA (a cyclic message sent nothing).\n"
        f"* **{ERRORS_VIEW}**: CRC errors, counter errors, lost frames, timeouts (missing cyclic "
        "inputs), error frames, unknown ids.\n\n"
        "## Frame rates\n\n"
        f"* **{RX_VIEW}**, **{TX_VIEW}**: per message, per 50 ms of bench time.\n\n"
        "## Loop timing\n\n" + timing + "\n## Other tabs\n\n" + others)


def run_blueprint(columns: tuple[str, ...] = COLUMNS, realtime: bool = False) -> rrb.Blueprint:
    """The layout of a run; the right column opens on loop timing in real time, else bus health."""
    left = rrb.Vertical(task_view(), rrb.StateTimelineView(name=STATES_VIEW, origin=f"/{paths.STATE}"),
                        events_view(), row_shares=[5, 2, 3])
    centre = rrb.Vertical(*(_series(n, c) for n, c in KEY_PLOTS),
                          rrb.Horizontal(*(_series(n, c) for n, c in IMPEDANCE_PLOTS)),
                          row_shares=[1, 1, 1, 1])
    if realtime:
        timing = rrb.Vertical(_plot(PERIOD_VIEW, paths.TIMING_PERIOD, legend=False),
                              _plot(LATENESS_VIEW, paths.TIMING_LATENESS, legend=False),
                              _plot(OVERRUNS_VIEW, paths.TIMING_OVERRUNS, legend=False), name="Loop timing")
    else:
        timing = rrb.Vertical(rrb.TextDocumentView(name=CLOCK_VIEW, origin=f"/{paths.TIMING_CLOCK}"),
                              _plot(SPEED_VIEW, paths.TIMING_SPEED, legend=False), row_shares=[1, 3],
                              name="Loop timing")
    bus = rrb.Vertical(rrb.StateTimelineView(name=E2E_VIEW, origin=f"/{paths.E2E}"),
                       _plot(ERRORS_VIEW, paths.BUS_ERRORS), row_shares=[3, 2], name="Bus health")
    rates = rrb.Vertical(_plot(RX_VIEW, paths.BUS_RX_FPS), _plot(TX_VIEW, paths.BUS_TX_FPS), name="Frame rates")
    tabs: list[rrb.Container | rrb.View] = [timing, bus, rates]
    tabs += [_series(title, cols) for title, cols in other_plots(columns)]
    tabs.append(rrb.TextDocumentView(name="Guide", origin=f"/{paths.GUIDE}"))
    right = rrb.Tabs(*tabs, name="Loop and bus", active_tab=0 if realtime else 1)  # by index
    return rrb.Blueprint(rrb.Horizontal(left, centre, right, column_shares=[2, 3, 3]), *_panels())


def _panels(timeline: str | None = None) -> tuple:
    # room for the views: the time panel keeps its bar (scrubbing), the side panels fold away
    return (rrb.TimePanel(state="collapsed", timeline=timeline), rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"))


MONITOR_E2E_VIEW = "E2E status of each message (on change)"
MONITOR_LABELS_VIEW = "Labels: node statuses, commands, identities, switches"


def message_plots(views: Iterable[MessageView]) -> list[tuple[str, list[str]]]:
    """(title, entity paths) of the monitor's signal plots: one per message and unit."""
    out = []
    for v in views:
        for unit, idx in v.quantities.items():
            out.append((f"{v.name} ({unit})", [paths.signal_path(v.name, v.codec.signals[i].name) for i in idx]))
    return out


def label_paths(views: Iterable[MessageView]) -> list[str]:
    return [paths.signal_path(v.name, n) for v in views for n in v.label_names()]


def monitor_guide(views: Iterable[MessageView]) -> str:
    views = list(views)
    plots = "".join(f"* **{t}**: `{'`, `'.join(p.rsplit('/', 1)[1] for p in ps)}`.\n"
                    for t, ps in message_plots(views))
    return ("# What each view shows\n\n"
            "Every frame on the bus, decoded with the DBC and checked with its own E2E receiver per "
            "message. Time: `capture_time` (the frames' timestamps from the first) and, once a SYNC "
            "was seen, `bench_time` (the last SYNC's cycle x 1 ms).\n\n"
            "## Signals (one plot per message and unit)\n\n" + plots +
            f"\n## Labels\n\n* **{MONITOR_LABELS_VIEW}**: enumerated signals as their names, each "
            "node's status (state and faults), each identity frame (protocol version, DBC hash, "
            "firmware).\n\n"
            f"## Health\n\n* **{MONITOR_E2E_VIEW}**: each message's E2E Profile 5 status, per frame, "
            "drawn where it changes.\n"
            f"* **{RX_VIEW}**, **{ERRORS_VIEW}**: per batch.\n* **Node states**, **Events**: the "
            "nodes' status changes.\n")


def monitor_blueprint(views: Iterable[MessageView]) -> rrb.Blueprint:
    """One plot per message and unit, the labels, the E2E statuses, health and events."""
    views = list(views)
    plots = [_plot(title, *ps) for title, ps in message_plots(views)]
    labels = rrb.StateTimelineView(name=MONITOR_LABELS_VIEW, origin="/",
                                   contents=[f"+ /{p}" for p in label_paths(views)])
    health = rrb.Tabs(
        rrb.StateTimelineView(name=MONITOR_E2E_VIEW, origin=f"/{paths.E2E}"),
        rrb.Vertical(_plot(RX_VIEW, paths.BUS_RX_FPS), _plot(ERRORS_VIEW, paths.BUS_ERRORS),
                     name="Rates and errors"),
        rrb.Vertical(rrb.StateTimelineView(name="Node states", origin=f"/{paths.STATE}"),
                     events_view(), name="Nodes"),
        rrb.TextDocumentView(name="Guide", origin=f"/{paths.GUIDE}"),
        name="Health", active_tab=0)
    left = rrb.Vertical(rrb.Grid(*plots), labels, row_shares=[3, 1])
    # on capture time: every frame has it (bench time only from the first SYNC on; identities come before)
    return rrb.Blueprint(rrb.Horizontal(left, health, column_shares=[3, 2]),
                         *_panels(timeline=paths.CAPTURE_TIMELINE))
