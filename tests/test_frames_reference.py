"""The frame reference is the DBC's, and the protocol identity can be computed from the DBC and
the envelope alone, by the rules the reference states (recomputed here without the package)."""

from __future__ import annotations

import re
import tomllib
import zlib
from pathlib import Path

from dyrac.conformance.pages import DOCS
from dyrac.dbc import load_protocol
from dyrac.dbc.reference import frames_page

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "dyrac.dbc"
ENVELOPE = ROOT / "dbc" / "dyrac.envelope.toml"


def _independent_canonical_text(dbc: str, envelope: str) -> str:
    """The canonical text by the page's rules, from the DBC's text (regular expressions, no
    cantools, no dyrac.dbc) and the envelope's."""
    ba = {}
    for m in re.finditer(r'^BA_ "(\w+)" BO_ (\d+) "?([^";]*)"?;', dbc, re.M):
        ba[(m.group(1), int(m.group(2)))] = m.group(3)
    glob = {m.group(1): m.group(2) for m in re.finditer(r'^BA_ "(\w+)" "?([^";]*)"?;', dbc, re.M)}
    lines = [f"BUS {1 if glob['BusType'] == 'CAN FD' else 0} {int(glob['Baudrate'])} {int(glob['BaudrateCANFD'])}"]
    blocks = re.findall(r"^BO_ (\d+) (\w+): (\d+) \w+\n((?: SG_ .*\n)*)", dbc, re.M)
    for fid, name, length, body in sorted(blocks, key=lambda b: int(b[0])):
        fid = int(fid)
        fd = 1 if ba.get(("VFrameFormat", fid)) in ("14", "15") else 0
        brs = int(ba.get(("CANFD_BRS", fid), 0))
        cyc = int(ba.get(("GenMsgCycleTime", fid), 0))
        lines.append(f"BO {fid} {name} {length} {fd} {brs} {int(ba[('E2EDataID', fid)])} {cyc if cyc else '-'}")
        sigs = re.findall(r"SG_ (\w+) : (\d+)\|(\d+)@([01])([+-]) \(([^,]+),([^)]+)\) \[([^|]+)\|([^\]]+)\]", body)
        for s in sorted(sigs, key=lambda s: int(s[1])):
            n, start, ln, order, sign, scale, off, lo, hi = s
            lines.append(f"SG {n} {start} {ln} {'LE' if order == '1' else 'BE'} {'s' if sign == '-' else 'u'} "
                         + " ".join(repr(float(x)) for x in (scale, off, lo, hi)))
    for table, items in tomllib.loads(envelope).items():
        for key, value in items.items():
            lines.append(f"ENV {table}.{key} {value if isinstance(value, int) else repr(float(value))}")
    return "\n".join(lines)


def test_the_identity_is_computable_from_the_dbc_alone():
    text = _independent_canonical_text(DBC.read_text(), ENVELOPE.read_text())
    ident = load_protocol().identity
    assert zlib.crc32(text.encode()) == ident.dbc_hash
    page = (DOCS / "frames.md").read_text()
    # the page shows that very text, byte for byte, and the hash it gives
    assert "```text\n" + text + "\n```" in page
    assert f"0x{ident.dbc_hash:08x}" in page
    # the README and the version line name the same identity
    assert f"protocol identity 0x{ident.dbc_hash:08x}" in (ROOT / "README.md").read_text()


def test_a_version_names_one_identity():
    """The version is bumped whenever the identity changes: dbc/identities.txt records each."""
    rows = [line.split() for line in (ROOT / "dbc" / "identities.txt").read_text().splitlines()
            if line and not line.startswith("#")]
    versions = [v for v, _ in rows]
    assert len(versions) == len(set(versions))
    ident = load_protocol().identity
    recorded = dict(rows).get(f"{ident.major}.{ident.minor}")
    assert recorded == f"0x{ident.dbc_hash:08x}", (
        f"the DBC's identity is {ident}, but dbc/identities.txt records {recorded} for version "
        f"{ident.major}.{ident.minor}: bump VERSION in dbc/dyrac.dbc and add a line")


def test_the_frame_reference_is_fresh():
    assert (DOCS / "frames.md").read_text() == frames_page(), \
        "docs/protocol/frames.md is stale: python -m dyrac.conformance.pages"


def test_the_reference_has_every_frame_and_signal():
    page = (DOCS / "frames.md").read_text()
    p = load_protocol()
    for c in p.messages:
        assert f"## {c.name} (0x{c.frame_id:03X})" in page
        assert f"{c.data_id} (0x{c.data_id:04X})" in page
        for s in c.signals:
            assert f"| `{s.name}` |" in page
