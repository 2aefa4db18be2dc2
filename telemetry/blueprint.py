"""The default layouts the viewer opens with: nobody has to arrange panels.

A run (``dyrac sim``, ``dyrac run``)::

    +--------------------+-----------------------------+--------------------+
    |                    | position: handle, joint set,| tabs: loop timing, |
    |  task view         |   joint, tool               |   bus frames/s,    |
    |  (cursor, target,  | velocity: handle, tool      |   bus errors,      |
    |   instruction and  | torque: commanded, applied, |   node states,     |
    |   result lines)    |   spring                    |   other columns    |
    |                    | stiffness | damping         |                    |
    +--------------------+                             |                    |
    |  events            |                             |                    |
    +--------------------+-----------------------------+--------------------+

The monitor (``dyrac monitor``): the signals of every message, one plot per
message, beside the bus health plots.
"""

from __future__ import annotations

from typing import Iterable

import rerun.blueprint as rrb

from dyrac.loop.trace import COLUMNS

from . import paths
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


def _series(name: str, columns: Iterable[str]) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/",
                              contents=[f"+ /{paths.trace_path(c)}" for c in columns])


def _plot(name: str, *entity_paths: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ /{p}" for p in entity_paths])


def task_view() -> rrb.Spatial2DView:
    return rrb.Spatial2DView(name="Task view", origin=f"/{paths.TASK}",
                             visual_bounds=rrb.VisualBounds2D(x_range=SCREEN_X, y_range=SCREEN_Y))


def run_blueprint(columns: tuple[str, ...] = COLUMNS, realtime: bool = False) -> rrb.Blueprint:
    """The layout of a run; the right column opens on loop timing in real time, else bus health."""
    shown = {c for _, cols in KEY_PLOTS + IMPEDANCE_PLOTS for c in cols}
    others = [c for c in columns if c not in shown and c != "t"]
    left = rrb.Vertical(task_view(), rrb.TextLogView(name="Events", origin=f"/{paths.EVENTS}"),
                        row_shares=[3, 1])
    centre = rrb.Vertical(*(_series(n, c) for n, c in KEY_PLOTS),
                          rrb.Horizontal(*(_series(n, c) for n, c in IMPEDANCE_PLOTS)),
                          row_shares=[1, 1, 1, 1])
    right = rrb.Tabs(
        rrb.Vertical(_plot("Period, lateness (us)", paths.TIMING_PERIOD, paths.TIMING_LATENESS),
                     _plot("Overruns, wall time per cycle (us)", paths.TIMING_OVERRUNS,
                           paths.TIMING_WALL), name="Loop timing"),
        rrb.Vertical(_plot("Received frames/s", paths.BUS_RX_FPS),
                     _plot("Sent frames/s", paths.BUS_TX_FPS),
                     _plot("Errors (cumulative)", paths.BUS_ERRORS), name="Bus health"),
        rrb.StateTimelineView(name="Node states", origin=f"/{paths.STATE}"),
        _series("Other trace columns", others),
        name="Loop and bus", active_tab=0 if realtime else 1)  # by index: tab names match views only
    return rrb.Blueprint(rrb.Horizontal(left, centre, right, column_shares=[2, 3, 2]), *_panels())


def _panels() -> tuple:
    # room for the views: the time panel stays (scrubbing), the side panels fold away
    return (rrb.TimePanel(state="expanded"), rrb.BlueprintPanel(state="collapsed"),
            rrb.SelectionPanel(state="collapsed"))


def monitor_blueprint(messages: Iterable[tuple[str, tuple[str, ...]]]) -> rrb.Blueprint:
    """One plot per message (its signals), and the health plots."""
    plots = [rrb.TimeSeriesView(name=name, origin=f"/{paths.BUS}/{name}",
                                contents=[f"+ $origin/{s}" for s in signals])
             for name, signals in messages if signals]
    health = rrb.Vertical(_plot("Received frames/s", paths.BUS_RX_FPS),
                          _plot("Errors (cumulative)", paths.BUS_ERRORS),
                          rrb.TextLogView(name="Events", origin=f"/{paths.EVENTS}"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Grid(*plots), health, column_shares=[3, 1]), *_panels())
