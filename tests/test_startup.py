"""Start-up: each command loads what it uses, and a signal at any point of start-up ends it cleanly.

How long start-up takes is a benchmark's figure (benchmarks/bench_startup.py); here
the behaviour: which modules a command imports, and what a SIGINT or SIGTERM at
each import of the start-up does. The signal is sent by the process to itself at
the moment an import begins (an import hook in the child), so every point of the
start-up is hit on purpose, whatever the machine's load.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.cli.main import COMMANDS, build_parser

HEAVY = ("numpy", "scipy", "can", "cantools", "asammdf", "pandas", "pyarrow", "matplotlib",
         "rerun", "numba", "distributed")
MF4_CHAIN = ("asammdf", "pandas", "pyarrow", "canmatrix")

# runs main(argv) and writes which of HEAVY were imported (and the exit status) to a file
_LOADED = """
import json, sys
out, argv = sys.argv[1], sys.argv[2:]
from dyrac.cli.main import main
try:
    status = main(argv)
except SystemExit as exc:
    status = exc.code
heavy = {heavy!r}
json.dump({{"status": status, "loaded": sorted(m for m in heavy if m in sys.modules)}}, open(out, "w"))
"""


def _loaded(tmp_path: Path, *argv: str, modules: tuple[str, ...] = HEAVY) -> tuple[int, list[str]]:
    out = tmp_path / "loaded.json"
    proc = subprocess.run([sys.executable, "-c", _LOADED.format(heavy=modules), str(out), *argv],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.exists(), proc.stderr
    got = json.loads(out.read_text())
    return got["status"], got["loaded"]


def test_help_and_version_load_no_subcommand(tmp_path):
    status, loaded = _loaded(tmp_path, "--help")
    assert status == 0 and loaded == []
    status, loaded = _loaded(tmp_path, "--version")
    # the shipped DBC's identity is read from its record (dbc/dyrac.identity), not parsed
    assert status == 0 and loaded == []


@pytest.mark.slow
def test_a_subcommand_loads_its_own_module_only(tmp_path):
    status, loaded = _loaded(tmp_path, "busload", modules=tuple(
        f"dyrac.cli.{module}" for _, module, _ in COMMANDS))
    assert status == 0 and loaded == ["dyrac.cli.busload"]


@pytest.mark.slow
def test_the_loop_alone_loads_no_simulated_node(tmp_path):
    """`dyrac run` drives nodes elsewhere: the simulation's physics (scipy) is not imported."""
    _, loaded = _loaded(tmp_path, "run", "--interface", "virtual", "--channel", "alone", "--clock",
                        "realtime", "--duration", "0.01", modules=("scipy", "dyrac.sim_ecu.model"))
    assert loaded == []


@pytest.mark.slow
def test_sim_does_not_load_the_mf4_chain(tmp_path):
    status, loaded = _loaded(tmp_path, "sim", "--duration", "0.1", "--log", str(tmp_path / "r.blf"))
    assert status == 0
    assert not set(loaded) & set(MF4_CHAIN + ("matplotlib", "rerun", "distributed"))


@pytest.mark.slow
def test_an_mf4_log_loads_it_when_written_and_read(tmp_path):
    pytest.importorskip("asammdf")
    log = tmp_path / "r.mf4"
    status, loaded = _loaded(tmp_path, "sim", "--duration", "0.05", "--log", str(log),
                             modules=MF4_CHAIN)
    assert status == 0 and "asammdf" in loaded
    status, loaded = _loaded(tmp_path, "monitor", "--log", str(log), "--json",
                             modules=MF4_CHAIN)
    assert status == 0 and "asammdf" in loaded


