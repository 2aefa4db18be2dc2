"""The ``unixcan`` bus: CAN FD frames between processes of one host, without AF_CAN.

Behaviour only (what arrives, where, in which order, what is refused); what it
costs is measured by benchmarks/bench_realtime.py.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest

from dyrac.hal.bus import BusConfig, BusError, open_bus, resolve_interface
from dyrac.hal.endpoint import Endpoint
from dyrac.hal.unixcan import INTERFACE, UnixCanBus, channel_folder, decode_frames, encode_frames

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]


@pytest.fixture
def root(monkeypatch):
    """A short private folder for the channels (socket paths are limited to 107 bytes)."""
    d = tempfile.mkdtemp(prefix="ucan-", dir="/tmp")
    monkeypatch.setenv("DYRAC_UNIXCAN_DIR", d)
    yield Path(d)
    leftovers = [p.name for p in Path(d).glob("*/*") if not p.name.startswith(".")]
    shutil.rmtree(d, ignore_errors=True)
    assert not leftovers, f"sockets left behind: {leftovers}"


@pytest.fixture
def buses(root):
    opened: list[UnixCanBus] = []

    def make(channel: str = "ch", **kw) -> UnixCanBus:
        b = UnixCanBus(channel=channel, **kw)
        opened.append(b)
        return b

    yield make
    for b in opened:
        b.shutdown()


def fields(m: can.Message) -> tuple:
    return (m.timestamp, m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame,
            m.is_fd, m.bitrate_switch, m.error_state_indicator, m.dlc, bytes(m.data))


FRAMES = [
    can.Message(arbitration_id=0x123, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                is_extended_id=False),
    can.Message(arbitration_id=0x7FF, data=b"\x01\x02\x03", is_fd=True, error_state_indicator=True,
                is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff" * 8, is_extended_id=True),
    can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=4, is_extended_id=False),
    can.Message(arbitration_id=0x1004, is_error_frame=True, data=bytes(8), is_extended_id=False),
    can.Message(arbitration_id=0x0, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x55, data=bytes(range(12)), is_fd=True, is_extended_id=False),
]


def test_every_field_of_classic_and_fd_frames_arrives_exactly(buses):
    stamps = iter([100.25 + i * 1e-6 for i in range(len(FRAMES))])
    a, b = buses(clock=lambda: next(stamps)), buses()
    for m in FRAMES:
        a.send(m)
    got = [b.recv(1.0) for _ in FRAMES]
    assert [fields(m)[1:] for m in got] == [fields(m)[1:] for m in FRAMES]
    assert [m.timestamp for m in got] == [100.25 + i * 1e-6 for i in range(len(FRAMES))]
    assert all(m.is_rx and m.channel == "ch" for m in got)
    assert b.recv(0) is None and a.recv(0) is None  # nothing more; the sender hears nothing


@pytest.mark.slow
def test_every_other_member_receives_in_send_order_and_the_sender_does_not(buses):
    a, b, c = buses(), buses(), buses()
    for i in range(50):
        (a if i % 2 else b).send(can.Message(arbitration_id=i, data=bytes([i]), is_extended_id=False))
    assert [m.arbitration_id for m in iter(lambda: c.recv(0.5), None)] == list(range(50))
    assert [m.arbitration_id for m in iter(lambda: a.recv(0), None)] == list(range(0, 50, 2))
    assert [m.arbitration_id for m in iter(lambda: b.recv(0), None)] == list(range(1, 50, 2))
    assert a.members == b.members == c.members == 2


def test_a_member_that_joins_hears_the_next_frame_and_one_that_left_is_dropped(buses):
    a = buses()
    a.send(can.Message(arbitration_id=1, is_extended_id=False))  # nobody to hear it
    b = buses()
    a.send(can.Message(arbitration_id=2, is_extended_id=False))  # a has not read since b joined
    assert b.recv(1.0).arbitration_id == 2
    c = buses()
    b.shutdown()
    a.send(can.Message(arbitration_id=3, is_extended_id=False))
    assert c.recv(1.0).arbitration_id == 3
    assert a.members == 1 and c.members == 1


def test_own_frames_on_request(buses):
    a, b = buses(receive_own_messages=True), buses()
    a.send(can.Message(arbitration_id=0x42, data=b"\x07", is_extended_id=False))
    own, other = a.recv(1.0), b.recv(1.0)
    assert fields(own) == fields(other)
    assert not own.is_rx and other.is_rx


@pytest.mark.slow
def test_a_batch_arrives_as_the_same_frames_sent_one_by_one(buses):
    stamp = [5.0]
    a, b, c = buses(clock=lambda: stamp[0]), buses(), buses()
    a.send_batch(FRAMES)
    for m in FRAMES:
        a.send(m)
    got = [fields(m) for m in iter(lambda: b.recv(0.5), None)]
    assert got[:len(FRAMES)] == got[len(FRAMES):] == [(5.0,) + fields(m)[1:] for m in FRAMES]
    assert len([m for m in iter(lambda: c.recv(0.5), None)]) == 2 * len(FRAMES)


def test_refused_frames_raise_and_a_refused_batch_sends_nothing(buses):
    classic, b = buses(fd=False), buses()
    with pytest.raises(can.CanOperationError, match="fd=True"):
        classic.send(FRAMES[0])
    with pytest.raises(can.CanOperationError, match="at most 8"):
        classic.send(can.Message(arbitration_id=1, data=bytes(9), is_extended_id=False))
    fd = buses()
    with pytest.raises(can.CanOperationError, match="at most 64"):
        fd.send(can.Message(arbitration_id=1, data=bytes(65), is_fd=True, is_extended_id=False))
    with pytest.raises(can.CanOperationError, match="out of range"):
        fd.send(can.Message(arbitration_id=0x800, is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        fd.send_batch([FRAMES[2], can.Message(arbitration_id=1, data=bytes(70), is_fd=True)])
    assert b.recv(0.1) is None  # the good frame of the refused batch did not go either
    fd.shutdown()
    with pytest.raises(can.CanOperationError, match="shut down"):
        fd.send(FRAMES[2])


@pytest.mark.slow
def test_the_endpoint_counts_a_refused_batch_frame_by_frame(buses):
    a, b = buses(fd=False), buses(fd=False)
    ep = Endpoint(a)
    good = can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False)
    assert ep.send([good, FRAMES[0], good]) == 1  # the FD frame fails, the two others go
    assert (ep.stats.tx_frames, ep.stats.tx_errors) == (2, 1)
    assert [m.arbitration_id for m in iter(lambda: b.recv(0.5), None)] == [0x10, 0x10]
    assert ep.send([good, good]) == 0 and ep.stats.tx_frames == 4


def test_exact_id_filters_act_before_queueing_others_in_software(buses):
    a, b = buses(), buses()
    b.set_filters([{"can_id": 0x20, "can_mask": 0x7FF, "extended": False}])
    for i in (0x10, 0x20, 0x30, 0x20):
        a.send(can.Message(arbitration_id=i, is_extended_id=False))
    # the frames are in b's socket once sent: recv(0) finds the matching ones past the others
    assert [b.recv(0).arbitration_id, b.recv(0).arbitration_id, b.recv(0)] == [0x20, 0x20, None]
    b.set_filters([{"can_id": 0x100, "can_mask": 0x700, "extended": False}])  # a mask: software
    for i in (0x10, 0x123, 0x1FF, 0x200):
        a.send(can.Message(arbitration_id=i, is_extended_id=False))
    assert [m.arbitration_id for m in iter(lambda: b.recv(0.3), None)] == [0x123, 0x1FF]


def test_recv_waits_for_a_frame_and_times_out_without_one(buses):
    a, b = buses(), buses()
    t0 = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.05
    threading.Timer(0.05, lambda: a.send(FRAMES[1])).start()
    got = b.recv(5.0)
    assert got is not None and bytes(got.data) == bytes(FRAMES[1].data)


def test_a_full_receiver_loses_frames_counted_the_others_get_them_all(buses):
    a, sleeper, reader = buses(), buses(), buses()
    n = 0
    got = 0
    while not a.tx_dropped:
        a.send(can.Message(arbitration_id=n & 0x7FF, data=bytes(64), is_fd=True, is_extended_id=False))
        n += 1
        got += sum(1 for _ in iter(lambda: reader.recv(0), None))
        assert n < 200_000, "the sleeping receiver never filled"
    assert got == n  # the reading member missed nothing
    assert a.tx_dropped == 1
    first = sleeper.recv(0)
    assert first is not None and first.arbitration_id == 0  # what it queued is intact, in order


def test_a_dead_members_socket_is_removed_by_the_next_to_join(buses, root):
    folder = channel_folder("ch", root)
    folder.mkdir(parents=True)
    ghost = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    ghost.bind(str(folder / "99999-dead"))
    ghost.close()  # bound, never unlinked: what a killed process leaves
    a, b = buses(), buses()
    assert not (folder / "99999-dead").exists()
    a.send(FRAMES[0])
    assert b.recv(1.0) is not None


def test_packets_that_are_not_unixcan_are_refused_and_counted(buses):
    with pytest.raises(ValueError):
        decode_frames(b"hello", "x")
    with pytest.raises(ValueError):
        decode_frames(encode_frames(FRAMES[:1], 0.0, True)[:-3], "x")
    a, b = buses(), buses()
    assert a.members == 1  # takes b's connection
    a._out[0].send(b"\x00garbage")
    a.send(FRAMES[5])
    assert b.recv(1.0).arbitration_id == FRAMES[5].arbitration_id
    assert b.rx_errors == 1


def test_channel_names_and_socket_paths_are_checked(root):
    for bad in ("", "a/b", "..", ".hidden"):
        with pytest.raises(ValueError):
            UnixCanBus(channel=bad)
    with pytest.raises(can.CanInitializationError, match="longer than"):
        UnixCanBus(channel="x" * 120)
    with pytest.raises(BusError, match="unixcan"):
        open_bus(BusConfig(interface=INTERFACE, channel="a/b"))


def test_python_can_and_the_bench_open_it_by_name(root):
    assert INTERFACE in can.VALID_INTERFACES  # registered through the can.interface entry point
    assert resolve_interface(INTERFACE, "bench").interface == INTERFACE
    with can.Bus(interface=INTERFACE, channel="bench", fd=True) as a, \
            open_bus(BusConfig(interface=INTERFACE, channel="bench")) as b:
        assert isinstance(b, UnixCanBus) and b.protocol == can.CanProtocol.CAN_FD
        a.send(FRAMES[0])
        assert bytes(b.recv(1.0).data) == bytes(FRAMES[0].data)
    assert {"interface": INTERFACE, "channel": "bench"} in can.detect_available_configs([INTERFACE])


ECHO = textwrap.dedent("""
    import sys, can
    from dyrac.hal.unixcan import UnixCanBus
    bus = UnixCanBus(channel="x", clock=lambda: 42.0)
    print("ready", flush=True)
    for _ in range(int(sys.argv[1])):
        m = bus.recv(10.0)
        m.arbitration_id += 1
        bus.send(m)
    bus.shutdown()
