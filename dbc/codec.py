"""The project's codec: each DBC message compiled once into struct-based code.

cantools decodes any bit layout through generic code; the 1 kHz path needs
less and must be faster. Every message of the bench's DBC is byte aligned
and little-endian (Intel), with 8, 16 or 32 bit signals, so a message maps to
one :mod:`struct` format. :func:`compile_message` checks that, then builds an
``encode``/``decode`` pair for the message from the DBC's scale, offset and
range. Nothing in those functions parses text or looks a name up.

Conversion follows cantools exactly (``raw = round((phys - offset) / scale)``
and ``phys = raw * scale + offset``), so the bytes agree bit for bit with
``cantools.database.Message.encode`` for every in-range value. Out-of-range
values saturate at the DBC minimum/maximum (a frame cannot carry them); a
NaN raises :class:`EncodeError`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Callable

from binascii import crc_hqx

from .e2e import CRC_INIT

HEADER_SIGNALS = ("CRC", "Counter")
#: the freshness field of a SYNC-bound frame: the low 16 bits of the SYNC cycle, bits 24-39
FRESH_SIGNAL = "SyncCycle"
_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
            (32, False): "I", (32, True): "i"}
_CRC = struct.Struct("<H")  #: the CRC field, low byte first



@dataclass(frozen=True)
class BusTiming:
    """Bit timing of the bus, from the DBC's network attributes."""

    fd: bool
    bitrate: int  #: nominal (arbitration) bit rate, bit/s
    data_bitrate: int  #: CAN FD data-phase bit rate, bit/s (= bitrate on classic CAN)

class DbcError(ValueError):
    """The DBC does not describe what the bench needs (one-line message)."""


class EncodeError(ValueError):
    """A value cannot be put in a frame (NaN)."""


@dataclass(frozen=True)
class SignalInfo:
    name: str
    unit: str
    scale: float
    offset: float
    minimum: float
    maximum: float
    choices: dict[int, str]


class MessageCodec:
    """Compiled codec of one message.

    ``encode(counter, *values)`` returns the whole frame payload, CRC filled;
    ``decode(data)`` returns the payload signals (header excluded) as a tuple
    in DBC order. ``signals`` describes them. A SYNC-bound message (``fresh``)
    carries the SYNC cycle it belongs to in bytes 3-4 (``SyncCycle``, part of
    the header, never among the values): ``encode(counter, *values, cycle=k)``.
    """

    def __init__(self, *, name: str, frame_id: int, length: int, is_fd: bool, brs: bool,
                 data_id: int, cycle_time_s: float | None, min_interval_s: float | None,
                 senders: tuple[str, ...], receivers: tuple[str, ...],
                 signals: tuple[SignalInfo, ...], fmt: str,
                 encode: Callable[..., bytes], decode: Callable[[Any], tuple[Any, ...]], fresh: bool = False,
                 encode_at: Callable[..., bytes] | None = None) -> None:
        self.name = name
        self.frame_id = frame_id
        self.length = length
        self.is_fd = is_fd
        self.brs = brs
        self.data_id = data_id
        self.data_id_le = data_id.to_bytes(2, "little")
        self.cycle_time_s = cycle_time_s
        self.min_interval_s = min_interval_s
        self.senders = senders
        self.receivers = receivers
        self.signals = signals
        self.signal_names = tuple(s.name for s in signals)
        self.struct_format = fmt
        self.fresh = fresh  #: carries SyncCycle (bytes 3-4): the receiver checks its freshness
        self.encode = encode
        #: a fresh message's ``encode_at(counter, cycle, *values)`` (positional: the 1 kHz path)
        self.encode_at = encode_at
        self.decode = decode

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:03X}, {self.length} B)"


def _attribute(message: Any, db: Any, name: str) -> Any:
    attrs = message.dbc.attributes if message.dbc else {}
    if name in attrs:
        return attrs[name].value
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    return definition.default_value if definition is not None else None


def _number(x: float) -> str:
    return repr(float(x)) if isinstance(x, float) else repr(x)


