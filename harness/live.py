"""Who else is on the bus: a short listen before a command puts frames on it.

A second loop on a channel where one already runs would fight it for the nodes (two SYNC
streams, two sets of set points; each node takes whichever counter sequence it heard last);
a log replayed onto live nodes drives them with another run's set points. Both are refused
unless forced: :func:`traffic_from` listens for ``listen`` s of wall time before the command
sends anything and names what it heard.
"""

from __future__ import annotations

import time

import can

from dyrac.dbc import Protocol

#: s of wall time a command listens before it sends: ten SYNC periods, a status period
LISTEN_S = 0.03


def traffic_from(bus: can.BusABC, protocol: Protocol, senders: tuple[str, ...] | None,
                 listen: float = LISTEN_S) -> dict[str, int]:
    """Frames of the DBC's messages heard within ``listen`` s whose sender is one of ``senders``
    (None: any node), counted per message name."""
    seen: dict[str, int] = {}
    deadline = time.monotonic() + listen
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            msg = bus.recv(left)
        except can.CanError:
            break
        if msg is None:
            continue
        if msg.is_error_frame or msg.is_extended_id:
            continue
        codec = protocol.by_id.get(msg.arbitration_id)
        if codec is None or (senders is not None and not set(codec.senders) & set(senders)):
            continue
        seen[codec.name] = seen.get(codec.name, 0) + 1
    return seen


def describe(seen: dict[str, int]) -> str:
    """``SYNC 30, MASTER_STATUS 3`` (most frames first)."""
    return ", ".join(f"{name} {n}" for name, n in sorted(seen.items(), key=lambda kv: -kv[1]))
