"""The DBC is the protocol: complete, documented, parseable, and within its bus-load budget."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.dbc import DEFAULT_DBC, DbcError, load_protocol
from dyrac.dbc.busload import bus_load, classic_frame_bits, fd_frame_bits

PHYSICAL_UNITS = {"rad", "rad/s", "N.m", "N.m/rad", "N.m.s/rad"}


def test_every_message_is_protected_timed_and_addressed(protocol):
    ids = set()
    for c in protocol.messages:
        assert c.signal_names, c.name
        assert c.cycle_time_s or c.min_interval_s, f"{c.name} has no cycle or delay time"
        assert c.senders and c.receivers, c.name
        assert c.is_fd and c.brs, c.name
        assert c.data_id not in ids, f"{c.name} reuses data id {c.data_id}"
        ids.add(c.data_id)
        for s in c.signals:
            assert s.minimum < s.maximum, (c.name, s.name)
            if s.scale != 1:
                assert s.unit in PHYSICAL_UNITS, (c.name, s.name, s.unit)


def test_loop_messages_run_at_1khz_and_states_have_value_tables(protocol):
    for name in ("SYNC", "JOINT_CMD", "STIFF_CMD", "HANDLE_CMD", "JOINT_STATE", "STIFF_STATE",
                 "HANDLE_STATE"):
        assert getattr(protocol, name).cycle_time_s == 0.001
    for name in ("MASTER_STATUS", "ACTUATOR_STATUS", "HANDLE_STATUS"):
        state = getattr(protocol, name).signals[0]
        assert state.choices == {0: "BOOT", 1: "DISABLED", 2: "READY", 3: "ENABLED", 4: "FAULT"}


@pytest.mark.slow
def test_cantools_dump_is_clean():
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DEFAULT_DBC)],
                         capture_output=True, text=True, check=True)
    assert "JOINT_STATE" in out.stdout and "SpringTorque" in out.stdout
    assert out.stderr == ""


def test_frame_bit_formulas():
    # classic, 8 bytes, worst case: 47 + 64 + 24 = 135 bits (Tindell)
    assert classic_frame_bits(8) == 135
    assert classic_frame_bits(0) == 55
    nominal, data = fd_frame_bits(8)
    assert nominal == 34  # 17 arbitration + 4 stuff + 13 from the CRC delimiter on
    assert data == 1 + 4 + 64 + 17 + 4 + 17 + 6
    assert fd_frame_bits(20)[1] == 1 + 4 + 160 + 41 + 4 + 21 + 7


def test_worst_case_load_is_within_half_the_bus(protocol):
    load = bus_load(protocol)
    assert 0.3 < load.total <= 0.5
    assert not load.unbounded
    # the same traffic without bit-rate switching would not fit
    assert bus_load(protocol, data_bitrate=protocol.timing.bitrate).total > 0.9


@pytest.mark.slow
def test_busload_command_json():
    out = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "busload", "--json"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["within_limit"] and data["worst_case_load"] <= 0.5
    assert {m["name"] for m in data["messages"]} >= {"SYNC", "JOINT_STATE", "HANDLE_STATE"}


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace("BO_ 256 JOINT_CMD", "BO_ 256 JOINT_COMMAND"), "message JOINT_CMD is missing"),
    (lambda t: t.replace('BA_ "E2EDataID" BO_ 272 4368;', ""), "STIFF_CMD: needs an E2EDataID"),
    (lambda t: t.replace("SG_ PosSet : 40|32@1-", "SG_ PosSet : 41|31@1-"), "byte-aligned"),
    (lambda t: t.replace("BO_ 416 HANDLE_STATE: 16", "BO_ 416 HANDLE_STATE: 13"), "HANDLE_STATE"),
    # a SYNC-bound message without its cycle: freshness would rest on the 8-bit counter alone
    (lambda t: t.replace(' SG_ SyncCycle : 24|16@1+ (1,0) [0|65535] "cycle" HANDLE\n', "")
     .replace("SG_ TorqueCmd : 40|16@1-", "SG_ TorqueCmd : 24|16@1-"), "HANDLE_CMD must carry SyncCycle"),
    (lambda t: t.replace("SG_ Cycle : 24|32@1+", "SG_ Cycle 24|32@1+"), "does not parse"),
])
def test_malformed_dbc_gives_one_line_error(tmp_path: Path, edit, message):
    bad = tmp_path / "bad.dbc"
    bad.write_text(edit(DEFAULT_DBC.read_text()))
    with pytest.raises(DbcError) as info:
        load_protocol(bad)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_dbc():
    with pytest.raises(DbcError, match="no such DBC file"):
        load_protocol("/nonexistent/x.dbc")


def test_protocol_identity_follows_the_wire_layout_only(tmp_path, protocol):
    from dyrac.dbc.identity import identity_of

    ident = protocol.identity
    assert (ident.major, ident.minor) == (2, 0)
    text = DEFAULT_DBC.read_text()
    # a comment does not change what goes on the wire
    commented = tmp_path / "commented.dbc"
    commented.write_text(text.replace('CM_ BO_ 256 "Joint position motor set point."',
                                      'CM_ BO_ 256 "Joint motor set point (reworded)."'))
    assert identity_of(load_protocol(commented)) == ident
    # a scale, a range, an id or a data id does
    for old, new in ((' SG_ ToolVel : 104|16@1- (0.002,0) [-65|65]', ' SG_ ToolVel : 104|16@1- (0.004,0) [-130|130]'),
                     ('BA_ "E2EDataID" BO_ 256 4352;', 'BA_ "E2EDataID" BO_ 256 4353;'),
                     ('VERSION "dyrac-bench 2.0"', 'VERSION "dyrac-bench 2.1"'),
                     (' SG_ SyncCycle : 24|16@1+ (1,0) [0|65535] "cycle" ACTUATOR', ' SG_ SyncCycle : 24|16@1+ (1,0) [0|4095] "cycle" ACTUATOR')):
        assert old in text, old
        changed = tmp_path / "changed.dbc"
        changed.write_text(text.replace(old, new))
        assert identity_of(load_protocol(changed)) != ident, new
    # the safety envelope is part of the protocol: another figure, another identity
    from dataclasses import replace

    import dyrac.dbc.identity as identity_mod
    from dyrac.dbc.envelope import load_envelope

    env = load_envelope()
    assert "\nENV timing.watchdog_timeout 0.01\n" in identity_mod.canonical_layout(protocol)
    looser = replace(env, timing_watchdog_timeout=0.02)
    import dyrac.dbc.envelope as envelope_mod

    original = envelope_mod.load_envelope
    envelope_mod.load_envelope = lambda: looser
    try:
        assert identity_of(protocol) != ident
    finally:
        envelope_mod.load_envelope = original


@pytest.mark.slow
def test_identity_printed_by_python_m_dyrac_dbc(protocol):
    out = subprocess.run([sys.executable, "-m", "dyrac.dbc"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["2", "0", f"0x{protocol.identity.dbc_hash:08x}"]
    bad = subprocess.run([sys.executable, "-m", "dyrac.dbc", "/nonexistent.dbc"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_the_shipped_identity_record_is_current(protocol):
    from dyrac.dbc.identity import SHIPPED_RECORD, record_text, shipped_identity

    assert SHIPPED_RECORD.read_text() == record_text(protocol.identity), \
        "the DBC or the envelope changed: run python -m dyrac.dbc --record"
    assert shipped_identity() == protocol.identity


def test_a_record_of_other_bytes_is_not_believed(tmp_path, monkeypatch, protocol):
    from dyrac.dbc import identity as identity_mod

    fake = tmp_path / "dyrac.identity"
    text = identity_mod.record_text(protocol.identity)
    fake.write_text(text.replace(text.split()[1], "0" * 64))  # a DBC other than the shipped bytes
    monkeypatch.setattr(identity_mod, "SHIPPED_RECORD", fake)
    assert identity_mod.shipped_identity() is None
    fake.write_text("garbage")
    assert identity_mod.shipped_identity() is None
    from dyrac.cli.main import version_text

    assert f"0x{protocol.identity.dbc_hash:08x}" in version_text()  # computed instead
