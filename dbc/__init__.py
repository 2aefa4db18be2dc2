"""The bench's CAN protocol: the DBC file and the code compiled from it.

``dbc/dyrac.dbc`` is the one source of truth for frame ids, signals, scaling,
ranges, cycle times, senders and receivers. :func:`load_protocol` parses it
once (with cantools) and compiles every message (:mod:`dyrac.dbc.codec`); the rest
of the project holds the resulting :class:`~dyrac.dbc.codec.MessageCodec` objects
and never parses text or looks a name up in the 1 kHz path.
"""

from __future__ import annotations

from .codec import DbcError, EncodeError, MessageCodec
from .e2e import E2EReceiver, E2EStatus
from .protocol import DEFAULT_DBC, Fault, NodeCommand, NodeState, NodeTarget, Protocol, load_protocol

__all__ = [
    "DEFAULT_DBC", "DbcError", "Fault", "E2EReceiver", "E2EStatus", "EncodeError", "MessageCodec",
    "NodeCommand", "NodeState", "NodeTarget", "Protocol", "load_protocol",
]
