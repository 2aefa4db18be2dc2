"""Generate the E2E frame layer of the firmware from the DBC (build step, never edited by hand).

``python firmware/tools/gen_frames.py DBC IDENTITY_TXT OUT_DIR`` writes
``dyrac_frames.h`` and ``dyrac_frames.c`` into OUT_DIR. They sit on top of the
code cantools generates from the same DBC (``dyrac.h``/``dyrac.c``: bit layout,
pack/unpack, raw-to-physical) and add what cantools does not know about:

* the E2E data id, CAN FD and bit-rate-switch flags of every message (DBC
  attributes ``E2EDataID``, ``VFrameFormat``, ``CANFD_BRS``);
* the protocol identity (from ``python -m dyrac.dbc``, passed in as IDENTITY_TXT);
* per message ``dyrac_<msg>_encode_frame`` / ``dyrac_<msg>_decode_frame``,
  which convert physical values exactly as the Python codec
  (``dyrac.dbc.codec``) does: NaN refused, saturation at the DBC range, then
  ``rint((v - offset) / scale)`` (round half to even, Python's ``round``),
  then cantools' pack, then the Profile 5 CRC; decoding is cantools' unpack
  and ``raw * scale + offset``;
* a table of all messages for dispatch by frame id.

Numbers are written as Python's ``repr`` of the float the Python codec uses,
so the C compiler reads back the very same double.
"""

from __future__ import annotations

import sys
from pathlib import Path

from cantools.database.can.c_source import camel_to_snake_case

from dyrac.dbc import load_protocol
from dyrac.dbc.envelope import load_envelope

DB = "dyrac"  # cantools' database name: the stem of dyrac.dbc


def _num(x: float) -> str:
    r = repr(float(x))
    return r if ("e" in r or "." in r or "inf" in r or "nan" in r) else r + ".0"


