"""The frame reference, rendered from the DBC: ``docs/protocol/frames.md``.

Every frame, signal, scale, range, unit, cycle time, E2E data id, the counter and CRC
positions, the value tables, a worked E2E example, and the protocol identity with its
canonical text byte for byte. Nothing here is typed by hand: ``python -m
dyrac.conformance.pages`` writes the page and a test fails when it is stale.
"""

from __future__ import annotations

from .codec import MessageCodec
from .identity import canonical_layout, identity_of
from .protocol import Protocol, load_protocol


def _num(x: float) -> str:
    return f"{x:g}"


def _timing(c: MessageCodec) -> str:
    if c.cycle_time_s is not None:
        return f"every {c.cycle_time_s * 1e3:g} ms"
    if c.min_interval_s is not None:
        return f"event, at most every {c.min_interval_s * 1e3:g} ms"
    return "event"


def _hexdump(data: bytes) -> str:
    return " ".join(f"{b:02x}" for b in data)


def frames_page(protocol: Protocol | None = None) -> str:
    p = protocol or load_protocol()
    db = p.database
    ident = identity_of(p)
    t = p.timing
    out = [
        "# Frame reference",
        "",
        f"<!-- Generated from dbc/{p.path.name} by `python -m dyrac.conformance.pages`: do not edit. -->",
        "",
        f"Every frame of `dbc/{p.path.name}` (`VERSION \"{db.version}\"`), as the DBC defines it. "
        "The behaviour the",
        "frames carry is in [Requirements](requirements.md).",
        "",
        f"Bus: {'CAN FD' if t.fd else 'classic CAN'}, {t.bitrate / 1e6:g} Mbit/s arbitration"
        + (f", {t.data_bitrate / 1e6:g} Mbit/s data phase" if t.fd else "") + ". "
        "Signals are little-endian (Intel) unless marked BE; a physical value is raw x scale + offset.",
        "",
        "## Messages",
        "",
        "| id | message | sender | receivers | bytes | FD / BRS | timing | E2E data id | SyncCycle |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in sorted(p.messages, key=lambda c: c.frame_id):
        out.append(f"| 0x{c.frame_id:03X} | `{c.name}` | {', '.join(c.senders)} | {', '.join(c.receivers)} | "
                   f"{c.length} | {'yes' if c.is_fd else 'no'} / {'yes' if c.brs else 'no'} | {_timing(c)} | "
                   f"{c.data_id} (0x{c.data_id:04X}) | {'bytes 3-4' if c.fresh else '-'} |")
    out += [
        "",
        "Every message is protected with AUTOSAR E2E Profile 5: bytes 0-1 `CRC` (CRC-16/CCITT-FALSE,",
        "polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR, low byte first) over",
        "bytes 2..end and then the message's E2E data id, low byte first (the data id is not sent);",
        "byte 2 `Counter`, +1 per frame of the message, 255 -> 0. The SYNC-bound messages carry",
        "`SyncCycle` in bytes 3-4: the low 16 bits of the SYNC cycle they belong to.",
        "",
    ]
    for c in sorted(p.messages, key=lambda c: c.frame_id):
        msg = db.get_message_by_frame_id(c.frame_id)
        out += [f"## {c.name} (0x{c.frame_id:03X})", ""]
        if msg.comment:
            out += [msg.comment, ""]
        out += [f"{c.length} bytes, {_timing(c)}, E2E data id {c.data_id}; sent by {', '.join(c.senders)}.", "",
                "| signal | bytes (bits) | type | scale | offset | range | unit | meaning |",
                "|---|---|---|---|---|---|---|---|"]
        for s in sorted(msg.signals, key=lambda s: s.start):
            first, last = s.start // 8, (s.start + s.length - 1) // 8
            where = f"{first}" if first == last else f"{first}-{last}"
            kind = ("s" if s.is_signed else "u") + str(s.length) + ("" if s.byte_order == "little_endian" else " BE")
            rng = f"{_num(s.minimum)} .. {_num(s.maximum)}" if s.minimum is not None else "-"
            choices = ""
            if s.choices:
                choices = " Values: " + ", ".join(f"{int(k)} {v}" for k, v in sorted(s.choices.items()))
            comment = (s.comment or "").replace("|", "\\|") + choices
            out.append(f"| `{s.name}` | {where} ({s.start}, {s.length}) | {kind} | {_num(s.scale)} | "
                       f"{_num(s.offset)} | {rng} | {s.unit or '-'} | {comment.strip() or '-'} |")
        out.append("")
    # a worked E2E example: SYNC of cycle 1, counter 0
    sync = p.SYNC
    data = sync.encode(0, 1)
    out += [
        "## Worked example: one SYNC frame",
        "",
        f"`SYNC` of cycle 1 with counter 0 ({sync.length} bytes, data id {sync.data_id} = "
        f"0x{sync.data_id:04X}, sent as `{sync.data_id_le.hex()}`):",
        "",
        "```text",
        f"bytes 2..end (counter, Cycle LE) : {_hexdump(data[2:])}",
        f"CRC input (then the data id LE)  : {_hexdump(data[2:] + sync.data_id_le)}",
        f"CRC-16/CCITT-FALSE               : 0x{data[0] | (data[1] << 8):04x}",
        f"frame                            : {_hexdump(data)}",
        "```",
        "",
        "## Protocol identity",
        "",
        "A node announces the protocol it implements in its identity frame: `ProtocolMajor` and",
        "`ProtocolMinor`, the two numbers of the DBC's `VERSION` string (the first `N.M` in it), and",
        "`DbcHash`, the CRC-32 (IEEE 802.3, as zlib's `crc32`, initial value 0, final XOR",
        "0xFFFFFFFF) of the canonical text below, UTF-8 encoded. The canonical text is made from the",
        "DBC and the safety envelope (`dbc/dyrac.envelope.toml`) alone, one line each, joined by a",
        "single `\\n` (0x0A), no trailing newline:",
        "",
        "```text",
        "BUS <fd 0|1> <arbitration bit/s> <data bit/s>",
        "BO <frame id, decimal> <name> <length> <fd 0|1> <brs 0|1> <E2EDataID> <GenMsgCycleTime ms, or ->",
        "SG <name> <start bit> <length> <LE|BE> <s|u> <scale> <offset> <minimum> <maximum>",
        "ENV <table>.<key> <value>",
        "```",
        "",
        "- `BUS` from the DBC attributes `BusType` (\"CAN FD\": 1), `Baudrate`, `BaudrateCANFD`;",
        "- one `BO` line per message, in frame-id order, each followed by its `SG` lines in start-bit",
        "  order; fd is 1 when `VFrameFormat` is StandardCAN_FD or ExtendedCAN_FD, brs is `CANFD_BRS`;",
        "  the cycle is `-` for an event message (no `GenMsgCycleTime`, or 0);",
        "- numbers of `SG` lines as Python's `repr` of a float (`1.0`, `0.001`, `1e-06`,",
        "  `4294967295.0`, `-3.2`), integers in decimal; a signal without a minimum or maximum has `-`;",
        "- then one `ENV` line per figure of the envelope, in file order (tables, then keys), integers",
        "  in decimal, other numbers as Python's `repr` of a float;",
        "- comments, node names, value tables, attribute order and whitespace of the DBC do not count.",
        "",
        f"The shipped DBC's canonical text, byte for byte ({len(canonical_layout(p).encode())} bytes), "
        f"gives `DbcHash` = **0x{ident.dbc_hash:08x}**, and the identity is **{ident.major}.{ident.minor} "
        f"#{ident.dbc_hash:08x}** (`python -m dyrac.dbc`, `dyrac --version`):",
        "",
        "```text",
        canonical_layout(p),
        "```",
        "",
        "In Python: `zlib.crc32(text.encode()) & 0xffffffff`. The protocol version is bumped whenever",
        "the identity changes: `dbc/identities.txt` lists every version with its hash, and a test",
        "fails when the shipped DBC's hash is not the one recorded for its version.",
    ]
    return "\n".join(out) + "\n"
