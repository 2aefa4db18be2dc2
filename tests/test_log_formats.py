"""Every accepted frame-log format keeps every frame whole; the others are refused; damage is said.

Real formats through python-can's readers and writers (and the project's candump
writer); the candump line format is checked against can-utils' own documented
examples (lib.h) and, in the vcan tier, against lines written by candump itself.
"""

from __future__ import annotations

import gzip
import shutil
import logging
import re
import signal
import subprocess
import sys
import time

import can
import pytest

from dyrac.hal.bus import BusConfig, BusError
from dyrac.hal.log import (FORMATS, FrameRecorder, candump_line, check_log_path,
                           mf4_available, open_writer, read_log)
from dyrac.harness.config import load_config
from dyrac.harness.rig import SimRig

from .helpers import channel

LENGTHS = (0, 1, 5, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def varied_frames(n: int = 48, channel_name: str = "can1") -> list[can.Message]:
    """CAN FD frames with every combination of BRS, ESI, direction, and every FD length."""
    out = []
    for i in range(n):
        length = LENGTHS[i % len(LENGTHS)]
        out.append(can.Message(timestamp=1_765_000_000.0 + i * 0.000125, arbitration_id=0x80 + i,
                               is_extended_id=False, is_fd=True, bitrate_switch=bool(i & 1),
                               error_state_indicator=bool(i & 2), is_rx=bool(i & 4),
                               channel=channel_name, data=bytes((i * 7 + k) & 0xFF for k in range(length))))
    # a classic frame among them
    out.append(can.Message(timestamp=1_765_000_000.5, arbitration_id=0x7FF, is_extended_id=False, is_fd=False,
                           is_rx=False, channel=channel_name, data=b"\x01\x02"))
    return out


WRITABLE = [s for s in FORMATS if s != ".mf4" or mf4_available()]


@pytest.mark.parametrize("suffix", WRITABLE)
@pytest.mark.slow
def test_every_format_round_trips_every_fd_flag(tmp_path, suffix):
    path = tmp_path / f"frames{suffix}"
    sent = varied_frames()
    w = open_writer(path, "can1")
    for m in sent:
        w.on_message_received(m)
    w.stop()
    warnings: list[str] = []
    back = list(read_log(path, warn=warnings.append))
    assert warnings == []
    assert len(back) == len(sent)
    for a, b in zip(sent, back):
        where = f"frame 0x{a.arbitration_id:X} in {suffix}"
        assert (b.arbitration_id, b.is_extended_id) == (a.arbitration_id, False), where
        assert (b.is_fd, b.bitrate_switch, b.error_state_indicator) == \
            (a.is_fd, a.bitrate_switch, a.error_state_indicator), where
        assert b.is_rx == a.is_rx, where
        assert (b.dlc, bytes(b.data)) == (a.dlc, bytes(a.data)), where
        assert b.timestamp == pytest.approx(a.timestamp, abs=2e-6) or suffix.startswith(".asc"), where
        if suffix.startswith(".log"):
            assert b.channel == "can1", where
        else:
            # BLF/ASC/MF4 store a channel number: can1 is channel 1
            assert b.channel == 1, where


@pytest.mark.parametrize("suffix", [".csv", ".trc", ".csv.gz", ".blf.gz", ".txt", ".db", ""])
def test_formats_that_lose_frames_are_refused_in_one_line(tmp_path, suffix):
    with pytest.raises(BusError) as err:
        check_log_path(tmp_path / f"x{suffix}")
    text = str(err.value)
    assert "\n" not in text and ".log (candump), .blf, .asc" in text


@pytest.mark.slow
def test_sim_refuses_trc_before_the_run_and_writes_nothing(tmp_path):
    path = tmp_path / "run.trc"
    out = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "0.2", "--log", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "no CAN FD frames" in out.stderr
    assert not path.exists()


def test_log_to_a_folder_is_refused(tmp_path):
    (tmp_path / "d.blf").mkdir()
    with pytest.raises(BusError, match="is a folder"):
        check_log_path(tmp_path / "d.blf")


# -- the candump format ----------------------------------------------------------------------
# can-utils' own examples of its frame syntax (lib.h: "123##1112233 -> CAN FD frame, flags =
# CANFD_BRS, len = 3", ...), each with the frame that gives it. The flags nibble of a CAN FD frame
# also carries CANFD_FDF (4), as candump prints it from a Linux 6.x kernel (checked against candump
# itself in tests/test_vcan_tools.py): lib.h's 123##1112233 is written 123##5112233.
CAN_UTILS_EXAMPLES = [
    ("123#", dict(arbitration_id=0x123, data=b"")),
    ("12345678#", dict(arbitration_id=0x12345678, is_extended_id=True, data=b"")),
    ("123#R", dict(arbitration_id=0x123, is_remote_frame=True)),
    ("123#R7", dict(arbitration_id=0x123, is_remote_frame=True, dlc=7)),
    ("123#00", dict(arbitration_id=0x123, data=b"\x00")),
    ("123#1122334455667788", dict(arbitration_id=0x123, data=bytes.fromhex("1122334455667788"))),
    ("123##4112233", dict(arbitration_id=0x123, is_fd=True, data=bytes.fromhex("112233"))),
    ("123##5112233", dict(arbitration_id=0x123, is_fd=True, bitrate_switch=True,
                          data=bytes.fromhex("112233"))),
    ("123##6112233", dict(arbitration_id=0x123, is_fd=True, error_state_indicator=True,
                          data=bytes.fromhex("112233"))),
    ("123##7", dict(arbitration_id=0x123, is_fd=True, bitrate_switch=True,
                    error_state_indicator=True, data=b"")),
]


@pytest.mark.parametrize("text,fields", CAN_UTILS_EXAMPLES)
def test_frames_are_written_in_can_utils_syntax(text, fields):
    msg = can.Message(timestamp=1700000000.123456, channel="vcan0", is_rx=True,
                      **{"is_extended_id": False, **fields})
    assert candump_line(msg) == f"(1700000000.123456) vcan0 {text} R\n"


def test_candump_line_times_and_direction():
    m = can.Message(timestamp=12.5000019, arbitration_id=0x80, is_extended_id=False, is_fd=True, bitrate_switch=True,
                    is_rx=False, channel="can0", data=b"\xaa")
    # seconds zero-padded to ten digits, microseconds as candump prints a timeval
    assert candump_line(m) == "(0000000012.500002) can0 080##5AA T\n"
    m.channel = None
    assert candump_line(m, "vcan9").split()[1] == "vcan9"


def test_sim_log_is_candump_exact(tmp_path):
    path = tmp_path / "run.log"
    cfg = load_config()
    with SimRig(cfg, log=str(path)) as rig:
        rig.run(cfg, 0.05)
    lines = path.read_text().splitlines()
    pattern = re.compile(r"^\((\d{10})\.(\d{6})\) dyrac ([0-9A-F]{3})##([4-7])((?:[0-9A-F]{2})*) ([RT])$")
    assert lines and all(pattern.match(line) for line in lines), lines[:3]
    t = [int(pattern.match(line)[1]) for line in lines]
    assert abs(t[0] - time.time()) < 60  # epoch seconds
    sync = [pattern.match(line) for line in lines if pattern.match(line)[3] == "080"]
    assert {m[4] for m in sync} == {"5"}  # FDF and BRS, as the DBC says
    assert {m[6] for m in sync} == {"T"}  # the loop sent it
    assert {pattern.match(line)[6] for line in lines if pattern.match(line)[3] == "180"} == {"R"}


def test_gz_log_is_gzip_of_the_plain_one(tmp_path):
    frames = varied_frames(12)
    for name in ("a.log", "a.log.gz"):
        w = open_writer(tmp_path / name, "can1")
        for m in frames:
            w.on_message_received(m)
        w.stop()
    assert gzip.decompress((tmp_path / "a.log.gz").read_bytes()) == (tmp_path / "a.log").read_bytes()


# -- damaged logs --------------------------------------------------------------------------------
def _written(tmp_path, suffix, n=400):
    path = tmp_path / f"w{suffix}"
    w = open_writer(path, "can1")
    for m in (varied_frames(n)):
        w.on_message_received(m)
    w.stop()
    return path


@pytest.mark.parametrize("suffix,cut", [(".log", 0.5), (".asc", 0.5), (".log.gz", 0.6), (".blf", 0.7),
                                        (".asc.gz", 0.6)])
def test_truncated_log_gives_one_warning_with_the_count(tmp_path, suffix, cut):
    path = _written(tmp_path, suffix)
    whole = len(list(read_log(path)))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut) + 3])  # +3: mid-line, mid-block
    warnings: list[str] = []
    frames = list(read_log(path, warn=warnings.append))
    assert len(warnings) == 1, warnings
    assert "\n" not in warnings[0] and f"read {len(frames)} frames" in warnings[0]
    assert len(frames) < whole


