"""One door for every file the tool writes: every command's output options, from the parsers,
run against a tree of existing files; nothing that should not change does.

The walk over the parsers is what keeps this honest: an option that names a file or a folder
is either an input (read only) or a writer listed in :data:`WRITERS` with a command line that
reaches its writer; a new option in neither table fails the first test. Each writer is then
pointed at a stranger's file, the run's own configuration, a shipped file, a folder where a file
is meant (or a file where a folder is), a rotated part's name, and must refuse in one line
(exit 2) with every file of the tree and every shipped file byte for byte as before.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from dyrac.cli.main import build_parser, main
from dyrac.cli.outputs import shipped_inputs

ROOT = Path(__file__).resolve().parents[1]

#: (command, option) -> (what it writes: "file" or "folder", the rest of a command line that
#: reaches the writer quickly if the door let it through)
WRITERS: dict[tuple[str, str], tuple[str, list[str]]] = {
    ("sim", "--trace"): ("file", ["--duration", "0.05"]),
    ("sim", "--log"): ("file", ["--duration", "0.05"]),
    ("sim", "--rrd"): ("file", ["--duration", "0.05"]),
    ("run", "--trace"): ("file", ["-i", "virtual", "-c", "door", "--clock", "lockstep", "--duration", "0.05"]),
    ("run", "--log"): ("file", ["-i", "virtual", "-c", "door", "--clock", "lockstep", "--duration", "0.05"]),
    ("run", "--rrd"): ("file", ["-i", "virtual", "-c", "door", "--clock", "lockstep", "--duration", "0.05"]),
    ("conformance", "--junit"): ("file", ["--node", "actuator", "--sim"]),
    ("monitor", "--rrd"): ("file", ["--log", "{log}"]),
    ("sysid", "--out"): ("folder", ["--mode", "H", "--sweep-time", "1", "--tail", "0.5"]),
    ("experiment", "--out"): ("folder", ["--participants", "1", "--phases", "reference",
                                         "--trials-per-block", "2", "--quiet"]),
    ("experiment", "--rrd"): ("folder", ["--participants", "1", "--phases", "reference",
                                         "--trials-per-block", "2", "--quiet"]),
    ("sweep", "--out"): ("folder", ["--participants", "1", "--trials", "2", "--grid", "a=6",
                                    "--law", "exponential", "--quiet"]),
    ("analyze", "--out"): ("folder", ["{study}"]),
    ("fit", "--out"): ("file", ["--participants", "2", "--trials", "2", "--iterations", "0",
                                "--jobs", "1"]),
}
#: options naming a file or folder the command only reads
INPUTS = {"--config", "--protocol", "--dbc", "--start", "dir", "log"}
INPUTS_OF = {("monitor", "--log"), ("top", "--log"), ("replay", "file"), ("analyze", "dir")}


def _parsers() -> dict[str, argparse.ArgumentParser]:
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _names_a_path(a: argparse.Action) -> bool:
    import re

    words = set(re.split(r"[^A-Z0-9]+", f"{a.metavar or ''} {a.dest}".upper()))
    return bool(words & {"FILE", "DIR", "PATH", "CSV", "RRD", "XML", "OUT", "TRACE", "LOG", "JUNIT"})


def test_every_option_naming_a_path_is_a_known_input_or_writer():
    unknown = []
    writers = set()
    for command, parser in _parsers().items():
        for a in parser._actions:
            if a.nargs == 0 or not _names_a_path(a) or a.dest in ("log_max_size", "log_max_duration"):
                continue
            name = a.option_strings[-1] if a.option_strings else a.dest
            if (command, name) in WRITERS:
                writers.add((command, name))
            elif (command, name) in INPUTS_OF or (name in INPUTS and (command, name) not in WRITERS):
                continue
            else:
                unknown.append(f"{command} {name}")
    assert not unknown, f"options naming a path that are neither an input nor a known writer: {unknown}"
    assert writers == set(WRITERS), set(WRITERS) - writers


def _digest(paths: list[Path]) -> dict[str, str]:
    out = {}
    for root in paths:
        items = [root] if root.is_file() else sorted(q for q in root.rglob("*"))
        for q in items:
            key = str(q)
            if q.is_file():
                out[key] = hashlib.sha256(q.read_bytes()).hexdigest()
            elif q.is_dir():
                out[key] = "dir"
    return out


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A tree of files that are nobody's output: each writer must leave every one as it was."""
    t = tmp_path_factory.mktemp("door")
    (t / "precious.txt").write_text("a stranger's notes: do not touch\n")
    (t / "conf.toml").write_text("# my settings\n[loop]\n")
    (t / "box").mkdir()
    (t / "box" / "keep.txt").write_text("mine\n")
    (t / "study").mkdir()
    (t / "study" / "trials.csv").write_text("participant,phase\n")
    (t / "frames_000.log").write_text("my own candump notes, not a log\n")
    (t / "frames_001.log").write_text("(0.0) can0 123#00\n")
    log = t / "in.log"
    log.write_text("(1.000000) dyrac 100##500\n")
    return t


