"""``dyrac top``: the bus decoded in a terminal, from a frame log and from a live bus; completion.

The log is a faulted strike written by the simulated bench: every 4th JOINT_STATE corrupted for
100 ms, then the set points stopped (the actuator faults, the loop halts), so the table must show
refused frames, a message gone silent and a node in FAULT. On a terminal the table is redrawn in
place (a pseudo-terminal stands in for one here); elsewhere it is printed whole.
"""

from __future__ import annotations

import os
import pty
import re
import shutil
import subprocess
import sys
import threading
import time

import can
import pytest

from dyrac.cli.main import main
from dyrac.dbc import load_protocol

from .helpers import channel

DYRAC = [sys.executable, "-m", "dyrac"]
PROTOCOL = load_protocol()


@pytest.fixture(scope="module")
def faulted_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("top") / "faulted.blf"
    out = subprocess.run(DYRAC + ["sim", "--operator", "strike", "--wall", "0.3", "--duration", "2",
                                  "--fault", "flip:JOINT_STATE@0.6-0.7,every=4", "--fault",
                                  "drop:JOINT_CMD@1.0-1.2", "--log", str(log)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 1, out.stderr  # halted
    return log


def _rows(table: str) -> dict[str, list[str]]:
    last = table.strip().split("\n\n")[-1]
    return {line.split()[0]: line.split() for line in last.splitlines()[4:-1]}


@pytest.mark.slow
def test_plain_table_of_a_log(faulted_log):
    out = subprocess.run(DYRAC + ["top", "--log", str(faulted_log), "--interval", "0.25"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "\x1b[" not in out.stdout  # a pipe: plain text, no redrawing
    tables = out.stdout.strip().split("\n\n")
    assert len(tables) >= 4  # one per 0.25 s of the log's time, and the last
    last = tables[-1]
    assert last.startswith(f"dyrac top: log {faulted_log}, DBC dyrac.dbc {PROTOCOL.identity}")
    assert "actuator FAULT (SETPOINT_TIMEOUT)" in last.splitlines()[2]
    assert f"identity {PROTOCOL.identity} firmware 1" in last
    rows = _rows(out.stdout)
    assert set(rows) == {c.name for c in PROTOCOL.messages}
    assert float(rows["SYNC"][2]) == pytest.approx(1000, rel=0.02)
    assert float(rows["ACTUATOR_STATUS"][2]) == pytest.approx(100, rel=0.5)
    assert rows["JOINT_STATE"][3] == "OK" and rows["JOINT_STATE"][5] == "25"  # refused while corrupted
    # the blackout from 1.0 s: a cyclic message gone silent (refreshed every 20 ms to see it)
    short = subprocess.run(DYRAC + ["top", "--log", str(faulted_log), "--interval", "0.02"],
                           capture_output=True, text=True, timeout=120)
    assert _rows(short.stdout)["JOINT_CMD"][3] == "NO_NEW_DATA"
    assert _rows(short.stdout)["JOINT_STATE"][3] == "OK"
    assert "Cycle" in rows["SYNC"] and "ToolPos" in rows["JOINT_STATE"]
    assert re.search(r"ACTUATOR_STATUS .* State FAULT \(SETPOINT_TIMEOUT\)", last)
    assert re.search(r"NODE_CTRL .* Command (DISABLE|ENABLE|CONFIGURE)", last)  # a label, not a number
    # while the frames were corrupted, the window's status said so
    middle = [t for t in tables if re.search(r"^JOINT_STATE .* ERROR ", t, re.M)]
    assert middle, tables
    assert last.splitlines()[-1].startswith("errors: crc errors 25, counter errors 0, lost frames 25")


@pytest.mark.slow
def test_on_a_terminal_the_table_is_redrawn_in_place(faulted_log):
    pid, fd = pty.fork()
    if pid == 0:  # the child: dyrac top on a pseudo-terminal
        os.execv(sys.executable, DYRAC + ["top", "--log", str(faulted_log), "--interval", "0.5", "--speed", "2"])
    chunks = []
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        try:
            data = os.read(fd, 65536)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    text = b"".join(chunks).decode(errors="replace")
    assert os.waitstatus_to_exitcode(status) == 0, text[-500:]
    assert text.count("\x1b[H") >= 2  # redrawn, not scrolled
    assert "\x1b[31m" in text  # the corrupted JOINT_STATE's ERROR in red
    assert text.endswith("\x1b[?25h")  # the cursor given back
    assert "dyrac top: log" in text


@pytest.mark.slow
def test_a_live_bus_is_decoded_as_it_goes(capsys):
    ch = channel("top")
    sync = PROTOCOL.SYNC
    stop = threading.Event()

    def sender():
        bus = can.Bus(interface="virtual", channel=ch)
        k = 0
        try:
            while not stop.is_set():
                bus.send(can.Message(arbitration_id=sync.frame_id, is_extended_id=False, is_fd=True,
                                     bitrate_switch=True, data=sync.encode(k & 0xFF, k)))
                k += 1
                time.sleep(0.002)
        finally:
            bus.shutdown()

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    try:
        code = main(["top", "-i", "virtual", "-c", ch, "--duration", "0.8", "--interval", "0.2", "--plain"])
    finally:
        stop.set()
        th.join(5)
    assert code == 0
    out = capsys.readouterr().out
    rows = _rows(out)
    assert list(rows) == ["SYNC"] and rows["SYNC"][3] == "OK"
    assert 0 < float(rows["SYNC"][2]) <= 600  # at most one frame per 2 ms was sent
    assert out.count("dyrac top: virtual") >= 3


@pytest.mark.parametrize("args, needle", [
    (["top", "--log", "x.blf", "-i", "virtual", "-c", "x"], "not both"),
    (["top", "--log", "x.blf", "--interval", "0"], "--interval must be"),
    (["top", "--log", "x.blf", "--speed", "nan"], "--speed must be"),
    (["top", "--log", "nothere.blf"], "no such log file"),
])
def test_bad_input_is_one_line(args, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
@pytest.mark.slow
def test_bash_completion_knows_every_command_and_option():
    script = subprocess.run(DYRAC + ["completion", "bash"], capture_output=True, text=True, timeout=60)
    assert script.returncode == 0, script.stderr
    for word in ("sim", "run", "top", "monitor", "conformance", "--interval", "--require-identity"):
        assert word in script.stdout, word
    # bash takes it, and completes `dyrac to` to `top`
    probe = (script.stdout + "\nCOMP_WORDS=(dyrac to); COMP_CWORD=1; COMP_LINE='dyrac to'; COMP_POINT=8\n"
             "_shtab_dyrac; echo \"${COMPREPLY[@]}\"\n")
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.split() == ["top"], (out.stdout, out.stderr)


@pytest.mark.slow
def test_top_needs_no_rerun(faulted_log):
    code = ("import sys; from dyrac.cli.main import main; "
            f"assert main(['top', '--log', {str(faulted_log)!r}]) == 0; "
            "assert 'rerun' not in sys.modules, 'rerun was imported'")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
