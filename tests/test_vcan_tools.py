"""The vcan tier's checks of what CAN tools see: candump's own lines, a classic vcan refused.

Real kernel SocketCAN (native vcan or the guest kernel of scripts/vcan-guest) and the real
`candump` of can-utils (installed by scripts/test where apt-get can). Frames go out on vcan1,
where no other node of the tier talks.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time

import can
import pytest

from dyrac.hal.bus import BusConfig
from dyrac.hal.log import FrameRecorder, read_log

pytestmark = pytest.mark.vcan
STAMP = re.compile(r"^\(\d{10}\.\d{6}\) ")


def frames() -> list[can.Message]:
    out = []
    for i, n in enumerate((0, 3, 8, 12, 16, 64)):
        out.append(can.Message(arbitration_id=0x100 + i, is_extended_id=False, is_fd=True,
                               bitrate_switch=bool(i % 2), error_state_indicator=(i == 4),
                               data=bytes(range(n))))
    out.append(can.Message(arbitration_id=0x7F0, is_extended_id=False, data=b"\x01\x02\x03"))
    out.append(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\xff"))
    return out


@pytest.mark.skipif(shutil.which("candump") is None, reason="can-utils' candump is not installed")
def test_our_log_lines_are_candumps_lines(vcan, tmp_path):
    log = tmp_path / "ours.log"
    rec = FrameRecorder(log, BusConfig(interface="socketcan", channel="vcan1"), threaded=True)
    dump = subprocess.Popen(["candump", "-L", "-x", "vcan1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)  # candump's socket is bound
        tx = can.Bus(interface="socketcan", channel="vcan1", fd=True)
        try:
            for m in frames():
                tx.send(m)
                time.sleep(0.01)
        finally:
            tx.shutdown()
        time.sleep(0.5)
    finally:
        rec.close()
        dump.terminate()
        theirs, err = dump.communicate(timeout=10)
    ours = log.read_text().splitlines()
    theirs_l = theirs.splitlines()
    assert len(ours) == len(frames()) == len(theirs_l), (ours, theirs_l, err)
    for a, b in zip(ours, theirs_l):
        assert STAMP.match(a) and STAMP.match(b), (a, b)
        assert STAMP.sub("", a) == STAMP.sub("", b)
    assert [m.bitrate_switch for m in read_log(log)] == [m.bitrate_switch for m in frames()]


def test_classic_vcan_is_refused_with_the_fix(vcan):
    subprocess.run(["ip", "link", "add", "dev", "vcan7", "type", "vcan"], check=True)
    try:
        # vcan starts in CAN FD mode (MTU 72) on current kernels; 16 is a classic CAN channel
        subprocess.run(["ip", "link", "set", "vcan7", "mtu", "16", "up"], check=True)
        out = subprocess.run([sys.executable, "-m", "dyrac", "run", "-i", "socketcan", "-c", "vcan7",
                              "--duration", "0.1"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2
        assert out.stderr.count("\n") == 1, out.stderr
        assert "vcan7 is in classic CAN mode (MTU 16)" in out.stderr
        assert "`sudo ip link set vcan7 mtu 72`" in out.stderr
    finally:
        subprocess.run(["ip", "link", "del", "vcan7"], check=False)