def generate(dbc: Path, identity_txt: Path, out: Path) -> None:
    protocol = load_protocol(dbc)
    major, minor, dbc_hash = identity_txt.read_text().split()
    ident = protocol.identity
    if (int(major), int(minor), int(dbc_hash, 16)) != (ident.major, ident.minor, ident.dbc_hash):
        raise SystemExit(f"gen_frames: {identity_txt} does not match {dbc}: regenerate it")
    db_msgs = {m.frame_id: m for m in protocol.database.messages}
    h: list[str] = []
    c: list[str] = []
    h += ["/* Generated from " + dbc.name + " by firmware/tools/gen_frames.py: do not edit. */",
          "#ifndef DYRAC_FRAMES_H", "#define DYRAC_FRAMES_H", "",
          "#include <stddef.h>", "#include <stdint.h>", "", '#include "dyrac.h"', "",
          "/* protocol identity (python -m dyrac.dbc) */",
          f"#define DYRAC_PROTOCOL_MAJOR {ident.major}u",
          f"#define DYRAC_PROTOCOL_MINOR {ident.minor}u",
          f"#define DYRAC_DBC_HASH 0x{ident.dbc_hash:08x}u", "",
          "/* the safety envelope (dbc/dyrac.envelope.toml): options may only be stricter */",
          *[f"#define DYRAC_ENVELOPE_{k.replace('.', '_').upper()} "
            f"{v if isinstance(v, int) else _num(v)}" for k, v in load_envelope().items()], "",
          "#define DYRAC_FRAME_ENAN (-2) /* a physical value is NaN */",
          "#define DYRAC_FRAME_ESIZE (-3) /* buffer too small / wrong length */", "",
          "/* cycle: the SYNC cycle (low 16 bits) a SYNC-bound frame carries in bytes 3-4; others ignore it */",
          "typedef int (*dyrac_encode_fn)(uint8_t *dst, size_t size, uint8_t counter, uint16_t cycle,",
          "                               const double *phys);",
          "typedef int (*dyrac_decode_fn)(const uint8_t *src, size_t len, double *phys);", "",
          "struct dyrac_frame_desc {", "    const char *name;", "    uint32_t frame_id;",
          "    uint8_t length;", "    uint8_t is_fd;", "    uint8_t brs;", "    uint16_t data_id;",
          "    uint8_t n_signals; /* payload signals, CRC, Counter and SyncCycle excluded */",
          "    uint8_t fresh; /* carries SyncCycle (bytes 3-4) */",
          "    const double *minimum; /* per payload signal, physical */",
          "    const double *maximum;",
          "    const double *scale;",
          "    dyrac_encode_fn encode;", "    dyrac_decode_fn decode;", "};", ""]
    c += ["/* Generated from " + dbc.name + " by firmware/tools/gen_frames.py: do not edit. */",
          "#include <math.h>", "#include <stddef.h>", "#include <stdint.h>", "",
          '#include "dyrac_frames.h"', '#include "dyrac_e2e.h"', ""]
    table = []
    for codec in protocol.messages:
        msg = db_msgs[codec.frame_id]
        m = camel_to_snake_case(codec.name)
        M = m.upper()
        sigs = {s.name: s for s in msg.signals}
        h.append(f"/* {codec.name}: 0x{codec.frame_id:03X}, {codec.length} bytes, "
                 f"signals {', '.join(codec.signal_names) or '-'} */")
        h.append(f"#define DYRAC_{M}_DATA_ID {codec.data_id}u")
        h.append(f"#define DYRAC_{M}_IS_FD {int(codec.is_fd)}")
        h.append(f"#define DYRAC_{M}_BRS {int(codec.brs)}")
        h.append(f"#define DYRAC_{M}_N_SIGNALS {len(codec.signals)}")
        h.append(f"#define DYRAC_{M}_FRESH {int(codec.fresh)}")
        for i, info in enumerate(codec.signals):
            s = camel_to_snake_case(info.name).upper()
            h.append(f"#define DYRAC_{M}_{s}_INDEX {i}")
            h.append(f"#define DYRAC_{M}_{s}_MIN {_num(info.minimum)}")
            h.append(f"#define DYRAC_{M}_{s}_MAX {_num(info.maximum)}")
            h.append(f"#define DYRAC_{M}_{s}_SCALE {_num(info.scale)}")
        h.append(f"int dyrac_{m}_encode_frame(uint8_t *dst, size_t size, uint8_t counter, uint16_t cycle,")
        h.append("                        const double *phys);")
        h.append(f"int dyrac_{m}_decode_frame(const uint8_t *src, size_t len, double *phys);")
        h.append("")

        c.append(f"int dyrac_{m}_encode_frame(uint8_t *dst, size_t size, uint8_t counter, uint16_t cycle,")
        c.append("                        const double *phys)")
        c.append("{")
        c.append(f"    struct {DB}_{m}_t msg;")
        c.append("    uint16_t crc;")
        c.append("    int n;")
        if codec.signals:
            c.append("    double v;")
        c.append("")
        for i, info in enumerate(codec.signals):
            field = camel_to_snake_case(info.name)
            sig = sigs[info.name]
            ctype = f"{'int' if sig.is_signed else 'uint'}{sig.length}_t"
            lo, hi = _num(info.minimum), _num(info.maximum)
            c.append(f"    v = phys[{i}];")
            c.append("    if (v != v) { return DYRAC_FRAME_ENAN; }")
            c.append(f"    v = (v < {lo}) ? {lo} : ((v > {hi}) ? {hi} : v);")
            if info.scale == 1 and info.offset == 0:
                expr = "rint(v)"
            elif info.offset == 0:
                expr = f"rint(v / {_num(info.scale)})"
            else:
                expr = f"rint((v - {_num(info.offset)}) / {_num(info.scale)})"
            c.append(f"    msg.{field} = ({ctype}){expr};")
        c.append("    msg.crc = 0u;")
        c.append("    msg.counter = counter;")
        if codec.fresh:
            c.append("    msg.sync_cycle = cycle;")
        else:
            c.append("    (void)cycle;")
        c.append(f"    n = {DB}_{m}_pack(dst, &msg, size);")
        c.append("    if (n < 0) { return DYRAC_FRAME_ESIZE; }")
        c.append(f"    crc = dyrac_e2e_crc16(&dst[2], (size_t)n - 2u, DYRAC_{M}_DATA_ID);")
        c.append("    dst[0] = (uint8_t)(crc & 0xffu);")
        c.append("    dst[1] = (uint8_t)(crc >> 8);")
        c.append("    return n;")
        c.append("}")
        c.append("")
        c.append(f"int dyrac_{m}_decode_frame(const uint8_t *src, size_t len, double *phys)")
        c.append("{")
        c.append(f"    struct {DB}_{m}_t msg;")
        c.append(f"    if (len != {codec.length}u || {DB}_{m}_unpack(&msg, src, len) != 0) {{ return DYRAC_FRAME_ESIZE; }}")
        for i, info in enumerate(codec.signals):
            field = camel_to_snake_case(info.name)
            c.append(f"    phys[{i}] = {DB}_{m}_{field}_decode(msg.{field});")
        if not codec.signals:
            c.append("    (void)phys;")
        c.append(f"    return {len(codec.signals)};")
        c.append("}")
        c.append("")
        if codec.signals:
            for what in ("minimum", "maximum", "scale"):
                vals = ", ".join(_num(getattr(i, what)) for i in codec.signals)
                c.append(f"static const double {m}_{what}[{len(codec.signals)}] = {{{vals}}};")
            ranges = f"{m}_minimum, {m}_maximum, {m}_scale"
        else:
            ranges = "NULL, NULL, NULL"
        c.append("")
        table.append(f'    {{"{codec.name}", 0x{codec.frame_id:03X}u, {codec.length}u, {int(codec.is_fd)}u, '
                     f'{int(codec.brs)}u, {codec.data_id}u, {len(codec.signals)}u, {int(codec.fresh)}u, {ranges}, '
                     f'dyrac_{m}_encode_frame, dyrac_{m}_decode_frame}},')
    h += [f"#define DYRAC_FRAME_COUNT {len(table)}",
          "extern const struct dyrac_frame_desc dyrac_frame_table[DYRAC_FRAME_COUNT];",
          "/* The message with this frame id, or NULL. */",
          "const struct dyrac_frame_desc *dyrac_frame_find(uint32_t frame_id);", "",
          "#endif", ""]
    c += ["const struct dyrac_frame_desc dyrac_frame_table[DYRAC_FRAME_COUNT] = {", *table, "};", "",
          "const struct dyrac_frame_desc *dyrac_frame_find(uint32_t frame_id)", "{", "    size_t i;",
          "    for (i = 0u; i < (size_t)DYRAC_FRAME_COUNT; i++) {",
          "        if (dyrac_frame_table[i].frame_id == frame_id) { return &dyrac_frame_table[i]; }",
          "    }", "    return NULL;", "}", ""]
    out.mkdir(parents=True, exist_ok=True)
    (out / "dyrac_frames.h").write_text("\n".join(h))
    (out / "dyrac_frames.c").write_text("\n".join(c))


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit("usage: gen_frames.py DBC IDENTITY_TXT OUT_DIR")
    generate(Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3]))