def compile_message(message: Any, db: Any) -> MessageCodec:
    """Compile one cantools message into a :class:`MessageCodec`."""
    where = f"message {message.name}"
    sigs = sorted(message.signals, key=lambda s: s.start)
    names = tuple(s.name for s in sigs)
    if names[:2] != HEADER_SIGNALS or sigs[0].start != 0 or sigs[0].length != 16 \
            or sigs[1].start != 16 or sigs[1].length != 8:
        raise DbcError(f"{where}: must start with the E2E header CRC (bits 0-15) and Counter (bits 16-23)")
    data_id = _attribute(message, db, "E2EDataID")
    if not isinstance(data_id, int) or not 0 < data_id <= 0xFFFF:
        raise DbcError(f"{where}: needs an E2EDataID attribute in 1..65535")
    fmt = "<"
    bit = 0
    for s in sigs:
        if s.byte_order != "little_endian" or s.start % 8 or s.is_float or s.is_multiplexer \
                or (s.length, s.is_signed) not in _FORMATS:
            raise DbcError(f"{where}: signal {s.name} is not a byte-aligned little-endian 8/16/32-bit integer")
        if s.start < bit:
            raise DbcError(f"{where}: signal {s.name} overlaps the previous one")
        fmt += "x" * ((s.start - bit) // 8) + _FORMATS[(s.length, s.is_signed)]
        bit = s.start + s.length
    if bit > message.length * 8:
        raise DbcError(f"{where}: signals exceed the {message.length}-byte frame")
    fmt += "x" * (message.length - bit // 8)
    fresh = len(sigs) > 2 and sigs[2].name == FRESH_SIGNAL
    if fresh and (sigs[2].start != 24 or sigs[2].length != 16 or sigs[2].is_signed):
        raise DbcError(f"{where}: {FRESH_SIGNAL} must be an unsigned 16-bit signal at bits 24-39")
    payload = sigs[3:] if fresh else sigs[2:]

    infos = []
    for s in payload:
        lo_raw, hi_raw = ((-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed
                          else (0, (1 << s.length) - 1))
        scale, offset = s.scale, s.offset
        lo = s.minimum if s.minimum is not None else lo_raw * scale + offset
        hi = s.maximum if s.maximum is not None else hi_raw * scale + offset
        if scale <= 0:
            raise DbcError(f"{where}: signal {s.name} needs a positive scale")
        if round((lo - offset) / scale) < lo_raw or round((hi - offset) / scale) > hi_raw:
            raise DbcError(f"{where}: signal {s.name} range [{lo}, {hi}] does not fit {s.length} bits")
        choices = {int(k): str(v) for k, v in (s.choices or {}).items()}
        infos.append(SignalInfo(s.name, s.unit or "", scale, offset, lo, hi, choices))

    full = struct.Struct(fmt)
    # The body (everything after the CRC) is packed first, the CRC computed over
    # it, then both joined: one struct for the body, one for the CRC.
    body_fmt = "<" + fmt[2:]  # fmt is "<H" + rest; the CRC is always the first "H"
    body = struct.Struct(body_fmt)
    ns: dict[str, Any] = {"pack_body": body.pack, "unpack": full.unpack, "crc_hqx": crc_hqx,
                          "pack_crc": _CRC.pack, "did": data_id.to_bytes(2, "little"),
                          "EncodeError": EncodeError, "round": round}
    args = ", ".join(f"v{i}" for i in range(len(infos)))
    if fresh:  # encode_at(counter, cycle, ...) for the 1 kHz path; encode(..., cycle=k) for the rest
        lines = [f"def encode(counter{', ' if args else ''}{args}, cycle=0):",
                 f"    return encode_at(counter, cycle{', ' if args else ''}{args})",
                 f"def encode_at(counter, cycle{', ' if args else ''}{args}):"]
    else:
        lines = [f"def encode(counter{', ' if args else ''}{args}):"]
    raws = []
    for i, info in enumerate(infos):
        identity = info.scale == 1 and info.offset == 0
        lines.append(f"    if v{i} != v{i}: raise EncodeError('{message.name}.{info.name} is NaN')")
        lines.append(f"    v{i} = {_number(info.minimum)} if v{i} < {_number(info.minimum)} else "
                     f"({_number(info.maximum)} if v{i} > {_number(info.maximum)} else v{i})")
        if identity:
            lines.append(f"    r{i} = round(v{i})")
        elif info.offset == 0:
            lines.append(f"    r{i} = round(v{i} / {_number(info.scale)})")
        else:
            lines.append(f"    r{i} = round((v{i} - {_number(info.offset)}) / {_number(info.scale)})")
        raws.append(f"r{i}")
    if fresh:
        raws.insert(0, "cycle & 0xFFFF")
    lines.append(f"    b = pack_body(counter{', ' if raws else ''}{', '.join(raws)})")
    # crc16(b, did) inlined (the same two crc_hqx calls), the CRC low byte first
    lines.append(f"    return pack_crc(crc_hqx(did, crc_hqx(b, {CRC_INIT:#x}))) + b")
    outs = []
    for i, info in enumerate(infos):
        if info.scale == 1 and info.offset == 0:
            outs.append(f"r{i}")
        elif info.offset == 0:
            outs.append(f"r{i} * {_number(info.scale)}")
        else:
            outs.append(f"r{i} * {_number(info.scale)} + {_number(info.offset)}")
    unpacked = ", ".join(["_crc", "_ctr"] + (["_cyc"] if fresh else []) + [f"r{i}" for i in range(len(infos))])
    lines.append("def decode(data):")
    lines.append(f"    {unpacked}, = unpack(data)" if infos else "    unpack(data)")
    lines.append(f"    return ({', '.join(outs)}{',' if len(outs) == 1 else ''})")
    # generated source, compiled once per message: straight-line struct code for the 1 kHz path
    exec(compile("\n".join(lines), f"<codec {message.name}>", "exec"), ns)  # noqa: S102

    cycle_ms = _attribute(message, db, "GenMsgCycleTime")
    delay_ms = _attribute(message, db, "GenMsgDelayTime")
    brs = str(_attribute(message, db, "CANFD_BRS")) == "1" and bool(message.is_fd)
    return MessageCodec(
        name=message.name, frame_id=message.frame_id, length=message.length,
        is_fd=bool(message.is_fd), brs=brs, data_id=data_id,
        cycle_time_s=cycle_ms / 1000.0 if cycle_ms else None,
        min_interval_s=delay_ms / 1000.0 if delay_ms else None,
        senders=tuple(message.senders), receivers=tuple(sorted(message.receivers)),
        signals=tuple(infos), fmt=fmt, encode=ns["encode"], decode=ns["decode"], fresh=fresh,
        encode_at=ns.get("encode_at"))


def quantize(info: SignalInfo, value: Any) -> Any:
    """``value`` as it arrives after a trip through a frame: saturated at the signal's range,
    rounded to its scale (``round((phys - offset) / scale) * scale + offset``, as the compiled
    codec and cantools do). Floats or numpy arrays alike (the batch simulator quantises every
    signal of a batch of trials with it); NaN is the caller's to refuse."""
    import numpy as np  # the batch simulator's arrays (the 1 kHz path never quantizes)

    lo, hi, scale, offset = info.minimum, info.maximum, info.scale, info.offset
    if isinstance(value, np.ndarray):
        v = np.minimum(np.maximum(value, lo), hi)
        if offset == 0:
            return np.round(v / scale) * scale
        return np.round((v - offset) / scale) * scale + offset
    return quantize_scalar(lo, hi, scale, offset, value)


def quantize_scalar(lo: float, hi: float, scale: float, offset: float, value: float) -> float:
    """:func:`quantize` of a float with the signal's range and scale given as numbers (the
    form the compiled batch kernel compiles)."""
    v = lo if value < lo else (hi if value > hi else value)
    if offset == 0:
        return round(v / scale) * scale
    return round((v - offset) / scale) * scale + offset
