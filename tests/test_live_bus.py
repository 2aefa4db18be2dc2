"""A second master where a loop runs, a replay onto live nodes: heard, and refused unless forced."""

from __future__ import annotations

import contextlib
import io
import threading

import can

from dyrac.cli.main import main
from dyrac.dbc import load_protocol

from .helpers import channel

PROTOCOL = load_protocol()


@contextlib.contextmanager
def sending(ch: str, codec, values: tuple, period: float = 0.001):
    """A thread on the virtual channel ``ch`` sending ``codec`` frames every ``period`` s."""
    stop = threading.Event()
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)

    def loop() -> None:
        n = 0
        while not stop.wait(period):
            bus.send(can.Message(arbitration_id=codec.frame_id, data=codec.encode(n & 0xFF, *values),
                                 is_extended_id=False, is_fd=True, bitrate_switch=True))
            n += 1

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()
        bus.shutdown()


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def test_a_second_master_is_refused_where_a_loop_runs():
    ch = channel("second-master")
    with sending(ch, PROTOCOL.SYNC, (7,)):
        code, err = _run(["run", "-i", "virtual", "-c", ch, "--clock", "lockstep", "--duration", "0.01"])
    assert code == 2 and err.count("\n") == 1
    assert f"virtual {ch}: another master is running there (SYNC " in err and "--force" in err


def test_nodes_alone_are_no_second_master():
    from dyrac.harness.config import load_config
    from dyrac.harness.rig import BusRig

    ch = channel("nodes-only")
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": ch})
    with sending(ch, PROTOCOL.ACTUATOR_STATUS, (1, 0), period=0.005):
        with BusRig(cfg, realtime=False) as rig:  # the nodes a loop needs: heard, not refused
            assert rig.master is not None


def test_a_replay_onto_live_nodes_is_refused_unless_forced(tmp_path):
    log = tmp_path / "run.log"
    data = PROTOCOL.JOINT_CMD.encode(0, 0.5, cycle=3).hex().upper()
    log.write_text(f"(1.000000) vcan0 100##1{data}\n(1.001000) vcan0 100##1{data}\n")
    ch = channel("replay-live")
    with sending(ch, PROTOCOL.ACTUATOR_STATUS, (3, 0), period=0.002):
        code, err = _run(["replay", str(log), "-i", "virtual", "-c", ch, "--speed", "0"])
        assert code == 2 and err.count("\n") == 1
        assert f"virtual {ch} is live (ACTUATOR_STATUS " in err and "--force" in err
        code, err = _run(["replay", str(log), "-i", "virtual", "-c", ch, "--speed", "0", "--force"])
        assert code == 0 and "2 frames sent" in err
    code, err = _run(["replay", str(log), "-i", "virtual", "-c", channel("replay-quiet"), "--speed", "0"])
    assert code == 0 and "2 frames sent" in err  # nobody there: no refusal
