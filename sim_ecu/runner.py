"""Simulated nodes as stand-alone processes on any python-can channel.

Each node gets its own bus connection (as each firmware node has its own
controller) and its own thread, which blocks on the bus and serves frames
as they come. Physics still steps on SYNC, so a lockstep loop on the other
side of a vcan bus drives these nodes exactly as it drives the in-process
ones.

What only a process needs, because nobody else keeps its time: the node's own
clock, here the monotonic wall clock, passed to :meth:`SimNode.tick` after every
poll. From it come

* SYNC supervision: an ENABLED node whose SYNC stops for ``sync_timeout``
  seconds of wall time goes to FAULT (``SYNC_LOST``) and says so at once;
* an idle heartbeat: without SYNC, the status frame still goes out every
  ``idle_heartbeat`` seconds, so a listener sees the node (and its safe
  state) before a loop starts and after it died.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

from .node import SimNode


@dataclass(frozen=True)
class RunnerSettings:
    sync_timeout: float = 0.010  #: s without SYNC while ENABLED -> SYNC_LOST
    idle_heartbeat: float = 0.010  #: s between status frames while no SYNC comes
    poll: float = 0.001  #: s a node thread blocks on its bus at most


class NodeThread(threading.Thread):
    """Serves one node until ``stop`` is set."""

    def __init__(self, node: SimNode, settings: RunnerSettings, stop: threading.Event,
                 name: str) -> None:
        super().__init__(name=name, daemon=True)
        self.node = node
        self.settings = settings
        self.stop_event = stop
        self.error: BaseException | None = None

    def run(self) -> None:
        node, s = self.node, self.settings
        ep = node.endpoint
        node.sync_timeout, node.idle_heartbeat = s.sync_timeout, s.idle_heartbeat
        try:
            node.tick(time.monotonic())
            while not self.stop_event.is_set():
                ep.poll(s.poll)
                node.tick(time.monotonic())
        except BaseException as exc:  # reported by the runner, never silently lost
            self.error = exc


def run_nodes(nodes: dict[str, SimNode], settings: RunnerSettings, duration: float | None,
              stop: threading.Event, on_tick: Callable[[], None] | None = None) -> list[str]:
    """Serve ``nodes`` until ``stop`` is set or ``duration`` s passed.

    Returns a list of error lines (empty when every thread ended cleanly).
    """
    threads = [NodeThread(n, settings, stop, f"sim-{name}") for name, n in nodes.items()]
    for t in threads:
        t.start()
    t_end = None if duration is None else time.monotonic() + duration
    try:
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            if any(not t.is_alive() for t in threads):
                break
            stop.wait(0.05)
            if on_tick is not None:
                on_tick()
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=2.0)
    return [f"{t.name}: {type(t.error).__name__}: {t.error}" for t in threads if t.error is not None]
