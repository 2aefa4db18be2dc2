"""Smoke test of real SocketCAN: one CAN FD frame from vcan0 back to vcan0.

It proves that the kernel side the project's vcan tests rely on is there: AF_CAN raw sockets,
CAN FD frames (mtu 72) and the two interfaces vcan0 and vcan1. Run it where vcan exists, or
anywhere through the runner, which brings vcan up natively or boots a guest kernel that has it:

    scripts/vcan-guest python -m pytest -m vcan

Elsewhere it skips. Only the standard library is needed; the python-can round trip runs only
when python-can is installed.
"""

from __future__ import annotations

import os
import socket
import struct

import pytest

# struct canfd_frame from <linux/can.h>: can_id (u32), len (u8), flags (u8), two reserved bytes,
# data[64]. Native byte order, 72 bytes in all: the CAN FD mtu.
CANFD_FRAME = struct.Struct("=IBBxx64s")
CANFD_MTU = CANFD_FRAME.size  # 72
CANFD_BRS = 0x01  # bit rate switch flag of canfd_frame.flags
CAN_SFF_MASK = 0x7FF
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000

# An 11-bit identifier unlikely to be used by anything else sharing a native vcan0.
TEST_ID = 0x5A3
# 12 bytes: one of the CAN FD lengths above classic CAN's 8.
PAYLOAD = bytes(range(0xA0, 0xAC))
RECV_TIMEOUT_S = 5.0  # generous: timing inside the guest kernel is not real time


def _interface_exists(name: str) -> bool:
    return os.path.exists(f"/sys/class/net/{name}")


def _interface_mtu(name: str) -> int:
    with open(f"/sys/class/net/{name}/mtu", encoding="ascii") as f:
        return int(f.read())


# the `vcan` fixture (tests/conftest.py) skips with instructions where there is no vcan,
# and fails instead under DYRAC_REQUIRE_VCAN=1 (scripts/test sets it: CI never skips the tier)
pytestmark = [pytest.mark.vcan, pytest.mark.usefixtures("vcan")]


def _open_canfd_socket(channel: str, accept_id: int | None = None) -> socket.socket:
    """A raw CAN socket bound to ``channel`` that sends and receives CAN FD frames.

    With ``accept_id``, the kernel delivers only standard frames with that identifier, so that
    other traffic on a shared interface cannot reach the test.
    """
    sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FD_FRAMES, 1)
        if accept_id is not None:
            mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG
            sock.setsockopt(
                socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", accept_id, mask)
            )
        sock.settimeout(RECV_TIMEOUT_S)
        sock.bind((channel,))
    except BaseException:
        sock.close()
        raise
    return sock


def test_vcan_interfaces_are_up_for_can_fd() -> None:
    assert _interface_exists("vcan0")
    assert _interface_exists("vcan1"), "vcan1 is missing"
    assert _interface_mtu("vcan0") == CANFD_MTU
    assert _interface_mtu("vcan1") == CANFD_MTU


def test_canfd_frame_round_trip_on_vcan0() -> None:
    with _open_canfd_socket("vcan0", accept_id=TEST_ID) as rx, _open_canfd_socket("vcan0") as tx:
        frame = CANFD_FRAME.pack(TEST_ID, len(PAYLOAD), CANFD_BRS, PAYLOAD)
        assert tx.send(frame) == CANFD_MTU

        received = rx.recv(CANFD_MTU)

    assert len(received) == CANFD_MTU, "received a classic CAN frame instead of a CAN FD one"
    can_id, length, flags, data = CANFD_FRAME.unpack(received)
    assert can_id == TEST_ID
    assert length == len(PAYLOAD)
    assert data[:length] == PAYLOAD
    # Newer kernels also set CANFD_FDF (0x04) on received frames; only BRS is ours to check.
    assert flags & CANFD_BRS


def test_canfd_round_trip_through_python_can() -> None:
    can = pytest.importorskip("can")
    filters = [{"can_id": TEST_ID, "can_mask": CAN_SFF_MASK, "extended": False}]
    with (
        can.Bus(interface="socketcan", channel="vcan0", fd=True, can_filters=filters) as rx,
        can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx,
    ):
        tx.send(
            can.Message(
                arbitration_id=TEST_ID,
                is_extended_id=False,
                is_fd=True,
                bitrate_switch=True,
                data=PAYLOAD,
            )
        )
        msg = rx.recv(timeout=RECV_TIMEOUT_S)

    assert msg is not None, f"no frame received within {RECV_TIMEOUT_S} s"
    assert msg.arbitration_id == TEST_ID
    assert not msg.is_extended_id
    assert msg.is_fd
    assert bytes(msg.data) == PAYLOAD
