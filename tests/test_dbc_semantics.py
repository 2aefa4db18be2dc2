"""A DBC judged by what it means (dbc/semantics.py), and input files read only when they are
regular files of bounded size: each edit of the shipped DBC below parses, and is refused in one
line naming the message, the signal and the figure, by the real commands."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.cli.main import main
from dyrac.dbc import DbcError, load_protocol
from dyrac.dbc.protocol import DEFAULT_DBC

#: the shipped DBC's identity hash ("#" and 8 hex digits), as the messages print it
SHIPPED_HASH = str(load_protocol().identity).split()[-1]

SHIPPED = DEFAULT_DBC.read_text(encoding="cp1252")

#: (edit: (pattern, replacement), what the refusal says)
EDITS = {
    "two messages on one id": ((r"BO_ 400 STIFF_STATE", "BO_ 384 STIFF_STATE"), "share the frame id 0x180"),
    "two messages with one E2E data id": ((r'"E2EDataID" BO_ 400 4496', '"E2EDataID" BO_ 400 4480'),
                                          "share the E2E data id 4480"),
    "a stiffness set point in rad": ((r'KSet : 40\|16@1\+ \(0.01,0\) \[0\|150\] "N.m/rad"',
                                      'KSet : 40|16@1+ (0.01,0) [0|150] "rad"'), "STIFF_CMD.KSet must be in 'N.m/rad'"),
    "a stiffness scale of 1 N m/rad": ((r"KSet : 40\|16@1\+ \(0.01,0\)", "KSet : 40|16@1+ (1,0)"),
                                       "gives 150 steps"),
    "a scaled state enumeration": ((r"SG_ State : 24\|8@1\+ \(1,0\) \[0\|4\] \"\" MASTER",
                                    'SG_ State : 24|8@1+ (2,0) [0|4] "" MASTER'), "scale 1, offset 0"),
    "a bit rate of 1": ((r'BA_ "Baudrate" 1000000;', 'BA_ "Baudrate" 1;'), "Baudrate 1 bit/s is not a CAN bit rate"),
    "a data bit rate below the nominal one": ((r'BA_ "BaudrateCANFD" 5000000;', 'BA_ "BaudrateCANFD" 500000;'),
                                              "BaudrateCANFD 500000 bit/s"),
    "a bus over its load budget": ((r'BA_ "BaudrateCANFD" 5000000;', 'BA_ "BaudrateCANFD" 2000000;'),
                                   "exceeds the budget of 50%"),
    "a set point every 50 cycles": ((r'"GenMsgCycleTime" BO_ 256 1;', '"GenMsgCycleTime" BO_ 256 50;'),
                                    "JOINT_CMD is exchanged every cycle"),
    "a heartbeat every 2 s": ((r'"GenMsgCycleTime" BO_ 1794 10;', '"GenMsgCycleTime" BO_ 1794 2000;'),
                              "ACTUATOR_STATUS is a heartbeat"),
    "a version the identity frame cannot carry": ((r'VERSION "dyrac-bench 2.0"', 'VERSION "dyrac-bench 300.1"'),
                                                  "ProtocolMajor carries at most 255, not 300"),
    "a version of 5000 digits": ((r'VERSION "dyrac-bench 2.0"', 'VERSION "dyrac-bench 1' + "0" * 5000 + '.1"'),
                                 "no MAJOR.MINOR of at most 6 digits"),
    "no version": ((r'VERSION "dyrac-bench 2.0"', 'VERSION ""'), "no MAJOR.MINOR"),
}


def _edited(tmp_path: Path, edit: tuple[str, str]) -> Path:
    text, n = re.subn(edit[0], edit[1].replace("\\", "\\\\"), SHIPPED)
    assert n >= 1, edit[0]
    p = tmp_path / "edited.dbc"
    p.write_text(text, encoding="cp1252")
    return p


def test_the_shipped_dbc_means_what_the_bench_needs():
    load_protocol()  # no refusal


@pytest.mark.parametrize("case", sorted(EDITS))
def test_each_edit_is_refused_at_load(case, tmp_path):
    edit, text = EDITS[case]
    dbc = _edited(tmp_path, edit)
    import cantools

    cantools.database.load_file(str(dbc), database_format="dbc", strict=True)  # it parses
    with pytest.raises(DbcError) as e:
        load_protocol(dbc)
    msg = str(e.value)
    assert text in msg and "\n" not in msg and msg.startswith("edited.dbc: "), msg


@pytest.mark.parametrize("case", ["two messages on one id", "a stiffness set point in rad",
                                  "a bit rate of 1", "a version the identity frame cannot carry"])
def test_the_commands_refuse_them_in_one_line(case, tmp_path, capsys):
    edit, text = EDITS[case]
    dbc = _edited(tmp_path, edit)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[bus]\ndbc = "{dbc}"\n')
    assert main(["sim", "--duration", "0.05", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1, err
    assert main(["busload", "--dbc", str(dbc)]) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1, err


def test_busload_reports_a_load_over_the_budget_instead_of_refusing(tmp_path, capsys):
    dbc = _edited(tmp_path, EDITS["a bus over its load budget"][0])
    assert main(["busload", "--dbc", str(dbc)]) == 1
    out = capsys.readouterr().out
    load = float(re.search(r"worst-case load: ([0-9.]+)%", out).group(1))
    assert 50 < load < 100, out


# -- input files: regular, bounded ---------------------------------------------------------------
def _fifo(tmp_path: Path) -> Path:
    f = tmp_path / "fifo"
    os.mkfifo(f)
    return f


@pytest.mark.parametrize("where", ["config", "protocol", "dbc"])
@pytest.mark.parametrize("what", ["/dev/zero", "fifo", "big"])
@pytest.mark.slow
def test_input_files_are_regular_and_bounded(where, what, tmp_path):
    if what == "fifo":
        path = str(_fifo(tmp_path))
    elif what == "big":
        big = tmp_path / "big.toml"
        with big.open("wb") as f:
            f.truncate(5 << 20)  # sparse: 5 MiB of nothing
        path = str(big)
    else:
        path = what
    if where == "config":
        argv = ["sim", "--duration", "0.05", "--config", path]
    elif where == "protocol":
        argv = ["experiment", "--protocol", path, "--out", str(tmp_path / "s"), "--participants", "1"]
    else:
        argv = ["busload", "--dbc", path]
    # a child process with a deadline: a FIFO that blocked would hang it, /dev/zero would fill memory
    r = subprocess.run([sys.executable, "-m", "dyrac", *argv], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and ("not a regular file" in err or "at most" in err), err


def test_an_integer_past_the_interpreters_limit_is_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[loop]\nstale_cycles = " + "9" * 5000 + "\n")
    assert main(["sim", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "not a usable TOML file" in err and len(err.strip().splitlines()) == 1, err


# -- keyed on content: a study, a sweep, a log ----------------------------------------------------
def _other_dbc(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the shipped DBC and a configuration naming it."""
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(SHIPPED, encoding="cp1252")
    cfg = tmp_path / "bench.toml"
    cfg.write_text(f'[bus]\ndbc = "{dbc}"\n')
    return dbc, cfg


