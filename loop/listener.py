"""What a running loop tells the objects given to it when it is built.

A listener subclasses :class:`LoopListener` and overrides what it needs; the
loop calls only the methods that were overridden (an unused hook costs
nothing per cycle). Listeners read what the loop and hal publish: the
cycle's :class:`~dyrac.loop.trace.CycleRow`, node status changes as hal saw
them, the halt and its reason, the result. None of them replaces another
object's handler.

The loop calls them from its own thread, inside the cycle: ``on_cycle`` and
``on_node_state`` must be short and must not raise (an exception there
halts the run like any other error in the cycle). Work that takes longer
belongs on the listener's own thread (the telemetry consumer does that).

Order of calls in a run::

    on_start(loop)                     before the first cycle
    on_node_state(k, node, status)*    in the cycle whose read saw the change
    on_cycle(row)                      once per cycle, after the cycle's write
    on_halt(k, reason)                 once, when the loop starts halting
    on_end(result)                     after the last frame (also after a failure)
"""

from __future__ import annotations

from typing import Any

from dyrac.hal.devices import NodeStatus

from .row import CycleRow


class LoopListener:
    """Base class of the loop's listeners: every hook does nothing."""

    def on_start(self, loop: Any) -> None:
        """The :class:`~dyrac.loop.runner.TeleopLoop` is about to run its first cycle."""

    def on_cycle(self, row: CycleRow) -> None:
        """One cycle done: what was measured and what was commanded."""

    def on_node_state(self, cycle: int, node: str, status: NodeStatus) -> None:
        """A node reported a new state or new faults (``node``: ``actuator``, ``handle``)."""

    def on_halt(self, cycle: int, reason: str | None) -> None:
        """The loop began halting into its safe state (``reason`` None: a requested stop)."""

    def on_end(self, result: Any) -> None:
        """The run is over (a :class:`~dyrac.loop.runner.RunResult`): every node was told to disable."""


def overridden(listeners: Any, hook: str) -> tuple[Any, ...]:
    """The bound ``hook`` methods of the listeners that override it."""
    base = getattr(LoopListener, hook)
    return tuple(getattr(x, hook) for x in listeners
                 if getattr(type(x), hook, base) is not base)