def _run(command: str, argv: list[str], capsys) -> tuple[int, str]:
    code = main([command, *argv])
    err = capsys.readouterr().err
    return code, err


def _targets(tree: Path, shape: str) -> list[tuple[str, list[str], str]]:
    """(target, extra options, what must appear in the refusal)."""
    shipped = str(dict((w, p) for w, p in shipped_inputs())["shipped configuration"])
    if shape == "file":
        return [(str(tree / "precious.txt"), [], "--force"),
                (str(tree / "conf.toml"), ["--config", str(tree / "conf.toml")], "configuration"),
                (shipped, [], "shipped"),
                (str(tree / "box"), [], "folder")]
    return [(str(tree / "box"), [], "--force"),
            (str(tree / "precious.txt"), [], "not a folder"),
            (str(tree / "study"), [], "")]  # a study folder: not an output of the others' kinds


@pytest.mark.parametrize("command,option", sorted(WRITERS))
def test_each_writer_refuses_what_is_not_its_own(command, option, tree, capsys, monkeypatch):
    monkeypatch.chdir(tree)
    shape, rest = WRITERS[(command, option)]
    rest = [r.format(log=tree / "in.log", study=tree / "study") for r in rest]
    watched = [tree, *[p for _, p in shipped_inputs()]]
    before = _digest(watched)
    for target, extra, why in _targets(tree, shape):
        if command == "experiment" and option == "--out" and target.endswith("study"):
            continue  # resuming a study folder is what --out of experiment does
        if command == "analyze" and target.endswith("study"):
            continue  # analyze writes DIR/analysis inside the study: not this case
        if extra and command in ("analyze", "fit"):
            continue  # no --config
        argv = [*rest, *extra, option, target]
        code, err = _run(command, argv, capsys)
        assert code == 2, (argv, code, err)
        assert len(err.strip().splitlines()) == 1, err
        assert why in err, (argv, err)
    assert _digest(watched) == before


def test_rotated_parts_are_judged_like_the_log(tree, capsys, monkeypatch):
    monkeypatch.chdir(tree)
    before = _digest([tree])
    # an existing part that is not a frame log
    code, err = _run("sim", ["--duration", "0.05", "--log", "frames.log", "--log-max-size", "1M"], capsys)
    assert code == 2 and "frames_000.log" in err and "--force" in err, err
    # the run's own configuration named like a part
    (tree / "c_000.log").write_text("[loop]\n")
    try:
        code, err = _run("sim", ["--duration", "0.05", "--config", "c_000.log", "--log", "c.log",
                                 "--log-max-size", "1M"], capsys)
        assert code == 2 and "configuration" in err, err
    finally:
        (tree / "c_000.log").unlink()
    assert _digest([tree]) == before


def test_a_condition_name_cannot_leave_the_study_folder(tmp_path, capsys):
    proto = tmp_path / "p.toml"
    proto.write_text('[conditions]\n"../../escape" = ["precision", "H"]\n')
    code, err = _run("experiment", ["--protocol", str(proto), "--out", str(tmp_path / "s"),
                                    "--participants", "1", "--quiet"], capsys)
    assert code == 2 and "not a condition name" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.toml"]


