"""E2E Profile 5 on receive: corrupted, repeated, out-of-sequence and masqueraded frames are refused."""

from __future__ import annotations

import pytest

from dyrac.dbc.e2e import E2EReceiver, E2EStatus


def frames(codec, n, start=0):
    return [codec.encode((start + i) & 0xFF, *[0.0] * len(codec.signals)) for i in range(n)]


def test_in_sequence_frames_are_ok(protocol):
    c = protocol.JOINT_STATE
    rx = E2EReceiver(c.length, c.data_id)
    assert [rx.check(f) for f in frames(c, 300)] == [E2EStatus.OK] * 300  # wraps 255 -> 0


def test_wrong_checksum_is_refused(protocol):
    c = protocol.JOINT_CMD
    rx = E2EReceiver(c.length, c.data_id)
    good = c.encode(0, 0.1)
    assert rx.check(good) == E2EStatus.OK
    bad = bytearray(c.encode(1, 0.1))
    bad[0] ^= 0x01
    assert rx.check(bad) == E2EStatus.ERROR
    assert rx.check(c.encode(1, 0.1)) == E2EStatus.OK


def test_every_single_bit_flip_in_every_message_is_detected(protocol):
    flips = 0
    for c in protocol.messages:
        good = c.encode(7, *[0.0] * len(c.signals))
        for byte in range(c.length):
            for bit in range(8):
                rx = E2EReceiver(c.length, c.data_id)
                rx.check(c.encode(6, *[0.0] * len(c.signals)))
                bad = bytearray(good)
                bad[byte] ^= 1 << bit
                assert rx.check(bad) == E2EStatus.ERROR, (c.name, byte, bit)
                flips += 1
    assert flips == 8 * sum(c.length for c in protocol.messages)


def test_wrong_length_and_wrong_data_id_are_refused(protocol):
    c = protocol.HANDLE_STATE
    rx = E2EReceiver(c.length, c.data_id)
    assert rx.check(c.encode(0, 0.1, 0.2, 0.3)[:-1]) == E2EStatus.ERROR
    other = protocol.JOINT_CMD  # same bytes under another message's data id
    rx2 = E2EReceiver(other.length, other.data_id)
    forged = bytearray(other.encode(0, 0.0))
    forged[0:2] = c.encode(0, 0.0, 0.0, 0.0)[0:2]
    assert rx2.check(forged) == E2EStatus.ERROR


def test_repeated_and_jumped_counters(protocol):
    c = protocol.STIFF_CMD
    rx = E2EReceiver(c.length, c.data_id, max_delta=2)
    f = lambda n: c.encode(n & 0xFF, 10.0, 0.1)  # noqa: E731
    assert rx.check(f(10)) == E2EStatus.OK
    assert rx.check(f(10)) == E2EStatus.REPEATED
    assert rx.check(f(12)) == E2EStatus.OK_SOME_LOST  # one lost, within max_delta
    assert rx.check(f(20)) == E2EStatus.WRONG_SEQUENCE
    assert rx.check(f(13)) == E2EStatus.OK  # the known stream goes on


def test_a_replayed_burst_does_not_capture_the_receiver(protocol):
    c = protocol.JOINT_CMD
    rx = E2EReceiver(c.length, c.data_id, max_delta=2, resync_frames=3)
    for n in range(50, 60):
        assert rx.check(c.encode(n, 0.0)) == E2EStatus.OK
    # two old frames replayed back to back: both refused, the live stream unaffected
    assert rx.check(c.encode(20, 0.9)) == E2EStatus.WRONG_SEQUENCE
    assert rx.check(c.encode(21, 0.9)) == E2EStatus.WRONG_SEQUENCE
    assert rx.check(c.encode(60, 0.0)) == E2EStatus.OK


def test_a_restarted_sender_is_adopted_after_resync_frames(protocol):
    c = protocol.JOINT_CMD
    rx = E2EReceiver(c.length, c.data_id, max_delta=2, resync_frames=3)
    for n in range(100, 110):
        rx.check(c.encode(n, 0.0))
    got = [rx.check(c.encode(n, 0.0)) for n in range(0, 5)]
    assert got == [E2EStatus.WRONG_SEQUENCE, E2EStatus.WRONG_SEQUENCE, E2EStatus.OK_SOME_LOST,
                   E2EStatus.OK, E2EStatus.OK]


def test_bad_parameters():
    with pytest.raises(ValueError):
        E2EReceiver(8, 1, max_delta=0)
