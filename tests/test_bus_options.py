"""Bus selection as python-can's tools have it, and the keyword arguments each adapter gets.

No adapter exists here: the keyword arguments are checked as :func:`adapter_kwargs`
hands them to ``can.Bus``, and the bit timing with python-can's own classes. The
SocketCAN FD-mode check reads a sysfs folder; a fake one stands in for the kernel's
here (the vcan tier checks a real classic vcan).
"""

from __future__ import annotations

import subprocess
import sys

import can
import pytest

from dyrac.dbc import load_protocol
from dyrac.hal.bus import BusConfig, BusError, adapter_kwargs, check_socketcan_channel, fd_timing
from dyrac.harness.bus_options import BusOptions, load_bus_config
from dyrac.harness.config import ConfigError
from dyrac.harness.parts import bus_config

PROTOCOL = load_protocol()


def dbc_bus(interface: str, channel: str = "0", **over) -> BusConfig:
    cfg = load_bus_config(None, BusOptions(interface=interface, channel=channel, **over))
    return bus_config(cfg, PROTOCOL)


# -- precedence ---------------------------------------------------------------------------
def test_command_line_beats_config_file_beats_python_can(tmp_path, monkeypatch, no_can_config_files):
    (no_can_config_files / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    # python-can's configuration alone: its environment beats its file, as python-can has it
    cfg = load_bus_config(None, BusOptions())
    assert (cfg["bus"]["interface"], cfg["bus"]["channel"]) == ("virtual", "from-env")
    # the [bus] table of --config beats python-can's configuration, key by key
    toml = tmp_path / "bench.toml"
    toml.write_text('[bus]\nchannel = "from-file"\n')
    cfg = load_bus_config(toml, BusOptions())
    assert (cfg["bus"]["interface"], cfg["bus"]["channel"]) == ("virtual", "from-file")
    # the command line beats both
    toml.write_text('[bus]\ninterface = "kvaser"\nchannel = "from-file"\n')
    cfg = load_bus_config(toml, BusOptions())
    assert (cfg["bus"]["interface"], cfg["bus"]["channel"]) == ("kvaser", "from-file")
    cfg = load_bus_config(toml, BusOptions(interface="socketcan", channel="can3"))
    assert (cfg["bus"]["interface"], cfg["bus"]["channel"]) == ("socketcan", "can3")
    cfg = load_bus_config(toml, BusOptions(channel="can4"))
    assert (cfg["bus"]["interface"], cfg["bus"]["channel"]) == ("kvaser", "can4")


def test_shipped_inproc_default_never_chooses_a_bus(no_can_config_files):
    with pytest.raises(BusError, match="no CAN interface: give -i/--interface"):
        load_bus_config(None, BusOptions())
    with pytest.raises(BusError, match="needs a channel"):
        load_bus_config(None, BusOptions(interface="pcan"))


def test_bit_rates_come_from_the_dbc_unless_the_command_line_says(no_can_config_files, monkeypatch):
    monkeypatch.setenv("CAN_BITRATE", "500000")  # python-can's rate does not move the bench's bus
    bc = dbc_bus("kvaser")
    assert (bc.bitrate, bc.data_bitrate) == (PROTOCOL.timing.bitrate, PROTOCOL.timing.data_bitrate)
    bc = dbc_bus("kvaser", bitrate=500_000, data_bitrate=2_000_000)
    assert (bc.bitrate, bc.data_bitrate) == (500_000, 2_000_000)


def test_bus_kwargs_beat_the_options_table(tmp_path):
    toml = tmp_path / "b.toml"
    toml.write_text('[bus.options]\napp_name = "Table"\nserial = 1\n')
    cfg = load_bus_config(toml, BusOptions(interface="vector", channel="0", kwargs={"app_name": "Cli"}))
    assert cfg["bus"]["options"] == {"app_name": "Cli", "serial": 1}


def test_classic_bus_with_an_fd_dbc_is_refused():
    with pytest.raises(ConfigError, match="frames are CAN FD .*JOINT_STATE: 20 bytes"):
        dbc_bus("pcan", fd=False)


# -- what each adapter gets ------------------------------------------------------------------
def test_socketcan_and_virtual_get_only_fd():
    assert adapter_kwargs(dbc_bus("socketcan")) == {"fd": True}
    assert adapter_kwargs(dbc_bus("virtual")) == {"fd": True}


@pytest.mark.parametrize("interface", ["pcan", "kvaser", "vector"])
def test_timing_adapters_get_a_bit_timing_fd_from_the_dbc(interface):
    kw = adapter_kwargs(dbc_bus(interface))
    assert set(kw) == {"fd", "timing"} and kw["fd"] is True
    t = kw["timing"]
    assert isinstance(t, can.BitTimingFd)
    assert (t.f_clock, t.nom_bitrate, t.data_bitrate) == (80_000_000, 1_000_000, 5_000_000)
    assert t.nom_sample_point == pytest.approx(80.0)
    assert 75.0 <= t.data_sample_point <= 85.0
    # what the drivers take from it (python-can 4.6: pcan dumps the fields into its init string)
    assert dict(t) == {"f_clock": 80_000_000, "nom_brp": 1, "nom_tseg1": 63, "nom_tseg2": 16,
                       "nom_sjw": 16, "data_brp": 1, "data_tseg1": 12, "data_tseg2": 3, "data_sjw": 3}


def test_clock_and_sample_point_are_configurable(tmp_path):
    toml = tmp_path / "b.toml"
    toml.write_text("[bus]\nsample_point = 87.5\ndata_sample_point = 75.0\n")
    cfg = load_bus_config(toml, BusOptions(interface="pcan", channel="PCAN_USBBUS1",
                                           kwargs={"f_clock": 40_000_000}))
    t = adapter_kwargs(bus_config(cfg, PROTOCOL))["timing"]
    assert (t.f_clock, t.nom_sample_point, t.data_sample_point) == (40_000_000, 87.5, 75.0)
    assert (t.nom_bitrate, t.data_bitrate) == (1_000_000, 5_000_000)
    with pytest.raises(BusError, match="f_clock 16000000 Hz is not one the driver accepts"):
        adapter_kwargs(dbc_bus("kvaser", kwargs={"f_clock": 16_000_000}))


def test_explicit_segments_win_but_must_give_the_dbc_rates():
    seg = {"f_clock": 80_000_000, "nom_brp": 1, "nom_tseg1": 59, "nom_tseg2": 20, "nom_sjw": 20,
           "data_brp": 1, "data_tseg1": 11, "data_tseg2": 4, "data_sjw": 4}
    t = adapter_kwargs(dbc_bus("pcan", kwargs=seg))["timing"]
    assert dict(t) == seg
    wrong = dict(seg, data_brp=2)  # 2.5 Mbit/s
    with pytest.raises(BusError, match="data bit rate of 2500000 bit/s, the bus runs at 5000000"):
        adapter_kwargs(dbc_bus("pcan", kwargs=wrong))
    with pytest.raises(BusError, match="missing: data_sjw"):
        adapter_kwargs(dbc_bus("pcan", kwargs={k: v for k, v in seg.items() if k != "data_sjw"}))


def test_ixxat_gets_rates_it_has_presets_for():
    assert adapter_kwargs(dbc_bus("ixxat")) == {"fd": True, "bitrate": 1_000_000,
                                                 "data_bitrate": 5_000_000}
    with pytest.raises(BusError, match="no preset for a data bitrate of 3000000"):
        adapter_kwargs(dbc_bus("ixxat", data_bitrate=3_000_000))
    kw = adapter_kwargs(dbc_bus("ixxat", data_bitrate=3_000_000,
                                kwargs={"tseg1_dbr": 20, "tseg2_dbr": 6, "sjw_dbr": 6}))
    assert kw["data_bitrate"] == 3_000_000 and kw["tseg1_dbr"] == 20


def test_classic_only_interface_is_refused_for_this_dbc_in_one_line():
    with pytest.raises(BusError) as err:
        adapter_kwargs(dbc_bus("gs_usb"))
    text = str(err.value)
    assert "\n" not in text and "gs_usb cannot do CAN FD" in text and "5 Mbit/s data" in text


def test_classic_bus_passes_the_bitrate():
    bc = BusConfig(interface="gs_usb", channel="0", fd=False, bitrate=500_000)
    assert adapter_kwargs(bc) == {"fd": False, "bitrate": 500_000}


def test_no_timing_solution_is_one_line():
    bc = BusConfig(interface="pcan", channel="x", bitrate=1_000_000, data_bitrate=7_000_000)
    with pytest.raises(BusError, match="no bit timing for 1000000 / 7000000"):
        fd_timing(bc)


@pytest.mark.slow
def test_refusal_comes_before_the_run_through_the_cli():
    out = subprocess.run([sys.executable, "-m", "dyrac", "run", "-i", "gs_usb", "-c", "0",
                          "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "gs_usb cannot do CAN FD" in out.stderr, out.stderr


# -- SocketCAN in CAN FD mode ----------------------------------------------------------------
def _fake_sysfs(tmp_path, name, mtu, virtual):
    """A stand-in for /sys/class/net (the kernel here has no CAN): a device folder with its mtu."""
    real = tmp_path / ("devices/virtual/net" if virtual else "devices/platform/usb/net") / name
    real.mkdir(parents=True)
    (real / "mtu").write_text(f"{mtu}\n")
    net = tmp_path / "class_net"
    net.mkdir(exist_ok=True)
    (net / name).symlink_to(real)
    return net


def test_classic_vcan_is_reported_with_its_fix(tmp_path):
    net = _fake_sysfs(tmp_path, "vcan3", 16, virtual=True)
    with pytest.raises(BusError, match=r"vcan3 is in classic CAN mode \(MTU 16\).*`sudo ip link set vcan3 mtu 72`"):
        check_socketcan_channel(dbc_bus("socketcan", channel="vcan3"), sysfs=net)


def test_classic_adapter_is_reported_with_the_dbc_rates(tmp_path):
    net = _fake_sysfs(tmp_path, "can0", 16, virtual=False)
    with pytest.raises(BusError, match="ip link set can0 type can bitrate 1000000 dbitrate 5000000 fd on"):
        check_socketcan_channel(dbc_bus("socketcan", channel="can0"), sysfs=net)


def test_fd_channel_and_missing_channel_pass(tmp_path):
    net = _fake_sysfs(tmp_path, "vcan4", 72, virtual=True)
    check_socketcan_channel(dbc_bus("socketcan", channel="vcan4"), sysfs=net)
    check_socketcan_channel(dbc_bus("socketcan", channel="nothere"), sysfs=net)


@pytest.mark.parametrize("args,needle", [
    (["run", "-i", "virtual", "-c", "x", "-b", "0"], "--bitrate must be an arbitration bit rate in bit/s, from 10000 to 1e+06"),
    (["run", "-i", "virtual", "-c", "x", "-b", "2000000"], "--bitrate must be an arbitration bit rate"),
    (["run", "-i", "virtual", "-c", "x", "--data-bitrate", "nan"], "--data-bitrate must be a CAN FD data bit rate"),
    (["run", "-i", "virtual", "-c", "x", "--bus-kwargs", "=3"], "--bus-kwargs takes KEY=VALUE"),
    (["run", "-i", "pcan", "-c", "x", "--bus-kwargs", "f_clock=12345"], "f_clock 12345 Hz is not one"),
    (["run", "-i", "pcan", "-c", "x", "--no-fd"], "drop --no-fd"),
    (["sim", "--log", "x.blf", "--log-max-size", "-5"], "must be a size >= 0"),
    (["sim", "--log", "x.blf", "--log-max-duration", "nan"], "--log-max-duration must be seconds of bench time"),
    (["sim", "--log", "x.blf", "--log-max-size", "1K"], "--log-max-size must be bytes per file, from 64K"),
    (["sim", "--log-max-duration", "5"], "go with --log FILE"),
])
def test_bad_bus_and_log_options_are_one_line(args, needle, tmp_path, monkeypatch, capsys):
    from dyrac.cli.main import main

    monkeypatch.chdir(tmp_path)
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and needle in err, err
    assert not list(tmp_path.iterdir())  # nothing written
