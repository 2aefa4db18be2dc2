"""The protocol identity a node announces: the DBC version and a hash of its wire layout.

Every node sends an identity frame (``ACTUATOR_IDENTITY``, ``HANDLE_IDENTITY``)
once at boot and whenever it receives ``NODE_CTRL`` with ``Command = IDENTIFY``.
It carries:

* ``ProtocolMajor``, ``ProtocolMinor``: the numbers of the DBC's ``VERSION``
  string (``"dyrac-bench 1.1"`` -> 1, 1);
* ``DbcHash``: a CRC-32 (IEEE 802.3, as :func:`zlib.crc32`) of the DBC's wire
  layout in the canonical text below, so two DBC files that put the same
  bits on the wire hash the same (comments, node order and whitespace do not
  count) and any change of an id, a length, a signal's place, scale, offset
  or range, an E2E data id or a cycle time does;
* ``FirmwareVersion``: the vendor's own number (reported, not checked).

Canonical text, one line each, ``\\n``-separated, UTF-8, no trailing newline::

    BUS <fd 0|1> <bitrate> <data_bitrate>
    BO <frame id> <name> <length> <fd 0|1> <brs 0|1> <E2EDataID> <cycle ms or ->
    SG <name> <start> <length> <LE|BE> <s|u> <scale> <offset> <minimum> <maximum>
    ENV <table.key> <value>

messages in frame-id order, each followed by its signals in start-bit order
(a SYNC-bound message's ``SyncCycle`` among them), then the figures of the
safety envelope (``dyrac.envelope.toml``, :mod:`dyrac.dbc.envelope`) in file
order, so a changed envelope is another protocol;
numbers as Python's ``repr`` of a float (``0.001``, ``1e-06``, ``65535.0``),
ints in decimal. Firmware builds embed the hash printed by
``python -m dyrac.dbc [FILE.dbc]``; it is never typed by hand.

The shipped DBC's identity is also recorded beside it (``dyrac.identity``,
written by ``python -m dyrac.dbc --record``, checked by the tests) with the
SHA-256 of the DBC and envelope bytes it was taken from, so that
``dyrac --version`` prints it without parsing the DBC; when either file's
bytes differ from the record, the identity is computed.
"""

from __future__ import annotations

import hashlib
import re
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# ``protocol`` arguments are :class:`dyrac.dbc.protocol.Protocol` (not imported: protocol imports this)
Protocol = Any


@dataclass(frozen=True)
class ProtocolIdentity:
    major: int
    minor: int
    dbc_hash: int  #: CRC-32 of :func:`canonical_layout`

    def __str__(self) -> str:
        return f"{self.major}.{self.minor} #{self.dbc_hash:08x}"


def _num(x: float | int | None) -> str:
    return "-" if x is None else repr(float(x))


def canonical_layout(protocol: Protocol) -> str:
    """The DBC's wire layout as canonical text (see the module docstring)."""
    t = protocol.timing
    lines = [f"BUS {int(t.fd)} {t.bitrate} {t.data_bitrate}"]
    db_msgs = {m.frame_id: m for m in protocol.database.messages}
    for codec in sorted(protocol.messages, key=lambda c: c.frame_id):
        cyc = "-" if codec.cycle_time_s is None else str(round(codec.cycle_time_s * 1000))
        lines.append(f"BO {codec.frame_id} {codec.name} {codec.length} {int(codec.is_fd)} "
                     f"{int(codec.brs)} {codec.data_id} {cyc}")
        for s in sorted(db_msgs[codec.frame_id].signals, key=lambda s: s.start):
            order = "LE" if s.byte_order == "little_endian" else "BE"
            lines.append(f"SG {s.name} {s.start} {s.length} {order} {'s' if s.is_signed else 'u'} "
                         f"{_num(s.scale)} {_num(s.offset)} {_num(s.minimum)} {_num(s.maximum)}")
    from .envelope import load_envelope

    for key, value in load_envelope().items():
        lines.append(f"ENV {key} {value if isinstance(value, int) else _num(value)}")
    return "\n".join(lines)


def version_of(protocol: Protocol) -> tuple[int, int]:
    """(major, minor) from the DBC's VERSION string; (0, 0) when it has no ``N.M``."""
    m = re.search(r"(\d+)\.(\d+)", protocol.database.version or "")
    return (int(m.group(1)), int(m.group(2))) if m else (0, 0)


def identity_of(protocol: Protocol) -> ProtocolIdentity:
    major, minor = version_of(protocol)
    return ProtocolIdentity(major, minor, zlib.crc32(canonical_layout(protocol).encode()))


#: the shipped DBC's identity with the digests of the files it was taken from
SHIPPED_RECORD = Path(__file__).with_name("dyrac.identity")


def _digests() -> tuple[str, str]:
    from .envelope import ENVELOPE_PATH

    dbc = Path(__file__).with_name("dyrac.dbc")
    return (hashlib.sha256(dbc.read_bytes()).hexdigest(), hashlib.sha256(ENVELOPE_PATH.read_bytes()).hexdigest())


def record_text(identity: ProtocolIdentity) -> str:
    """The record of the shipped files' ``identity`` (the content of :data:`SHIPPED_RECORD`)."""
    dbc, env = _digests()
    return (f"dbc-sha256 {dbc}\nenvelope-sha256 {env}\n"
            f"identity {identity.major} {identity.minor} 0x{identity.dbc_hash:08x}\n")


def shipped_identity() -> ProtocolIdentity | None:
    """The shipped DBC's identity from its record, or None when the record is not of these bytes."""
    try:
        lines = SHIPPED_RECORD.read_text().splitlines()
        dbc, env = _digests()
        fields = dict(line.split(" ", 1) for line in lines)
        if fields.get("dbc-sha256") != dbc or fields.get("envelope-sha256") != env:
            return None
        major, minor, h = fields["identity"].split()
        return ProtocolIdentity(int(major), int(minor), int(h, 16))
    except (OSError, ValueError, KeyError):
        return None