@pytest.mark.parametrize("option,name", [("--trace", "t.csv"), ("--log", "f.log")])
@pytest.mark.slow
def test_a_second_writer_is_refused(option, name, tmp_path):
    """Two runs on one trace or frame log: the second is refused at once; the first's rows
    stay whole and its own."""
    path = tmp_path / name
    first = subprocess.Popen([sys.executable, "-m", "dyrac", "sim", "--duration", "60",
                              option, str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        deadline = time.monotonic() + 120
        while not (path.exists() and path.stat().st_size > 4096):
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.05)
        second = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "0.1",
                                 option, str(path)], capture_output=True, text=True, timeout=300)
        assert second.returncode == 2, second.stderr
        assert "another run is writing" in second.stderr and len(second.stderr.splitlines()) == 1
    finally:
        first.send_signal(signal.SIGTERM)
        out, err = first.communicate(timeout=300)
    assert first.returncode == 143, err
    lines = path.read_text().splitlines()
    if option == "--trace":
        width = len(lines[0].split(","))
        assert all(len(x.split(",")) == width for x in lines)
        cycles = [int(x.split(",")[1]) for x in lines[1:]]
        assert cycles == list(range(len(cycles)))  # one writer's rows, in order, none interleaved
    else:
        stamps = [float(x.split(")")[0].lstrip("(")) for x in lines]
        assert stamps == sorted(stamps) and len(stamps) > 100  # one writer's frames, in order


@pytest.mark.slow
def test_sighup_halts_like_sigterm(tmp_path):
    """SIGHUP (the terminal went away): the halt path, the summary, whole files, status 129."""
    trace, log = tmp_path / "t.csv", tmp_path / "f.log.gz"
    p = subprocess.Popen([sys.executable, "-m", "dyrac", "sim", "--duration", "60", "--json",
                          "--trace", str(trace), "--log", str(log)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (trace.exists() and trace.stat().st_size > 4096):
        assert p.poll() is None and time.monotonic() < deadline, p.communicate()
        time.sleep(0.05)
    p.send_signal(signal.SIGHUP)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 129, err
    import gzip
    import json

    summary = json.loads(out)
    assert summary["stop_reason"] == "interrupted (SIGHUP)"
    assert all(s.startswith(("actuator DISABLED", "handle DISABLED"))
               for s in summary["node_states"].values()), summary["node_states"]
    assert "interrupted (SIGHUP)" in err and len(err.strip().splitlines()) == 1
    with gzip.open(log, "rt") as f:
        frames = f.read().splitlines()
    assert len(frames) > 100 and all(x.startswith("(") and x.count(" ") >= 2 for x in frames)
    rows = trace.read_text().splitlines()
    assert len({len(r.split(",")) for r in rows}) == 1 and len(rows) > 100


def _small_disk() -> Path | None:
    """A 64 KiB tmpfs (needs the right to mount; None otherwise)."""
    target = Path(f"/tmp/dyrac-full-{os.getpid()}-{threading.get_ident()}")
    target.mkdir(exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(target)],
                       capture_output=True)
    if r.returncode != 0:
        target.rmdir()
        return None
    return target


def _full_disk_cases():
    """A full disk (tmpfs) where one can be mounted, and a file size limit (RLIMIT_FSIZE:
    EFBIG, no privileges) everywhere."""
    return ["tmpfs", "rlimit"]


@pytest.mark.parametrize("how", _full_disk_cases())
@pytest.mark.slow
def test_a_full_disk_halts_the_run_with_its_own_status(how, tmp_path):
    import json
    import resource

    disk = None
    preexec = None
    if how == "tmpfs":
        disk = _small_disk()
        if disk is None:
            pytest.skip("cannot mount a tmpfs here (the rlimit case covers a failed write)")
        folder = disk
    else:
        folder = tmp_path

        def preexec():  # every file of the child at most 96 KiB: the trace's second batch fails
            resource.setrlimit(resource.RLIMIT_FSIZE, (96 * 1024, 96 * 1024))
    trace = folder / "t.csv"
    try:
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "30", "--json",
                            "--trace", str(trace)], capture_output=True, text=True, timeout=600,
                           preexec_fn=preexec)
        wall = time.monotonic() - t0
        assert r.returncode == 3, r.stderr
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and "writing the trace failed" in err[0] and "whole" in err[0], r.stderr
        summary = json.loads(r.stdout)
        assert summary["stop_reason"].startswith("writing the trace failed")
        assert summary["write_error"] and summary["cycles"] < 30000 / 4, summary["cycles"]
        assert all(s.startswith(("actuator DISABLED", "handle DISABLED"))
                   for s in summary["node_states"].values())
        data = trace.read_bytes()
        assert data.endswith(b"\n")
        rows = data.decode().splitlines()
        assert len({len(x.split(",")) for x in rows}) == 1
        assert wall < 600
    finally:
        if disk is not None:
            subprocess.run(["umount", str(disk)], check=False)
            disk.rmdir()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["f.log", "f.asc", "f.blf", "r.log"])
