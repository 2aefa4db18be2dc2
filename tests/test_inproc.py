"""The in-process bus keeps python-can's contract."""

from __future__ import annotations

import threading
import time

import can

from dyrac.hal.inproc import InProcessBus

from .helpers import channel


def frame(i: int, fd: bool = True) -> can.Message:
    return can.Message(arbitration_id=i, data=bytes(12 if fd else 8), is_extended_id=False, is_fd=fd)


def test_delivery_order_no_self_reception_and_filters():
    ch = channel("inproc")
    a, b, c = InProcessBus(ch), InProcessBus(ch), InProcessBus(ch)
    try:
        c.set_filters([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
        for i in (0x100, 0x200, 0x100):
            a.send(frame(i))
        assert a.recv(0) is None  # a controller does not hear itself
        assert [b.recv(0).arbitration_id for _ in range(3)] == [0x100, 0x200, 0x100]
        assert [c.recv(0).arbitration_id for _ in range(2)] == [0x100, 0x100]
        assert c.recv(0) is None and b.recv(0) is None
        assert a.sent == 3
    finally:
        for x in (a, b, c):
            x.shutdown()


def test_overflow_drops_the_oldest_and_counts():
    ch = channel("inproc")
    a, b = InProcessBus(ch), InProcessBus(ch, queue_size=4)
    try:
        for i in range(6):
            a.send(frame(i + 1))
        assert b.overflows == 2
        assert [b.recv(0).arbitration_id for _ in range(4)] == [3, 4, 5, 6]
    finally:
        a.shutdown()
        b.shutdown()


def test_recv_waits_for_a_frame_from_another_thread():
    ch = channel("inproc")
    a, b = InProcessBus(ch), InProcessBus(ch)
    try:
        threading.Timer(0.05, lambda: a.send(frame(0x42))).start()
        t0 = time.monotonic()
        msg = b.recv(2.0)
        assert msg is not None and msg.arbitration_id == 0x42
        assert time.monotonic() - t0 < 1.9
        assert b.recv(0.05) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_classic_bus_refuses_fd_frames():
    ch = channel("inproc")
    a = InProcessBus(ch, fd=False)
    try:
        try:
            a.send(frame(1, fd=True))
        except can.CanOperationError as exc:
            assert "CAN FD" in str(exc)
        else:
            raise AssertionError("an FD frame went out on a classic bus")
        a.send(frame(1, fd=False))
    finally:
        a.shutdown()
