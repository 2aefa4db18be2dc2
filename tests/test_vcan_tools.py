"""The vcan tier's checks of what CAN tools see: candump's own lines, a classic vcan refused.

Real kernel SocketCAN (native vcan or the guest kernel of scripts/vcan-guest) and the real
`candump` of can-utils (installed by scripts/test where apt-get can). Frames go out on vcan1,
where no other node of the tier talks.
"""

from __future__ import annotations

import queue
import re
import shutil
import subprocess
import sys
import threading
import time

import can
import pytest

from dyrac.hal.bus import BusConfig
from dyrac.hal.log import FrameRecorder, read_log

from . import forkserver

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


PROBE, END = 0x7F5, 0x7F6  #: ids of the frames that tell when candump listens, and that all came


@pytest.mark.skipif(shutil.which("candump") is None, reason="can-utils' candump is not installed")
def test_our_log_lines_are_candumps_lines(vcan, tmp_path):
    log = tmp_path / "ours.log"
    rec = FrameRecorder(log, BusConfig(interface="socketcan", channel="vcan1"), threaded=True)
    # line-buffered (stdbuf): each frame's line is read as candump prints it
    dump = subprocess.Popen(["stdbuf", "-oL", "candump", "-L", "-x", "vcan1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in dump.stdout], daemon=True)
    reader.start()

    def until(frame_id: int, send: can.BusABC | None = None) -> list[str]:
        """candump's lines up to one of ``frame_id`` (sent again and again, if asked), without it."""
        got: list[str] = []
        t_end = time.monotonic() + 600
        while time.monotonic() < t_end:
            if send is not None:
                send.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=b"\x00"))
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if f" {frame_id:03X}#" in line:
                return got
            got.append(line.rstrip("\n"))
        raise AssertionError(f"candump printed no frame {frame_id:03X}: {got}")

    try:
        tx = can.Bus(interface="socketcan", channel="vcan1", fd=True)
        try:
            until(PROBE, send=tx)  # candump's socket is bound, whenever that was
            for m in frames():
                tx.send(m)
            tx.send(can.Message(arbitration_id=END, is_extended_id=False, data=b"\x00"))
        finally:
            tx.shutdown()
        # the probes still queued before the first frame are left out too
        theirs = [line for line in until(END) if f" {PROBE:03X}#" not in line]
    finally:
        rec.settle(at_least=len(frames()) + 2)  # the frames, END and at least one probe
        rec.close()
        dump.terminate()
        _, err = dump.communicate(timeout=60)
        reader.join(10)
    ours = [a for a in log.read_text().splitlines() if not re.search(f" ({PROBE:03X}|{END:03X})#", a)]
    assert len(ours) == len(frames()) == len(theirs), (ours, theirs, err)
    for a, b in zip(ours, theirs):
        assert STAMP.match(a) and STAMP.match(b), (a, b)
        assert a == b  # to the microsecond: the kernel's receive time, as candump prints it
    assert [m.bitrate_switch for m in read_log(log) if m.arbitration_id not in (PROBE, END)] == \
        [m.bitrate_switch for m in frames()]


def test_classic_vcan_is_refused_with_the_fix(vcan):
    subprocess.run(["ip", "link", "add", "dev", "vcan7", "type", "vcan"], check=True)
    try:
        # vcan starts in CAN FD mode (MTU 72) on current kernels; 16 is a classic CAN channel
        subprocess.run(["ip", "link", "set", "vcan7", "mtu", "16", "up"], check=True)
        out = forkserver.run([sys.executable, "-m", "dyrac", "run", "-i", "socketcan", "-c", "vcan7",
                              "--duration", "0.1"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 2
        assert out.stderr.count("\n") == 1, out.stderr
        assert "vcan7 is in classic CAN mode (MTU 16)" in out.stderr
        assert "`sudo ip link set vcan7 mtu 72`" in out.stderr
    finally:
        subprocess.run(["ip", "link", "del", "vcan7"], check=False)