""")


@pytest.mark.slow
def test_frames_cross_processes_both_ways(buses):
    a = buses("x")
    frames = [FRAMES[0], FRAMES[2], FRAMES[6]]
    proc = subprocess.Popen([sys.executable, "-c", ECHO, str(len(frames))], stdout=subprocess.PIPE,
                            text=True, env=os.environ.copy())
    try:
        assert proc.stdout.readline().strip() == "ready"
        for m in frames:
            a.send(m)
            back = a.recv(10.0)
            assert back.arbitration_id == m.arbitration_id + 1
            assert fields(back)[2:] == fields(m)[2:]
            assert back.timestamp == 42.0  # stamped by the echoing process's clock
    finally:
        assert proc.wait(20) == 0


@pytest.mark.slow
def test_lockstep_across_processes_equals_lockstep_in_process(tmp_path, root):
    """dyrac sim-ecu processes and dyrac run on unixcan: the trace of the in-process bench."""
    env = os.environ.copy()
    procs = [subprocess.Popen(DYRAC + ["sim-ecu", "-i", INTERFACE, "-c", "bench", "--node", node,
                                       *extra, "--relaxed-timing", "--sync-timeout", "5"],
                              stderr=subprocess.PIPE, text=True, env=env)
             for node, extra in (("actuator", ()), ("handle", ("--operator", "strike")))]
    try:
        for p in procs:
            line = p.stderr.readline()
            assert line.startswith("dyrac sim-ecu: ") and ": error:" not in line, line + p.stderr.read()
        over = tmp_path / "unixcan.csv"
        run = subprocess.run(DYRAC + ["run", "-i", INTERFACE, "-c", "bench", "--clock", "lockstep",
                                      "--mode", "A", "--duration", "0.8", "--trace", str(over),
                                      "--json"], capture_output=True, text=True, env=env, timeout=300)
        assert run.returncode == 0, run.stderr
        summary = json.loads(run.stdout)
        assert summary["cycles"] == 800 and summary["missing_inputs"] == 0
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)
    inproc = tmp_path / "inproc.csv"
    sim = subprocess.run(DYRAC + ["sim", "--mode", "A", "--operator", "strike", "--duration", "0.8",
                                  "--trace", str(inproc)], capture_output=True, text=True, env=env)
    assert sim.returncode == 0, sim.stderr
    assert over.read_text() == inproc.read_text()


def _relaxed_nodes(tmp_path: Path, channel: str) -> tuple[Path, subprocess.Popen]:
    """A configuration for real time on a loaded machine (answers may come late: the run goes
    on), and both simulated nodes serving ``channel`` under it, started."""
    conf = tmp_path / "slow.toml"
    conf.write_text("[loop]\nstale_cycles = 10000\nread_timeout_realtime = 0.002\n"
                    "[actuator]\nwatchdog_timeout = 5.0\n[handle]\nwatchdog_timeout = 5.0\n"
                    "[safety]\nrelaxed_timing = true\n")
    node = subprocess.Popen(DYRAC + ["sim-ecu", "-i", INTERFACE, "-c", channel, "--relaxed-timing",
                                     "--sync-timeout", "5", "--config", str(conf)],
                            stderr=subprocess.PIPE, text=True)
    line = node.stderr.readline()
    if not line.startswith("dyrac sim-ecu: ") or ": error:" in line:
        node.kill()
        raise AssertionError(line + node.stderr.read())
    return conf, node


@pytest.mark.slow
def test_a_real_time_runs_frame_log_is_written_from_the_consumers_own_bus(tmp_path, root):
    """Real time on unixcan: the telemetry process logs every frame from a bus of its own."""
    from dyrac.dbc import load_protocol

    protocol = load_protocol()
    conf, node = _relaxed_nodes(tmp_path, "rt")
    env = os.environ.copy()
    try:
        log = tmp_path / "run.asc"
        run = subprocess.run(DYRAC + ["run", "-i", INTERFACE, "-c", "rt", "--duration", "0.3", "--config",
                                      str(conf), "--log", str(log), "--json"],
                             capture_output=True, text=True, env=env, timeout=300)
        assert run.returncode == 0, run.stderr
    finally:
        node.terminate()
        node.wait(20)
    summary = json.loads(run.stdout)
    frames = list(can.ASCReader(str(log)))
    assert len(frames) == summary["link"]["logged_frames"]
    # every frame the loop sent is there: SYNC's cycle numbers count up without a gap
    cycles = [protocol.SYNC.decode(bytes(f.data))[0] for f in frames
              if f.arbitration_id == protocol.SYNC.frame_id]
    assert cycles[:300] == list(range(300))
    sent = {m.frame_id for m in protocol.messages if "MASTER" in m.senders}
    assert {m.is_rx for m in frames if m.arbitration_id in sent} == {False}
    assert {m.is_rx for m in frames if m.arbitration_id not in sent} == {True}
    assert any(m.is_fd for m in frames)


@pytest.mark.slow
def test_a_real_time_runs_frame_log_that_cannot_be_written_halts_the_run(tmp_path, root):
    """The telemetry process's frame log on a full disk (a 64 KiB tmpfs): the loop halts the run
    through its halt path, the summary says why, exit status 3, one line. (A file size limit
    cannot stand in here: it also refuses the shared memory of the hand-off.)"""
    disk = tmp_path / "small"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(disk)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (tests/test_one_door.py covers a failed write in-process)")
    conf, node = _relaxed_nodes(tmp_path, "rtfull")
    try:
        log = disk / "run.log"
        run = subprocess.run(DYRAC + ["run", "-i", INTERFACE, "-c", "rtfull", "--duration", "30", "--config",
                                      str(conf), "--log", str(log), "--json"],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 3, run.stderr
        summary = json.loads(run.stdout)
        assert summary["stop_reason"].startswith("writing the frame log failed"), summary["stop_reason"]
        # halted before the run's own end (how soon depends on when the telemetry process runs)
        assert summary["cycles"] < 30000
        assert all(s.startswith(("actuator DISABLED", "handle DISABLED"))
                   for s in summary["node_states"].values()), summary["node_states"]
        err = [x for x in run.stderr.strip().splitlines() if "warning" not in x]
        assert len(err) == 1 and "run.log: writing the frame log failed" in err[0], run.stderr
        data = log.read_bytes()
        assert data.endswith(b"\n") and len(list(can.LogReader(str(log)))) > 100
    finally:
        node.terminate()
        node.wait(20)
        subprocess.run(["umount", str(disk)], check=False)
