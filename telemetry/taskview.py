"""The participant's screen, in a Rerun 2-D view.

The paper's user interface: one line of instructions, a cursor whose
position is the tool's (the handle's rotation mapped linearly to a
position on the screen), and a target that depends on the task: a ring to
follow for the precision task, a box to hit for the dynamic task; the
result after every trial. Here the screen's vertical axis is the position
in rad, upward positive as on the paper's figure (Rerun's 2-D views have y
pointing down, so the screen y is minus the position).

Sizes, in rad on that axis, after the paper's figure of the interface
(cursor radius 0.5, ring 0.5 to 0.7, box 2 x 0.8, in the figure's units):

* cursor radius :data:`CURSOR_RADIUS` = 0.03 rad, the precision task's
  tolerance, so "the cursor fills the ring" means "within tolerance";
* target ring from 0.03 to 0.042 rad around the target;
* target box 0.16 x 0.064 rad, its lower edge :data:`CURSOR_RADIUS` above
  the wall, so the cursor touches the box when the tool touches the wall.

A task runner (or ``dyrac sim``) drives the screen through :class:`TaskView`.
Its methods only queue the change, stamped with bench time; they are cheap
and safe from any thread, the loop's included. The telemetry consumer
draws them (:func:`draw`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from . import paths

CURSOR_RADIUS = 0.03
RING_INNER = CURSOR_RADIUS
RING_OUTER = 0.042
BOX_HALF_SIZE = (0.08, 0.032)
SCREEN_X = (-0.4, 0.4)
#: visible screen range (screen y, i.e. minus position): positions -0.95 .. +0.95 rad
SCREEN_Y = (-0.95, 0.95)
INSTRUCTION_POSITION = 0.85  #: rad, where the instruction line sits
RESULT_POSITION = -0.85  #: rad, where the result line sits

CURSOR_COLOR = (40, 110, 230)  # blue, as in the paper's figure
RING_COLOR = (150, 90, 40)  # brown
BOX_COLOR = (50, 200, 100)  # green
TEXT_COLOR = (230, 230, 230)
SCREEN_COLOR = (120, 120, 120)


def screen_y(position: float | np.ndarray) -> float | np.ndarray:
    """Screen y of a position in rad (Rerun's 2-D y points down)."""
    return -position


@dataclass(frozen=True)
class TaskEvent:
    t: float  #: bench time, s
    kind: str  #: "ring", "box", "clear", "instruction", "result"
    value: Any


class TaskView:
    """What the participant sees, changed at bench times; drawn by the consumer."""

    def __init__(self) -> None:
        self._events: list[TaskEvent] = []
        self._lock = threading.Lock()

    def _put(self, t: float, kind: str, value: Any) -> None:
        with self._lock:
            self._events.append(TaskEvent(float(t), kind, value))

    def ring(self, t: float, position: float) -> None:
        """Show the precision target ring at ``position`` rad from bench time ``t`` s."""
        self._put(t, "ring", float(position))

    def box(self, t: float, wall_position: float) -> None:
        """Show the dynamic target box, its impact surface at ``wall_position`` rad."""
        self._put(t, "box", float(wall_position))

    def clear_target(self, t: float) -> None:
        """No target from ``t`` on."""
        self._put(t, "clear", None)

    def instruction(self, t: float, text: str) -> None:
        """The instruction line (e.g. ``Follow the target!``)."""
        self._put(t, "instruction", str(text))

    def result(self, t: float, text: str) -> None:
        """The result line shown after a trial."""
        self._put(t, "result", str(text))

    def drain(self) -> list[TaskEvent]:
        """The queued changes, in time order, removed from the queue."""
        with self._lock:
            out, self._events = self._events, []
        return sorted(out, key=lambda e: e.t)


def _ring_strip(position: float, n: int = 64) -> np.ndarray:
    r = 0.5 * (RING_INNER + RING_OUTER)
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.column_stack([r * np.cos(a), screen_y(position) + r * np.sin(a)])


def draw_static(rec: rr.RecordingStream) -> None:
    """The screen frame and the cursor's look (static: they never change)."""
    w = SCREEN_X[1] - SCREEN_X[0]
    h = SCREEN_Y[1] - SCREEN_Y[0]
    rec.log(paths.TASK_SCREEN, rr.Boxes2D(centers=[(0.5 * (SCREEN_X[0] + SCREEN_X[1]),
                                                    0.5 * (SCREEN_Y[0] + SCREEN_Y[1]))],
                                          half_sizes=[(0.5 * w, 0.5 * h)], colors=[SCREEN_COLOR],
                                          radii=[0.003], draw_order=0.0), static=True)
    rec.log(paths.TASK_CURSOR, rr.Points2D.from_fields(radii=[CURSOR_RADIUS], colors=[CURSOR_COLOR],
                                                        draw_order=40.0), static=True)


def _time(rec: rr.RecordingStream, t: float) -> None:
    rec.set_time(paths.TIMELINE, duration=np.timedelta64(int(round(t * 1e9)), "ns"))


def draw(rec: rr.RecordingStream, event: TaskEvent) -> None:
    """Draw one change of the screen at its bench time."""
    _time(rec, event.t)
    if event.kind == "ring":
        rec.log(paths.TASK_BOX, rr.Clear(recursive=False))
        rec.log(paths.TASK_RING, rr.LineStrips2D([_ring_strip(event.value)],
                                                 radii=[0.5 * (RING_OUTER - RING_INNER)],
                                                 colors=[RING_COLOR], draw_order=20.0))
    elif event.kind == "box":
        hx, hy = BOX_HALF_SIZE
        centre = (0.0, float(screen_y(event.value + CURSOR_RADIUS + hy)))
        rec.log(paths.TASK_RING, rr.Clear(recursive=False))
        rec.log(paths.TASK_BOX, rr.Boxes2D(centers=[centre], half_sizes=[(hx, hy)],
                                           colors=[BOX_COLOR], radii=[0.006], draw_order=20.0))
    elif event.kind == "clear":
        rec.log(paths.TASK_RING, rr.Clear(recursive=False))
        rec.log(paths.TASK_BOX, rr.Clear(recursive=False))
    elif event.kind in ("instruction", "result"):
        path = paths.TASK_INSTRUCTION if event.kind == "instruction" else paths.TASK_RESULT
        where = INSTRUCTION_POSITION if event.kind == "instruction" else RESULT_POSITION
        rec.log(path, rr.TextDocument(event.value))
        rec.log(f"{path}/label", rr.Points2D([(0.0, float(screen_y(where)))], radii=[0.001],
                                             colors=[TEXT_COLOR], labels=[event.value],
                                             show_labels=True))
    else:
        raise ValueError(f"unknown task view change {event.kind!r}")


def send_cursor(rec: rr.RecordingStream, times_ns: np.ndarray, tool_pos: np.ndarray) -> None:
    """The cursor at the tool position, one row per given time."""
    if len(times_ns) == 0:
        return
    pos = np.column_stack([np.zeros(len(tool_pos)), screen_y(tool_pos)])
    rec.send_columns(paths.TASK_CURSOR,
                     indexes=[rr.TimeColumn(paths.TIMELINE, duration=times_ns.view("timedelta64[ns]"))],
                     columns=rr.Points2D.columns(positions=pos))
