"""Standard CAN logs: every frame of a run, readable by python-can, decodable by cantools."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import can
import cantools
import pytest

from dyrac.dbc import DEFAULT_DBC
from dyrac.harness.rig import SimRig
from dyrac.harness.config import load_config
from dyrac.hal.log import read_log

from .helpers import channel


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
@pytest.mark.slow
def test_sim_log_holds_every_frame_and_decodes(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    cfg = load_config(overrides={"operator.profile": "step"})
    with SimRig(cfg, log=str(path)) as rig:
        result = rig.run(cfg, 1.0)
        sent = (rig.master.endpoint.stats.tx_frames + rig.actuator.endpoint.stats.tx_frames
                + rig.handle.endpoint.stats.tx_frames)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    frames = list(can.LogReader(str(path)))
    assert len(frames) == sent == result.link["logged_frames"]
    names = set()
    for f in frames:
        assert f.is_fd
        decoded = db.decode_message(f.arbitration_id, bytes(f.data), decode_choices=False)
        names.add(db.get_message_by_frame_id(f.arbitration_id).name)
        assert "CRC" in decoded
    assert {"SYNC", "JOINT_CMD", "STIFF_CMD", "HANDLE_CMD", "JOINT_STATE", "STIFF_STATE",
            "HANDLE_STATE", "ACTUATOR_STATUS", "HANDLE_STATUS", "MASTER_STATUS", "NODE_CTRL",
            "ENV_CFG", "ACTUATOR_IDENTITY", "HANDLE_IDENTITY"} == names  # identities: sent at boot
    # timestamps are bench time on the in-process bus, in epoch seconds from the run's start
    # (whole seconds, so bench time reads off the fraction): SYNC n at n ms
    syncs = [f for f in frames if f.arbitration_id == 0x80]
    cycle = [db.decode_message(0x80, bytes(f.data))["Cycle"] for f in syncs]
    assert cycle[:1000] == list(range(1000))
    t0 = syncs[0].timestamp
    if suffix != ".asc":  # ASC holds times from its header's date on
        assert t0 == int(t0) and abs(t0 - time.time()) < 60
    assert syncs[500].timestamp - t0 == pytest.approx(0.5, abs=1e-6)
    # the loop's frames are T, the simulated devices' R, on the configured channel name
    assert {f.is_rx for f in frames if f.arbitration_id == 0x80} == {False}
    assert {f.is_rx for f in frames if f.arbitration_id == 0x180} == {True}
    if suffix == ".log":
        assert {f.channel for f in frames} == {"dyrac"}


@pytest.mark.slow
def test_log_through_the_cli_and_replay_onto_a_bus(tmp_path):
    log = tmp_path / "run.asc"
    out = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "sim", "--duration", "0.3",
                          "--log", str(log)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    recorded = [m for m in read_log(log)]
    # replay with python-can's virtual interface onto a listener in this process
    ch = channel("replay")
    listener = can.Bus(interface="virtual", channel=ch)
    got: list[can.Message] = []
    done = threading.Event()

    def collect():
        while not done.is_set():
            m = listener.recv(0.05)
            if m is not None:
                got.append(m)

    th = threading.Thread(target=collect)
    th.start()
    try:
        from dyrac.cli.main import main
        assert main(["replay", str(log), "--interface", "virtual", "--channel", ch, "--speed", "0"]) == 0
    finally:
        import time
        time.sleep(0.2)
        done.set()
        th.join()
        listener.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, bytes(m.data)) for m in recorded]


@pytest.mark.slow
def test_bad_log_names(tmp_path):
    out = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "sim", "--log",
                          str(tmp_path / "x.mp3")], capture_output=True, text=True)
    assert out.returncode == 2 and "unknown log format '.mp3'" in out.stderr
    out = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "replay", "/nonexistent.blf",
                          "--interface", "virtual", "--channel", "x"], capture_output=True, text=True)
    assert out.returncode == 2 and "no such log file" in out.stderr
