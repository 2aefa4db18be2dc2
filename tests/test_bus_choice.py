"""Every command that opens a bus chooses it the same way: -i/-c, --config's [bus], python-can's.

Each command runs in this process (``dyrac.cli.main.main``) with python-can's configuration
made here: its environment variables, and its configuration file under a temporary HOME
(``no_can_config_files``). ``can.Bus`` is replaced by a recorder that refuses to open: the
command ends with its one-line "cannot open" error, and the recorder holds what it was asked
to open. No adapter exists here; what is checked is what python-can would have been given.
"""

from __future__ import annotations

import itertools

import can
import pytest

from dyrac.cli.main import main
from dyrac.hal.bus import BusError, resolve_interface


class Refused(can.CanInitializationError):
    pass


@pytest.fixture
def opened(monkeypatch):
    """Every ``can.Bus`` call, recorded and refused."""
    calls: list[dict] = []

    def bus(*args, **kwargs):
        calls.append(kwargs)
        raise Refused("recorded by the test")

    monkeypatch.setattr(can, "Bus", bus)
    return calls


def _replay_log(tmp_path):
    from dyrac.hal.log import open_writer

    path = tmp_path / "in.log"
    w = open_writer(path, "can0")
    w.on_message_received(can.Message(timestamp=1.0, arbitration_id=0x80, is_extended_id=False,
                                      is_fd=True, bitrate_switch=True, data=bytes(7)))
    w.stop()
    return str(path)


_studies = itertools.count()  # a new study folder per run: a folder remembers its configuration

#: every command that opens a bus, with what it needs besides the bus
COMMANDS = {
    "run": lambda tmp: ["run", "--duration", "0.1"],
    "sim-ecu": lambda tmp: ["sim-ecu", "--duration", "0.1"],
    "monitor": lambda tmp: ["monitor", "--duration", "0.1"],
    "top": lambda tmp: ["top", "--duration", "0.1"],
    "replay": lambda tmp: ["replay", _replay_log(tmp)],
    "check": lambda tmp: ["check"],
    "conformance": lambda tmp: ["conformance", "--node", "actuator"],
    "experiment --bench": lambda tmp: ["experiment", "--bench", "--participant", "1",
                                       "--out", str(tmp / f"lab{next(_studies)}")],
}


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def _refused_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.slow
def test_each_command_takes_python_cans_environment(command, tmp_path, monkeypatch, capsys, opened,
                                                     no_can_config_files):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    code, err = _run(COMMANDS[command](tmp_path), capsys)
    assert code == 2 and "cannot open virtual channel 'from-env'" in _refused_line(err), err
    assert opened and opened[0]["interface"] == "virtual" and opened[0]["channel"] == "from-env"
    assert opened[0]["ignore_config"] is True  # python-can reads nothing more when it opens


@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_takes_python_cans_file_with_its_adapter_keywords(
        command, tmp_path, capsys, opened, no_can_config_files):
    (no_can_config_files / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = from-canrc\nreceive_own_messages = True\n"
        "bitrate = 125000\nfd = False\n")
    code, err = _run(COMMANDS[command](tmp_path), capsys)
    assert code == 2 and "cannot open virtual channel 'from-canrc'" in _refused_line(err), err
    kw = opened[0]
    assert kw["receive_own_messages"] is True  # an adapter keyword of python-can's file
    assert kw["fd"] is True and "bitrate" not in kw  # never the file's rates or mode: the DBC's


@pytest.mark.parametrize("command", COMMANDS)
def test_each_command_prefers_the_config_table_then_the_command_line(
        command, tmp_path, monkeypatch, capsys, opened, no_can_config_files):
    (no_can_config_files / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    toml = tmp_path / "bench.toml"
    toml.write_text('[bus]\ninterface = "virtual"\nchannel = "from-config"\n')
    code, err = _run(COMMANDS[command](tmp_path) + ["--config", str(toml)], capsys)
    assert code == 2 and "cannot open virtual channel 'from-config'" in _refused_line(err), err
    opened.clear()
    code, err = _run(COMMANDS[command](tmp_path) + ["--config", str(toml), "-c", "from-cli"], capsys)
    assert code == 2 and "cannot open virtual channel 'from-cli'" in _refused_line(err), err
    assert opened[0]["channel"] == "from-cli"


BROKEN = {
    "no section": "interface = socketcan\nchannel = can0\n",
    "not key = value": "[default]\ninterface socketcan\n",
    "a key twice": "[default]\ninterface = virtual\ninterface = socketcan\n",
    "not text": b"[default]\ninterface = \xff\xfe\n",
}


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("broken", BROKEN)
def test_a_broken_python_can_file_is_one_line_naming_it_and_unread_with_i_and_c(
        command, broken, tmp_path, capsys, opened, no_can_config_files):
    rc = no_can_config_files / ".canrc"
    text = BROKEN[broken]
    rc.write_bytes(text if isinstance(text, bytes) else text.encode())
    code, err = _run(COMMANDS[command](tmp_path), capsys)
    line = _refused_line(err)
    assert code == 2 and f"python-can configuration file {rc}" in line, err
    assert "Traceback" not in err and not opened
    # named on the command line, the bus needs nothing of python-can's configuration
    code, err = _run(COMMANDS[command](tmp_path) + ["-i", "virtual", "-c", "given"], capsys)
    assert code == 2 and "cannot open virtual channel 'given'" in _refused_line(err), err


def test_no_bus_anywhere_is_one_line(tmp_path, capsys, opened, no_can_config_files):
    for command in COMMANDS:
        code, err = _run(COMMANDS[command](tmp_path), capsys)
        line = _refused_line(err)
        assert code == 2 and "no CAN interface: give -i/--interface" in line, (command, err)
    assert not opened


def test_conformance_on_a_bus_or_simulated_not_both(tmp_path, capsys, no_can_config_files):
    code, err = _run(["conformance", "--node", "actuator"], capsys)
    assert code == 2 and "or test the simulated node with --sim" in err
    code, err = _run(["conformance", "--node", "actuator", "--sim", "-c", "vcan0"], capsys)
    assert code == 2 and "takes no --interface or --channel" in err


def test_python_can_is_not_read_when_both_are_given(monkeypatch, no_can_config_files):
    def boom(*a, **k):
        raise AssertionError("python-can's configuration was read")

    monkeypatch.setattr(can.util, "load_config", boom)
    choice = resolve_interface("virtual", "x")
    assert (choice.interface, choice.channel, choice.options, choice.python_can) == ("virtual", "x", {}, False)
    with pytest.raises(BusError, match="unknown interface 'nonsense'"):
        resolve_interface("nonsense", "x")


def test_a_bad_can_config_variable_and_an_unknown_configured_interface(monkeypatch, no_can_config_files):
    monkeypatch.setenv("CAN_CONFIG", "{not json")
    with pytest.raises(BusError, match="CAN_CONFIG is not JSON"):
        resolve_interface(None, None)
    monkeypatch.delenv("CAN_CONFIG")
    (no_can_config_files / ".canrc").write_text("[default]\ninterface = nonsense\nchannel = 0\n")
    with pytest.raises(BusError, match="python-can configuration: unknown interface 'nonsense'"):
        resolve_interface(None, None)
