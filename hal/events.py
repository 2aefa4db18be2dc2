"""The safety event log: faults injected, detected, safe states reached.

One :class:`SafetyLog` per run collects what every node and the fault layer
report, in bench time. It is what ``--json`` prints as ``safety_events``
(one object per event: ``t`` in s, ``kind``, ``node``, ``detail``).

Kinds: ``fault_injected`` (a fault rule started acting), ``detected`` (a
receiver refused a frame after accepting the previous one, or an input went
missing), ``safe_state`` (a node entered FAULT, or the loop halted into its
safe commands), ``limited`` (a command was outside its limits and was
clamped: the first time per run), ``halt`` (the run stopped, and why).
Edges only: a fault that lasts produces one ``detected`` event, not one per
frame; counts per status are in the endpoints' E2E counters.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable

MAX_EVENTS = 10_000


@dataclass(frozen=True)
class SafetyEvent:
    t: float
    kind: str
    node: str
    detail: str

    def as_dict(self) -> dict[str, object]:
        return {"t": round(self.t, 6), "kind": self.kind, "node": self.node, "detail": self.detail}


class SafetyLog:
    """Thread-safe, bounded list of :class:`SafetyEvent` (overflow is counted)."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self.clock = clock
        self.events: list[SafetyEvent] = []
        self.dropped = 0
        self._lock = threading.Lock()

    def add(self, kind: str, node: str, detail: str, t: float | None = None) -> None:
        ev = SafetyEvent(self.clock() if t is None else t, kind, node, detail)
        with self._lock:
            if len(self.events) < MAX_EVENTS:
                self.events.append(ev)
            else:
                self.dropped += 1

    def of_kind(self, kind: str) -> list[SafetyEvent]:
        return [e for e in self.events if e.kind == kind]

    def as_list(self) -> list[dict[str, object]]:
        with self._lock:
            return [e.as_dict() for e in sorted(self.events, key=lambda e: e.t)]
