"""Worst-case bus load computed from the DBC alone.

For every message: its worst-case frame time (maximum bit stuffing) at the
bus's bit rates, divided by its period: ``GenMsgCycleTime`` for cyclic
frames, ``GenMsgDelayTime`` (the minimum gap between two sends) for event
frames. The sum over the bus is its worst-case load.

Frame lengths, 11-bit identifiers (the bench uses no extended ids):

* classic CAN (Tindell's bound): ``47 + 8n + floor((34 + 8n - 1) / 4)`` bits
  (the 34 + 8n bits from SOF to the CRC are stuffed, one stuff bit per 4 at
  worst);
* CAN FD: 17 arbitration bits (SOF, id, RRS, IDE, FDF, res, BRS) with at
  most 4 stuff bits, and 13 bits from the CRC delimiter on (delimiter, ACK,
  ACK delimiter, EOF, IFS) at the nominal rate; ESI, DLC, the n data bytes
  with their remaining dynamic stuff bits (the dynamic region SOF..data holds
  22 + 8n bits), the 4-bit stuff count and the 17-bit CRC (21 bits above 16
  data bytes) with their fixed stuff bits (one per 4 bits, 6 or 7) at the
  data rate when the frame switches bit rate (BRS), else at nominal.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .codec import BusTiming, MessageCodec

# ``protocol`` arguments are :class:`dyrac.dbc.protocol.Protocol` (not imported: protocol's
# semantic check imports this module)
Protocol = Any


def classic_frame_bits(n: int) -> int:
    """Worst-case bits of a classic CAN data frame with n (0..8) bytes."""
    if not 0 <= n <= 8:
        raise ValueError(f"classic CAN carries 0..8 bytes, not {n}")
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def fd_frame_bits(n: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of a CAN FD frame with n bytes."""
    if n > 64 or n < 0:
        raise ValueError(f"CAN FD carries 0..64 bytes, not {n}")
    arb_stuff = (17 - 1) // 4
    dyn_stuff = (22 + 8 * n - 1) // 4 - arb_stuff
    crc = 17 if n <= 16 else 21
    fixed_stuff = 1 + (4 + crc - 1) // 4
    nominal = 17 + arb_stuff + 13
    data = 1 + 4 + 8 * n + dyn_stuff + 4 + crc + fixed_stuff
    return nominal, data


def frame_time(codec: MessageCodec, timing: BusTiming) -> float:
    """Worst-case time on the wire of one frame of ``codec``, in seconds."""
    if not codec.is_fd:
        return classic_frame_bits(codec.length) / timing.bitrate
    nominal, data = fd_frame_bits(codec.length)
    if codec.brs:
        return nominal / timing.bitrate + data / timing.data_bitrate
    return (nominal + data) / timing.bitrate


@dataclass(frozen=True)
class MessageLoad:
    name: str
    frame_id: int
    length: int
    fd: bool
    brs: bool
    period_s: float | None  #: cycle time, or minimum interval of an event frame
    kind: str  #: "cyclic", "event" or "unbounded"
    frame_time_s: float
    load: float  #: fraction of the bus


@dataclass(frozen=True)
class BusLoad:
    timing: BusTiming
    messages: tuple[MessageLoad, ...]

    @property
    def total(self) -> float:
        return sum(m.load for m in self.messages)

    @property
    def unbounded(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.messages if m.kind == "unbounded")

    def as_dict(self) -> dict[str, object]:
        return {
            "fd": self.timing.fd, "bitrate": self.timing.bitrate,
            "data_bitrate": self.timing.data_bitrate, "worst_case_load": round(self.total, 6),
            "unbounded": list(self.unbounded),
            "messages": [{"name": m.name, "id": f"0x{m.frame_id:03X}", "length": m.length,
                          "fd": m.fd, "brs": m.brs, "kind": m.kind,
                          "period_ms": None if m.period_s is None else round(m.period_s * 1e3, 6),
                          "frame_time_us": round(m.frame_time_s * 1e6, 3),
                          "load": round(m.load, 6)} for m in self.messages],
        }


def bus_load(protocol: Protocol, bitrate: int | None = None,
             data_bitrate: int | None = None) -> BusLoad:
    """Worst-case load of the protocol's bus (bit rates from the DBC unless given)."""
    t = protocol.timing
    timing = BusTiming(fd=t.fd, bitrate=bitrate or t.bitrate,
                       data_bitrate=(data_bitrate or t.data_bitrate) if t.fd else (bitrate or t.bitrate))
    loads = []
    for c in protocol.messages:
        ft = frame_time(c, timing)
        if c.cycle_time_s:
            period, kind = c.cycle_time_s, "cyclic"
        elif c.min_interval_s:
            period, kind = c.min_interval_s, "event"
        else:
            period, kind = None, "unbounded"
        loads.append(MessageLoad(c.name, c.frame_id, c.length, c.is_fd, c.brs, period, kind, ft,
                                 ft / period if period else 0.0))
    return BusLoad(timing, tuple(loads))