def test_a_frame_log_that_cannot_be_written_halts_the_run(name, tmp_path):
    """A frame log's failed write (here a file size limit: EFBIG) halts the run as a trace's
    does: its halt path, the summary, exit status 3, one line; a text log ends at a whole line."""
    import json
    import resource

    import can

    def preexec():  # every file of the child at most 96 KiB
        resource.setrlimit(resource.RLIMIT_FSIZE, (96 * 1024, 96 * 1024))

    rotate = ["--log-max-size", "200k"] if name.startswith("r.") else []
    r = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "30", "--json",
                        "--log", str(tmp_path / name), *rotate],
                       capture_output=True, text=True, timeout=600, preexec_fn=preexec)
    assert r.returncode == 3, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "writing the frame log failed" in err[0], r.stderr
    summary = json.loads(r.stdout)
    assert summary["stop_reason"].startswith("writing the frame log failed")
    assert summary["cycles"] < 30000 / 4, summary["cycles"]
    assert all(s.startswith(("actuator DISABLED", "handle DISABLED"))
               for s in summary["node_states"].values()), summary["node_states"]
    written = tmp_path / ("r_000.log" if rotate else name)
    if written.suffix in (".log", ".asc"):
        data = written.read_bytes()
        lines = data.count(b"\n")
        assert data.endswith(b"\n") and f"({lines} lines)" in err[0]
        frames = list(can.LogReader(str(written)))
        assert len(frames) > 100


def test_a_recorder_whose_writes_fail_says_so_and_drops_the_rest(tmp_path, monkeypatch):
    """The notifier thread's writes too: the first failure is kept, later frames are dropped,
    and closing raises it as a WriteError naming the file."""
    import errno
    import time

    import can

    from dyrac.hal import log as log_mod
    from dyrac.hal.bus import BusConfig
    from dyrac.hal.files import WriteError

    calls = []

    def full(self, msg):
        calls.append(msg)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(log_mod.CandumpWriter, "on_message_received", full)
    path = tmp_path / "x.log"
    rec = log_mod.FrameRecorder(path, BusConfig(interface="virtual", channel="door"), threaded=True)
    sender = can.Bus(interface="virtual", channel="door")
    try:
        assert rec.failed() is None
        for i in range(5):
            sender.send(can.Message(arbitration_id=i, data=b"\x01", is_extended_id=False))
        deadline = time.monotonic() + 60
        while rec.failed() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rec.failed() == "writing the frame log failed (No space left on device)"
        rec.settle(quiet=0.05)
        assert len(calls) == 1 and rec.frames == 0
    finally:
        sender.shutdown()
        with pytest.raises(WriteError, match=r"x\.log: writing the frame log failed \(No space left"):
            rec.close()


@pytest.mark.slow
def test_a_rerun_recording_that_cannot_be_written_is_exit_3_with_the_summary(tmp_path):
    """The SDK's file writer stops on a full disk (a 64 KiB tmpfs) and says so at the flush: the
    run's summary, then one line of the tool's naming the file, exit status 3 (not 70)."""
    import json

    disk = _small_disk()
    if disk is None:
        pytest.skip("cannot mount a tmpfs here")
    try:
        r = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "5", "--json",
                            "--rrd", str(disk / "run.rrd")], capture_output=True, text=True, timeout=600)
        assert r.returncode == 3, r.stderr
        ours = [x for x in r.stderr.splitlines() if x.startswith("dyrac sim:")]
        assert len(ours) == 1 and "run.rrd: writing the Rerun recording failed" in ours[0], r.stderr
        summary = json.loads(r.stdout)
        assert "writing the Rerun recording failed" in summary["write_error"]
        assert all(s.startswith(("actuator DISABLED", "handle DISABLED"))
                   for s in summary["node_states"].values())
    finally:
        subprocess.run(["umount", str(disk)], check=False)
        disk.rmdir()
