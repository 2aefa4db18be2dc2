"""The compiled codec agrees bit for bit with cantools, on every message."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dyrac.dbc import EncodeError, load_protocol
from dyrac.dbc.e2e import crc16

PROTOCOL = load_protocol()


def physical(signal):
    """Values on the DBC's raw grid within [min, max] (what a frame can carry exactly)."""
    lo = math.ceil(round((signal.minimum - signal.offset) / signal.scale, 6))
    hi = math.floor(round((signal.maximum - signal.offset) / signal.scale, 6))
    return st.integers(lo, hi).map(lambda r: r * signal.scale + signal.offset
                                   if (signal.scale, signal.offset) != (1, 0) else r)


def anywhere(signal):
    """Any finite value in range, off the grid too (rounding must agree)."""
    if (signal.scale, signal.offset) == (1, 0):
        return physical(signal)
    return st.floats(signal.minimum, signal.maximum, allow_nan=False)


@pytest.mark.parametrize("codec", PROTOCOL.messages, ids=lambda c: c.name)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
@pytest.mark.slow
def test_encode_and_decode_match_cantools(codec, data):
    db = PROTOCOL.database
    counter = data.draw(st.integers(0, 255), label="counter")
    values = tuple(data.draw(st.one_of(physical(s), anywhere(s)), label=s.name) for s in codec.signals)
    cycle = data.draw(st.integers(0, 2**32 - 1), label="cycle") if codec.fresh else None
    frame = codec.encode(counter, *values, cycle=cycle) if codec.fresh else codec.encode(counter, *values)
    named = {"CRC": frame[0] | (frame[1] << 8), "Counter": counter}
    if codec.fresh:  # the low 16 bits of the SYNC cycle, in bytes 3-4
        named["SyncCycle"] = cycle & 0xFFFF
        assert frame[3] | (frame[4] << 8) == cycle & 0xFFFF
    named.update(zip(codec.signal_names, values))
    expected = db.encode_message(codec.frame_id, named, strict=True)
    assert frame == expected
    decoded = db.decode_message(codec.frame_id, frame, decode_choices=False)
    assert decoded["Counter"] == counter
    assert codec.decode(frame) == tuple(decoded[n] for n in codec.signal_names)


def test_crc_is_crc16_ccitt_false():
    # the standard check value of CRC-16/CCITT-FALSE (AUTOSAR Crc_CalculateCRC16)
    from binascii import crc_hqx
    assert crc_hqx(b"123456789", 0xFFFF) == 0x29B1
    # Profile 5: body first, then the data id low byte, high byte
    assert crc16(b"\x05\x01", (0x1234).to_bytes(2, "little")) == crc_hqx(b"\x05\x01\x34\x12", 0xFFFF)


def test_crc_covers_the_data_id(protocol):
    c = protocol.JOINT_CMD
    frame = c.encode(1, 0.25)
    assert (frame[0] | frame[1] << 8) == crc16(frame[2:], c.data_id_le)
    assert (frame[0] | frame[1] << 8) != crc16(frame[2:], (c.data_id ^ 1).to_bytes(2, "little"))


def test_out_of_range_saturates_and_nan_raises(protocol):
    c = protocol.HANDLE_CMD
    hi = c.signals[0].maximum
    assert c.decode(c.encode(0, 1e9)) == pytest.approx((hi,))
    assert c.decode(c.encode(0, -math.inf)) == pytest.approx((-hi,))
    with pytest.raises(EncodeError, match="HANDLE_CMD.TorqueCmd is NaN"):
        c.encode(0, math.nan)


def test_compiled_once_no_text_in_the_hot_path(protocol):
    # the hot path is generated code over struct: no cantools object is consulted
    c = protocol.JOINT_STATE
    assert c.encode.__code__.co_filename == "<codec JOINT_STATE>"
    names = set(c.encode.__code__.co_names) | set(c.decode.__code__.co_names)
    assert names <= {"pack_body", "crc_hqx", "pack_crc", "did", "EncodeError", "round", "unpack",
                     "encode_at"}
    # the 1 kHz path of a SYNC-bound message: encode_at, generated too
    assert c.encode_at.__code__.co_filename == "<codec JOINT_STATE>"
    assert set(c.encode_at.__code__.co_names) <= {"pack_body", "crc_hqx", "pack_crc", "did", "EncodeError",
                                                  "round"}