@pytest.mark.slow
def test_mf4_in_process_after_import_dyrac(tmp_path):
    """python-can's own Logger and LogReader keep their .mf4 support once dyrac deferred it."""
    pytest.importorskip("asammdf")
    code = ("import sys, dyrac, can\n"
            "assert 'asammdf' not in sys.modules\n"
            "p = sys.argv[1]\n"
            "w = can.Logger(p)\n"
            "w.on_message_received(can.Message(arbitration_id=0x123, data=b'\\x01\\x02', is_fd=True))\n"
            "w.stop()\n"
            "got = list(can.LogReader(p))\n"
            "assert 'asammdf' in sys.modules\n"
            "print(len(got), hex(got[0].arbitration_id), bytes(got[0].data).hex())\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "x.mf4")], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "0x123", "0102"]


def test_the_command_table_matches_the_subcommands():
    """Each COMMANDS line is its module's own ``help``, and every subcommand module is listed."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert helps == {name: line for name, _, line in COMMANDS}
    cli = Path(__file__).resolve().parents[1] / "dyrac" / "cli"
    with_parser = {p.stem for p in cli.glob("*.py") if "def add_subparser" in p.read_text()}
    assert with_parser == {module for _, module, _ in COMMANDS}


# -- signals during start-up --------------------------------------------------------------
# the child: main(argv), with an import hook that either records the imports of the start-up
# (point "-") or sends SIGNUM to the process itself when the import of POINT begins
_TRIP = """
import os, signal, sys
point, signum, record, argv = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4:]
seen = []
class Trip:
    def find_spec(self, name, path=None, target=None):
        seen.append(name)
        if name == point:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), signum)
        return None
from dyrac.cli.main import main
sys.meta_path.insert(0, Trip())
try:
    status = main(argv)
finally:
    if point == "-":
        open(record, "w").write("\\n".join(seen))
sys.exit(status)
"""


def _child(point: str, signum: int, record: Path, *argv: str) -> subprocess.CompletedProcess:
    def defaults() -> None:  # a background shell starts its jobs with SIGINT ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    return subprocess.run([sys.executable, "-c", _TRIP, point, str(signum), str(record), *argv],
                          capture_output=True, text=True, timeout=120, preexec_fn=defaults,
                          cwd=record.parent)


STARTUPS = {"sim": ("sim", "--duration", "0.1"), "version": ("--version",),
            "sim-ecu": ("sim-ecu", "--interface", "virtual", "--channel", "startup", "--duration", "0.1")}
POINTS = 8  #: import points per command, spread over its start-up


@pytest.fixture(scope="module")
def startup_imports(tmp_path_factory) -> dict[str, list[str]]:
    """Per command, the modules its start-up imports, in order (recorded once)."""
    got = {}
    for name, argv in STARTUPS.items():
        record = tmp_path_factory.mktemp("startup") / "imports.txt"
        out = _child("-", 0, record, *argv)
        assert out.returncode == 0, out.stderr
        got[name] = [m for m in record.read_text().split("\n") if m]
    return got


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("command", list(STARTUPS))
@pytest.mark.slow
def test_a_signal_at_any_point_of_start_up_is_one_line_and_the_status(tmp_path, startup_imports,
                                                                      command, sig):
    imports = startup_imports[command]
    assert len(imports) > POINTS
    points = [imports[round(i * (len(imports) - 1) / (POINTS - 1))] for i in range(POINTS)]
    for point in points:
        out = _child(point, sig, tmp_path / "unused", *STARTUPS[command])
        what = f"{command}, {signal.Signals(sig).name} at the import of {point}"
        assert out.returncode == 128 + sig, f"{what}: exit {out.returncode}\n{out.stderr}"
        lines = out.stderr.splitlines()
        name = signal.Signals(sig).name
        assert len(lines) == 1 and re.fullmatch(rf"dyrac( [a-z-]+)?: interrupted \({name}\)", lines[0]), \
            f"{what}:\n{out.stderr}"



@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_whose_interrupt_is_swallowed_on_its_way_still_ends_the_command(monkeypatch, capsys, sig):
    """Code between the signal and main (C code that clears a failed import's error, as
    xml.etree's accelerator does for pyexpat) may swallow the KeyboardInterrupt: the stop flag
    it set still ends the command with the signal's status and its one line."""
    import argparse
    import os

    from dyrac.cli import main as cli

    def swallowing(args: argparse.Namespace) -> int:
        try:
            os.kill(os.getpid(), sig)
            for _ in range(1000):  # the handler runs at the next bytecode boundary
                pass
        except KeyboardInterrupt:
            pass
        return 0

    parser = argparse.ArgumentParser(prog="dyrac")
    parser.set_defaults(run=swallowing, command="sim")
    monkeypatch.setitem(cli._parsers, "", parser)
    assert cli.main([]) == 128 + sig
    assert capsys.readouterr().err.splitlines() == [f"dyrac sim: interrupted ({signal.Signals(sig).name})"]