def test_blf_never_closed_is_warned(tmp_path):
    path = tmp_path / "open.blf"
    w = can.BLFWriter(str(path))
    for m in varied_frames(2000):
        w.on_message_received(m)
    w.file.flush()  # what a killed writer leaves: blocks on disk, header never written
    data = path.read_bytes()
    w.stop()
    path.write_bytes(data)
    warnings: list[str] = []
    list(read_log(path, warn=warnings.append))
    assert len(warnings) == 1 and "never closed" in warnings[0]


def test_corrupt_log_line_is_one_warning(tmp_path, caplog):
    path = _written(tmp_path, ".log", 20)
    lines = path.read_text().splitlines(keepends=True)
    lines[10] = "(garbage\n"
    path.write_text("".join(lines))
    with caplog.at_level(logging.WARNING, logger="dyrac.hal.log"):
        frames = list(read_log(path))
    assert len(frames) == 10
    assert [r.getMessage() for r in caplog.records if "read 10 frames" in r.getMessage()]


@pytest.mark.slow
def test_monitor_says_a_log_is_cut(tmp_path):
    path = tmp_path / "run.blf"
    cfg = load_config()
    with SimRig(cfg, log=str(path)) as rig:
        rig.run(cfg, 0.3)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    out = subprocess.run([sys.executable, "-m", "dyrac", "monitor", "--log", str(path), "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    warn = [line for line in out.stderr.splitlines() if "warning" in line]
    assert len(warn) == 1 and "cut short" in warn[0], out.stderr


# -- rotation and interrupts ---------------------------------------------------------------------
@pytest.mark.slow
def test_rotation_by_duration_and_size_keeps_every_frame(tmp_path):
    cfg = load_config()
    from dyrac.hal.log import LogSpec

    for spec in (LogSpec(tmp_path / "d.blf", max_seconds=0.25), LogSpec(tmp_path / "s.log", max_bytes=20_000)):
        with SimRig(cfg, log=spec) as rig:
            result = rig.run(cfg, 1.0)
            files = rig.recorder.files
        assert len(files) >= 4, files
        frames = [m for f in files for m in read_log(f)]
        assert len(frames) == result.link["logged_frames"]
        times = [m.timestamp for m in frames]
        assert times == sorted(times)
        if spec.max_seconds:
            for f in files:
                t = [m.timestamp for m in read_log(f)]
                assert t[-1] - t[0] < 0.25
        else:
            assert all(f.stat().st_size < 20_000 + 200 for f in files)


def test_recorder_close_is_idempotent_and_survives_a_dead_bus(tmp_path):
    ch = channel("rec")
    rec = FrameRecorder(tmp_path / "x.blf", BusConfig(interface="inproc", channel=ch), threaded=False)
    tx = can.Bus(interface="virtual", channel=ch)  # not the same wire: nothing arrives, no harm
    tx.shutdown()
    rec.bus.shutdown()  # the bus went away under the recorder
    rec.close()
    rec.close()
    assert list(read_log(tmp_path / "x.blf")) == []


@pytest.mark.slow
def test_sim_log_interrupted_reads_back_whole(tmp_path):
    path = tmp_path / "run.blf"
    proc = subprocess.Popen([sys.executable, "-m", "dyrac", "sim", "--duration", "60", "--log", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while (not path.exists() or path.stat().st_size < 200_000) and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    warnings: list[str] = []
    frames = list(read_log(path, warn=warnings.append))
    assert warnings == [] and len(frames) > 5000


# -- replay ------------------------------------------------------------------------------------
def test_replay_sends_fd_flags_and_reports_e2e_per_message(tmp_path, capsys):
    from dyrac.cli.main import main

    log = tmp_path / "run.log"
    cfg = load_config()
    with SimRig(cfg, log=str(log)) as rig:
        rig.run(cfg, 0.1)
    recorded = list(read_log(log))
    ch = channel("replay-fd")
    listener = can.Bus(interface="virtual", channel=ch, fd=True)
    try:
        assert main(["replay", str(log), "-i", "virtual", "-c", ch, "--speed", "0"]) == 0
        got = []
        m = listener.recv(1.0)
        while m is not None:
            got.append(m)
            m = listener.recv(0.2)
    finally:
        listener.shutdown()
    assert [(m.arbitration_id, m.is_fd, m.bitrate_switch, m.error_state_indicator, bytes(m.data))
            for m in got] == [(m.arbitration_id, m.is_fd, m.bitrate_switch, m.error_state_indicator,
                               bytes(m.data)) for m in recorded]
    err = capsys.readouterr().err
    assert f"{len(recorded)} frames sent" in err
    sync = next(line for line in err.splitlines() if line.strip().startswith("SYNC"))
    n_sync = sum(1 for m in recorded if m.arbitration_id == 0x80)
    assert re.search(rf"SYNC +{n_sync} frames, E2E OK {n_sync}$", sync), sync  # every one valid


def test_replay_refuses_fd_frames_on_a_classic_bus(tmp_path, capsys):
    from dyrac.cli.main import main

    log = tmp_path / "run.log"
    w = open_writer(log, "can0")
    for m in varied_frames(4):
        w.on_message_received(m)
    w.stop()
    assert main(["replay", str(log), "-i", "virtual", "-c", channel("replay-cc"), "--no-fd"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds CAN FD frames" in err


# -- times exactly as the tools that read the files have them -----------------------------------
class _KernelSocket:
    """What recvmsg gives on a SocketCAN socket with SO_TIMESTAMPNS (the host kernel has no CAN):
    one CAN FD frame per call, with its receive time in nanoseconds."""

    def __init__(self, times_ns):
        from can.interfaces.socketcan.socketcan import build_can_frame

        self.frame = build_can_frame(can.Message(arbitration_id=0x180, is_extended_id=False, is_fd=True,
                                                 bitrate_switch=True, data=bytes(16)))
        self.times = list(times_ns)

    def recvmsg(self, *args):
        import socket
        import struct

        ns = self.times.pop(0)
        stamp = struct.pack("@ll", ns // 1_000_000_000, ns % 1_000_000_000)
        return self.frame, [(socket.SOL_SOCKET, 35, stamp)], 0, ("vcan0",)


def _kernel_times(n=4000):
    import random

    rng = random.Random(7)
    base = 1_797_367_104 * 1_000_000_000
    return [base + rng.randrange(0, 10**12) for _ in range(n)]


def test_log_times_are_the_kernels_microseconds_as_candump_prints_them():
    # candump prints the kernel's receive time truncated to whole microseconds (a timeval);
    # python-can's own capture code, reading through the recorder's socket wrapper, gives that
    from can.interfaces.socketcan.socketcan import capture_message

    from dyrac.hal.log import KernelMicroseconds

    times = _kernel_times()
    sock = KernelMicroseconds(_KernelSocket(times))
    for ns in times:
        line = candump_line(capture_message(sock, True))
        us = ns // 1000
        assert line.startswith(f"({us // 1_000_000:010d}.{us % 1_000_000:06d}) vcan0 180##5"), (ns, line)


def test_without_the_wrapper_python_cans_float_times_miss_candumps():
    # the defect the wrapper removes: nanoseconds in a float at epoch magnitude
    from can.interfaces.socketcan.socketcan import capture_message

    times = _kernel_times()
    sock = _KernelSocket(times)
    wrong = sum(not candump_line(capture_message(sock, True)).startswith(
        f"({ns // 1000 // 1_000_000:010d}.{ns // 1000 % 1_000_000:06d})") for ns in times)
    assert wrong > len(times) // 4


@pytest.mark.skipif(not mf4_available(), reason="asammdf is not installed")
@pytest.mark.slow
def test_mf4_starts_at_its_first_frame(tmp_path):
    import asammdf

    path = tmp_path / "run.mf4"
    cfg = load_config()
    with SimRig(cfg, log=str(path)) as rig:  # a lockstep log: frame times are bench time from the start
        rig.run(cfg, 0.05)
    first = next(iter(read_log(path)))
    mdf = asammdf.MDF(str(path))
    start = mdf.header.start_time.timestamp()
    times = mdf.get("CAN_DataFrame.ID").timestamps
    mdf.close()
    assert start == pytest.approx(first.timestamp, abs=1e-6)
    assert times.min() == 0.0 and times[0] == 0.0  # no frame before the measurement's start


def test_asc_is_dated_by_its_first_frame_in_the_form_asc2log_reads(tmp_path):
    from datetime import datetime

    from dyrac.hal.log import asc_date

    path = tmp_path / "run.asc"
    w = open_writer(path, "can1")
    sent = varied_frames()
    for m in sent:
        w.on_message_received(m)
    w.stop()
    head = path.read_text().splitlines()
    first = datetime.fromtimestamp(sent[0].timestamp)
    assert head[0] == f"date {asc_date(sent[0].timestamp)}"
    assert re.fullmatch(r"date (Mon|Tue|Wed|Thu|Fri|Sat|Sun) [A-Z][a-z]{2} \d\d \d\d:\d\d:\d\d\.\d{3} [ap]m \d{4}",
                        head[0]), head[0]
    assert head[3] == f"Begin Triggerblock {asc_date(sent[0].timestamp)}"
    hour = first.hour % 12 or 12
    assert f" {hour:02d}:{first.minute:02d}:{first.second:02d}." in head[0]
    # python-can reads its frames back at their own times from the first
    back = list(read_log(path))
    assert [round(b.timestamp - back[0].timestamp, 6) for b in back] == \
        [round(m.timestamp - sent[0].timestamp, 6) for m in sent]


def _has_en_us_locale() -> bool:
    out = subprocess.run(["locale", "-a"], capture_output=True, text=True)
    return any(name.lower().replace("-", "") in ("en_us", "en_us.iso88591", "en_us.utf8")
               for name in out.stdout.split())


@pytest.mark.skipif(shutil.which("asc2log") is None, reason="can-utils' asc2log is not installed")
def test_asc2log_reads_our_asc_into_our_log_lines(tmp_path):
    # asc2log (can-utils) reads the date line with setlocale(LC_TIME, "en_US") for an am/pm date:
    # without that locale it reads no date line at all (scripts/test generates it)
    if not _has_en_us_locale():
        pytest.skip("asc2log needs the en_US locale to read any ASC date line (localedef -i en_US -f ISO-8859-1 en_US)")
    sent = [can.Message(timestamp=1_797_367_104.000_250 + i * 0.000_731, arbitration_id=0x80 + i,
                        is_extended_id=False, is_fd=True, bitrate_switch=bool(i & 1), is_rx=bool(i & 2),
                        channel="can0", data=bytes(range(8 + (i % 3) * 4))) for i in range(40)]
    asc, log = tmp_path / "run.asc", tmp_path / "run.log"
    for path in (asc, log):
        w = open_writer(path, "can0")
        for m in sent:
            w.on_message_received(m)
        w.stop()
    out = subprocess.run(["asc2log", "-I", str(asc), "-O", str(tmp_path / "back.log")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "Not able to determine" not in out.stderr, out.stderr
    theirs = (tmp_path / "back.log").read_text().splitlines()
    ours = log.read_text().splitlines()
    assert len(theirs) == len(ours) == len(sent)
    line = re.compile(r"^\((\d+)\.(\d{6})\) \S+ ([0-9A-F]{3})##([0-9A-F])([0-9A-F]*) ([RT])$")
    offsets = set()
    for a, b in zip(ours, theirs):
        ma, mb = line.match(a), line.match(b)
        assert ma and mb, (a, b)
        # the same frame: id, BRS/ESI (can-utils before 2025.01 prints no FDF bit), data, direction
        assert (ma[3], int(ma[4], 16) & 3, ma[5], ma[6]) == (mb[3], int(mb[4], 16) & 3, mb[5], mb[6])
        offsets.add((int(mb[1]) * 10**6 + int(mb[2])) - (int(ma[1]) * 10**6 + int(ma[2])))
    # the same times to the microsecond; asc2log leaves tm_isdst unset when it parses the date
    # (can-utils' get_date), so its clock may stand a whole hour off ours, never anything else
    assert len(offsets) == 1 and offsets.pop() in (0, 3_600_000_000, -3_600_000_000)