def _edit_in_place(dbc: Path) -> None:
    """Same path, another wire layout (ENV_CFG every 50 ms instead of 100): another identity."""
    text = dbc.read_text(encoding="cp1252").replace('"GenMsgCycleTime" BO_ 160 100;',
                                                    '"GenMsgCycleTime" BO_ 160 50;')
    dbc.write_text(text, encoding="cp1252")


@pytest.mark.slow
def test_a_study_resumed_after_its_dbc_was_edited_is_refused(tmp_path, capsys):
    dbc, cfg = _other_dbc(tmp_path)
    argv = ["experiment", "--config", str(cfg), "--out", str(tmp_path / "s"), "--participants", "1",
            "--phases", "reference", "--trials-per-block", "2", "--quiet"]
    assert main(argv) == 0
    capsys.readouterr()
    before = (tmp_path / "s" / "trials.csv").read_bytes()
    _edit_in_place(dbc)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "another dbc_identity" in err and SHIPPED_HASH in err and len(err.strip().splitlines()) == 1, err
    assert (tmp_path / "s" / "trials.csv").read_bytes() == before


@pytest.mark.slow
def test_a_sweep_resumed_after_its_dbc_was_edited_is_refused(tmp_path, capsys):
    dbc, cfg = _other_dbc(tmp_path)
    argv = ["sweep", "--config", str(cfg), "--out", str(tmp_path / "w"), "--participants", "1",
            "--trials", "2", "--grid", "a=6", "--law", "exponential", "--jobs", "1", "--quiet"]
    assert main(argv) == 0
    capsys.readouterr()
    _edit_in_place(dbc)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "another dbc_identity" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("command", ["top", "monitor"])
@pytest.mark.slow
def test_a_log_of_another_protocol_is_named_before_it_is_decoded(command, tmp_path, capsys):
    dbc, cfg = _other_dbc(tmp_path)
    _edit_in_place(dbc)
    log = tmp_path / "other.log"
    assert main(["sim", "--config", str(cfg), "--duration", "0.3", "--log", str(log)]) == 0
    other = str(load_protocol(dbc).identity)
    capsys.readouterr()
    extra = ["--duration", "0.1"] if command == "top" else []
    if command == "monitor":
        pytest.importorskip("rerun")
        extra += ["--rrd", str(tmp_path / "m.rrd")]
    assert main([command, "--log", str(log), *extra]) == 0
    err = capsys.readouterr().err
    warned = [x for x in err.splitlines() if "announced protocol" in x]
    assert len(warned) == 2 and all(other in x and SHIPPED_HASH in x for x in warned), err
    assert main([command, "--log", str(log), "--require-identity", *extra]) == 2
    err = capsys.readouterr().err
    assert "--require-identity refuses" in err and len(err.strip().splitlines()) == 1, err
    # the same log read with its own DBC: no warning
    assert main([command, "--config", str(cfg), "--log", str(log), "--require-identity", *extra]) == 0
    assert "announced protocol" not in capsys.readouterr().err
