"""Where the participant's screen goes: the Rerun task view, or a console.

Both are :class:`~dyrac.experiment.domain.task.BlockTask` listeners (a callable per
:class:`~dyrac.experiment.domain.task.TaskEvent`):

* :class:`TaskViewListener` drives :class:`dyrac.telemetry.taskview.TaskView` (the
  Rerun task view: target ring or box, instruction line, result line; the
  telemetry consumer draws the cursor from the trace). The dynamic task's
  start position is shown as a ring (where to go) with its own instruction;
  the box replaces it when the strike may begin.
* :class:`ConsoleListener` prints the instruction and result lines: the
  bench operator's view when no viewer is open.

Nothing here imports Rerun: :class:`TaskViewListener` is handed a task view.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

from dyrac.experiment.domain.task import TaskEvent


class TaskViewListener:
    """Puts a block's events on a telemetry task view (``telemetry.taskview.TaskView``)."""

    def __init__(self, view: Any, title: str = "") -> None:
        self.view = view
        self.title = title

    def __call__(self, ev: TaskEvent) -> None:
        v, t = self.view, ev.t
        if ev.kind == "block_start":
            v.clear_target(t)
            head = f"{self.title}: " if self.title else ""
            v.instruction(t, f"{head}{ev.block.condition} ({ev.block.phase} block {ev.block.block}): "
                             f"{ev.instruction}")
            v.result(t, "")
        elif ev.kind == "target":
            v.ring(t, ev.target)
            v.instruction(t, ev.instruction)
        elif ev.kind == "start":
            v.ring(t, ev.marker_position)
            v.instruction(t, "Go to the start position")
        elif ev.kind == "strike":
            v.box(t, ev.target)
            v.instruction(t, ev.instruction)
        elif ev.kind == "result":
            v.result(t, ev.text)
        elif ev.kind == "block_end":
            v.clear_target(t)
            v.instruction(t, "Block done: rest, then get ready for the next one")


class ConsoleListener:
    """Prints what the participant's screen says (bench, without a viewer)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream

    def __call__(self, ev: TaskEvent) -> None:
        out = self.stream or sys.stdout
        if ev.kind == "block_start":
            print(f"  {ev.instruction}", file=out, flush=True)
        elif ev.kind == "result":
            print(f"  {ev.text}", file=out, flush=True)
        elif ev.kind == "block_end":
            print("  block done", file=out, flush=True)
