"""Opening a bus from configuration: any python-can interface, or in-process.

Where the bus is (interface and channel) comes from the command line or the
configuration, and otherwise from python-can's own configuration
(:func:`resolve_interface`: ``can.rc``, ``CAN_INTERFACE``/``CAN_CHANNEL``/
``CAN_CONFIG``, ``~/.canrc`` and the other files python-can reads). How fast
it runs comes from the DBC. :func:`adapter_kwargs` turns the bit rates into
what each python-can interface expects:

==========  =====================================================================
socketcan   ``fd`` only: the kernel holds the bit rates (``ip link``); the
            channel's MTU is checked (72 for CAN FD) before opening
virtual     ``fd`` only (nothing to time)
pcan        CAN FD: ``timing=can.BitTimingFd`` at 80 MHz (PCAN FD clocks: 20, 24,
            30, 40, 60, 80 MHz); classic: ``bitrate``
kvaser      CAN FD: ``timing=can.BitTimingFd`` at 80 MHz; classic: ``bitrate``
vector      CAN FD: ``timing=can.BitTimingFd`` at 80 MHz; classic: ``bitrate``
ixxat       ``fd``, ``bitrate``, ``data_bitrate``: python-can's ixxat driver has
            presets for the usual rates (1 Mbit/s, 5 Mbit/s ...); other rates need
            ``tseg1_abr``/``tseg2_abr``/``sjw_abr`` (and ``_dbr``) in the options
gs_usb ...  classic CAN only in python-can: refused for a CAN FD DBC
others      ``fd``, ``bitrate``, ``data_bitrate``
==========  =====================================================================

Timing is computed with python-can's own :meth:`can.BitTimingFd.from_sample_point`
from the rates, the adapter clock (``f_clock`` in the options, else the
interface's usual clock) and the sample points (``BusConfig.sample_point``,
``data_sample_point``, in percent). Explicit segments in the options
(``f_clock``, ``nom_brp``, ``nom_tseg1``, ... as python-can names them) win,
after a check that they give the configured rates.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can

#: name of the project's own in-process interface (see :mod:`dyrac.hal.inproc`)
INPROC = "inproc"
#: the project's bus between processes of one host (see :mod:`dyrac.hal.unixcan`)
UNIXCAN = "unixcan"

#: interfaces whose python-can driver has no CAN FD (python-can 4.6)
CLASSIC_ONLY = frozenset({"gs_usb", "serial", "robotell", "seeedstudio", "canalystii", "cantact",
                          "usb2can", "iscan", "nican", "neousys", "systec", "socketcand"})
#: CAN FD interfaces that take ``timing=can.BitTimingFd``, with the clocks their
#: drivers accept (Hz, the first is the usual one)
TIMING_FD_CLOCKS: dict[str, tuple[int, ...]] = {
    "pcan": (80_000_000, 60_000_000, 40_000_000, 30_000_000, 24_000_000, 20_000_000),
    "kvaser": (80_000_000,),
    "vector": (80_000_000,),
}
#: interfaces whose bit rates are set outside python-can (or do not exist)
KERNEL_TIMED = frozenset({"socketcan", "virtual", INPROC, UNIXCAN})
_IXXAT_PRESETS = {"bitrate": (250_000, 500_000, 1_000_000),
                  "data_bitrate": (500_000, 833_333, 1_000_000, 1_538_461, 2_000_000, 4_000_000,
                                   5_000_000, 6_666_666, 8_000_000, 10_000_000)}
_NOM_KEYS = ("nom_brp", "nom_tseg1", "nom_tseg2", "nom_sjw")
_DATA_KEYS = ("data_brp", "data_tseg1", "data_tseg2", "data_sjw")
SYSFS_NET = Path("/sys/class/net")


class BusError(RuntimeError):
    """A bus could not be opened (one-line message naming interface and channel)."""


@dataclass(frozen=True)
class BusConfig:
    """Where the bench's CAN bus is, and how fast it runs.

    :param interface: a python-can interface name (``socketcan``, ``virtual``,
        ``pcan``, ...) or ``inproc`` for the in-process bus.
    :param channel: the interface's channel (``vcan0``, ``can0``, ``PCAN_USBBUS1``).
    :param fd: open the bus in CAN FD mode (the shipped DBC needs it).
    :param bitrate: nominal bit rate in bit/s (the DBC's ``Baudrate``), for
        interfaces that set it themselves (not socketcan: ``ip link`` sets it).
    :param data_bitrate: CAN FD data-phase bit rate in bit/s (``BaudrateCANFD``).
    :param options: further keyword arguments for ``can.Bus``.
    :param sample_point: nominal sample point in percent, for computed bit timing.
    :param data_sample_point: data-phase sample point in percent.
    """

    interface: str = INPROC
    channel: str = "dyrac"
    fd: bool = True
    bitrate: int | None = None
    data_bitrate: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    sample_point: float = 80.0
    data_sample_point: float = 80.0


#: what the bench never takes from python-can's configuration: the bus's rates, mode and timing
#: come from the DBC, the command line and ``--config`` (a ``~/.canrc`` left from another project
#: must not change the bench's bus); everything else it names is an adapter keyword
_NOT_FROM_PYTHON_CAN = frozenset({"interface", "channel", "bitrate", "data_bitrate", "fd", "timing",
                                  "f_clock", "f_clock_mhz", "brp", "tseg1", "tseg2", "sjw",
                                  "nof_samples", "strict", *_NOM_KEYS, *_DATA_KEYS})


@dataclass(frozen=True)
class BusChoice:
    """Where the bus is: interface, channel, and what python-can's configuration adds.

    :param options: adapter keywords from python-can's configuration (empty when it was
        not read), the lowest-precedence ``can.Bus`` keywords.
    :param python_can: python-can's configuration was read (interface or channel missing).
    """

    interface: str
    channel: str
    options: dict[str, Any] = field(default_factory=dict)
    python_can: bool = False


def _python_can_config(given: dict[str, Any], context: str | None) -> dict[str, Any]:
    """python-can's own loader over ``given``; :class:`BusError` (one line naming the source).

    :func:`can.util.load_config` reads ``can.rc``, ``CAN_INTERFACE``/``CAN_CHANNEL``/
    ``CAN_CONFIG`` and its configuration files. A file it cannot parse, or a
    ``CAN_CONFIG`` that is not JSON, is named in the message.
    """
    import configparser
    import json

    try:
        return dict(can.util.load_config(config=given, context=context))
    except can.CanInterfaceNotImplementedError:
        name = given.get("interface")
        if name:
            raise BusError(f"unknown interface {name!r} (python-can has "
                           f"{', '.join(sorted(can.VALID_INTERFACES))}; or inproc)") from None
        configured = _configured_interface(context)
        if configured:
            raise BusError(f"python-can configuration: unknown interface {configured!r} (python-can "
                           f"has {', '.join(sorted(can.VALID_INTERFACES))})") from None
        raise BusError("no CAN interface: give -i/--interface, set bus.interface in --config, "
                       "CAN_INTERFACE, or interface in ~/.canrc [default]") from None
    except configparser.Error as exc:
        raise BusError(_config_file_problem(getattr(exc, "source", None), exc)) from None
    except json.JSONDecodeError as exc:
        raise BusError(f"python-can configuration: CAN_CONFIG is not JSON ({exc.msg} at "
                       f"character {exc.pos})") from None
    except Exception as exc:  # python-can fails its own way on each malformed source
        source = _broken_config_file()
        if source is not None:
            raise BusError(_config_file_problem(source, exc)) from None
        raise BusError(f"python-can configuration: {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0].rstrip(":").strip() if text else type(exc).__name__


def _config_file_problem(source: str | None, exc: BaseException) -> str:
    import configparser

    where = source or "a python-can configuration file"
    reason = _first_line(exc)
    line = getattr(exc, "lineno", None)
    if isinstance(exc, configparser.MissingSectionHeaderError):
        reason = "no [section] header before its first setting"
    elif isinstance(exc, (configparser.DuplicateSectionError, configparser.DuplicateOptionError)):
        reason = reason.split(": ", 1)[-1].replace("already exists", "given twice")
    elif isinstance(exc, configparser.ParsingError):
        reason = "a line that is neither [section] nor key = value"
        errors = getattr(exc, "errors", None)
        line = errors[0][0] if errors else line
    elif isinstance(exc, UnicodeDecodeError):
        reason = f"not {exc.encoding} text"
    return (f"python-can configuration file {where}" + (f", line {line}" if line else "")
            + f": {reason} (fix or remove it, or give -i/--interface and -c/--channel)")


def _broken_config_file() -> str | None:
    """The first of python-can's configuration files that its loader cannot read (None: all read)."""
    for path in (os.path.expanduser(p) for p in can.util.CONFIG_FILES):
        if not os.path.isfile(path):
            continue
        try:
            can.util.load_file_config(path)
        except Exception:  # configparser's errors, a file that is not text, ...
            return path
    return None


def _configured_interface(context: str | None) -> str | None:
    """The interface python-can's environment or files name, for a message (None: none)."""
    try:
        sources: tuple[Callable[[], dict[str, Any]], ...] = (
            lambda: dict(can.util.load_environment_config(context)),
            lambda: dict(can.util.load_environment_config()),
            lambda: dict(can.util.load_file_config(section=context or "default")),
            lambda: dict(can.util.load_file_config()))
        for source in sources:
            found: dict[str, Any] = source()
            value = found.get("interface") or found.get("bustype")
            if value:
                return str(value)
    except Exception:  # already known to be broken: the caller says so
        return None
    return None


def resolve_interface(interface: str | None, channel: str | None,
                      context: str | None = None) -> BusChoice:
    """Interface and channel: the ones given, python-can's configuration for the rest.

    When both are given, python-can's configuration is not read at all (a broken
    ``~/.canrc`` cannot stop a command that names its bus). Otherwise python-can's
    own loader (:func:`can.util.load_config`) fills what is missing, from ``can.rc``,
    the ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_CONFIG`` environment variables and its
    configuration files (``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``;
    section ``[default]``, or ``context``), and whatever else it names becomes the
    lowest-precedence adapter keywords (never the bit rates, CAN FD mode or timing:
    :data:`_NOT_FROM_PYTHON_CAN`). :class:`BusError` (one line) when no interface or
    channel results, or python-can's configuration cannot be read.
    """
    if interface == INPROC:
        return BusChoice(INPROC, channel or "dyrac")
    if interface and channel:
        if interface not in can.VALID_INTERFACES and interface != UNIXCAN:
            raise BusError(f"unknown interface {interface!r} (python-can has "
                           f"{', '.join(sorted(can.VALID_INTERFACES))}; or inproc)")
        return BusChoice(interface, channel)
    given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v}
    conf = _python_can_config(given, context)
    if conf.get("channel") in (None, ""):
        raise BusError(f"interface {conf['interface']} needs a channel: give -c/--channel, set "
                       "bus.channel in --config, CAN_CHANNEL, or channel in ~/.canrc [default]")
    extra = {k: v for k, v in conf.items() if k not in _NOT_FROM_PYTHON_CAN}
    return BusChoice(str(conf["interface"]), str(conf["channel"]), extra, python_can=True)


def _explicit_timing(options: dict[str, Any]) -> can.BitTimingFd | None:
    timing = options.get("timing")
    if isinstance(timing, can.BitTimingFd):
        return timing
    if not any(k in options for k in _NOM_KEYS + _DATA_KEYS):
        return None
    f_clock = options.get("f_clock") or (options.get("f_clock_mhz") or 0) * 1_000_000
    missing = [k for k in _NOM_KEYS + _DATA_KEYS if k not in options]
    if not f_clock or missing:
        raise BusError(f"explicit CAN FD bit timing needs f_clock and {', '.join(_NOM_KEYS + _DATA_KEYS)}"
                       f" (missing: {', '.join((['f_clock'] if not f_clock else []) + missing)})")
    try:
        nom_brp, nom_tseg1, nom_tseg2, nom_sjw, data_brp, data_tseg1, data_tseg2, data_sjw = (
            int(options[k]) for k in _NOM_KEYS + _DATA_KEYS)
        return can.BitTimingFd(f_clock=int(f_clock), nom_brp=nom_brp, nom_tseg1=nom_tseg1,
                               nom_tseg2=nom_tseg2, nom_sjw=nom_sjw, data_brp=data_brp,
                               data_tseg1=data_tseg1, data_tseg2=data_tseg2, data_sjw=data_sjw)
    except ValueError as exc:
        raise BusError(f"explicit CAN FD bit timing: {exc}") from None


def fd_timing(config: BusConfig) -> can.BitTimingFd:
    """The CAN FD bit timing for ``config``'s interface (python-can's timing classes)."""
    clocks = TIMING_FD_CLOCKS.get(config.interface, (80_000_000,))
    explicit = _explicit_timing(config.options)
    if explicit is not None:
        for name, want, got in (("bit rate", config.bitrate, explicit.nom_bitrate),
                                ("data bit rate", config.data_bitrate, explicit.data_bitrate)):
            if want is not None and want != got:
                raise BusError(f"explicit bit timing gives a {name} of {got} bit/s, the bus runs at "
                               f"{want} bit/s")
        return explicit
    f_clock = int(config.options.get("f_clock") or (config.options.get("f_clock_mhz") or 0) * 1_000_000
                  or clocks[0])
    if f_clock not in clocks:
        raise BusError(f"{config.interface}: f_clock {f_clock} Hz is not one the driver accepts "
                       f"({', '.join(str(c) for c in clocks)})")
    if not config.bitrate or not config.data_bitrate:
        raise BusError(f"{config.interface}: CAN FD needs the nominal and data bit rates")
    try:
        return can.BitTimingFd.from_sample_point(
            f_clock=f_clock, nom_bitrate=config.bitrate, nom_sample_point=config.sample_point,
            data_bitrate=config.data_bitrate, data_sample_point=config.data_sample_point)
    except ValueError as exc:
        raise BusError(f"{config.interface}: no bit timing for {config.bitrate} / {config.data_bitrate} "
                       f"bit/s at {f_clock / 1e6:g} MHz and sample points {config.sample_point:g} / "
                       f"{config.data_sample_point:g} %: {exc}") from None


def adapter_kwargs(config: BusConfig) -> dict[str, Any]:
    """The keyword arguments ``can.Bus`` gets for ``config`` (besides interface and channel).

    :raises BusError: the interface cannot run this bus (CAN FD on a classic-only
        driver, rates without a timing solution, ...), in one line.
    """
    iface = config.interface
    kwargs: dict[str, Any] = dict(config.options)
    if config.fd and iface in CLASSIC_ONLY:
        raise BusError(f"interface {iface} cannot do CAN FD in python-can, and this bus is CAN FD "
                       f"({_rates(config)}); use an FD adapter"
                       + (" (a candleLight/gs_usb FD adapter works as socketcan)" if iface == "gs_usb" else ""))
    kwargs["fd"] = config.fd
    if iface in KERNEL_TIMED:
        return kwargs
    if not config.fd:
        if config.bitrate is not None:
            kwargs.setdefault("bitrate", config.bitrate)
        return kwargs
    if iface in TIMING_FD_CLOCKS:
        timing = fd_timing(config)
        for k in ("timing", "f_clock", "f_clock_mhz", "bitrate", "data_bitrate") + _NOM_KEYS + _DATA_KEYS:
            kwargs.pop(k, None)
        kwargs["timing"] = timing
        return kwargs
    if iface == "ixxat":
        for key, suffix in (("bitrate", "abr"), ("data_bitrate", "dbr")):
            rate = getattr(config, key)
            if rate is not None and rate not in _IXXAT_PRESETS[key] and f"tseg1_{suffix}" not in kwargs:
                raise BusError(f"ixxat: python-can has no preset for a {key.replace('_', ' ')} of {rate} "
                               f"bit/s; give tseg1_{suffix}, tseg2_{suffix} and sjw_{suffix} with --bus-kwargs")
    if config.bitrate is not None:
        kwargs.setdefault("bitrate", config.bitrate)
    if config.data_bitrate is not None:
        kwargs.setdefault("data_bitrate", config.data_bitrate)
    return kwargs


def _rates(config: BusConfig) -> str:
    if config.bitrate and config.data_bitrate:
        return f"{config.bitrate / 1e6:g} Mbit/s arbitration, {config.data_bitrate / 1e6:g} Mbit/s data"
    return "CAN FD frames"


def check_socketcan_channel(config: BusConfig, sysfs: Path = SYSFS_NET) -> None:
    """A SocketCAN channel must be in CAN FD mode (MTU 72) for a CAN FD bus.

    :raises BusError: with the command that fixes it (vcan: ``ip link set <ch>
        mtu 72``; a real adapter: ``ip link set <ch> type can bitrate ... dbitrate
        ... fd on``). A channel that does not exist is left to python-can.
    """
    if not config.fd:
        return
    dev = sysfs / str(config.channel)
    try:
        mtu = int((dev / "mtu").read_text().strip())
    except (OSError, ValueError):
        return
    if mtu >= 72:
        return
    ch = config.channel
    if "/virtual/" in os.path.realpath(dev):
        fix = f"ip link set {ch} mtu 72"
    else:
        fix = (f"ip link set {ch} down && ip link set {ch} type can bitrate {config.bitrate or 1000000} "
               f"dbitrate {config.data_bitrate or config.bitrate or 1000000} fd on && ip link set {ch} up")
    raise BusError(f"socketcan channel {ch} is in classic CAN mode (MTU {mtu}), this bus is CAN FD: "
                   f"run `sudo {fix}`")


def open_bus(config: BusConfig, **extra: Any) -> can.BusABC:
    """Open the bus ``config`` names; ``extra`` goes to the bus constructor."""
    if not config.channel:
        raise BusError(f"interface {config.interface!r} needs a channel (--channel)")
    if config.interface == INPROC:
        from .inproc import InProcessBus

        return InProcessBus(channel=config.channel, fd=config.fd, **extra)
    kwargs = adapter_kwargs(config)
    if config.interface == UNIXCAN:  # opened directly: it needs no python-can registration
        from .unixcan import UnixCanBus

        kwargs.update(extra)
        try:
            return UnixCanBus(channel=config.channel, **kwargs)
        except (can.CanError, ValueError, TypeError) as exc:
            raise BusError(f"cannot open {UNIXCAN} channel {config.channel!r}: {exc}") from None
    kwargs.update(extra)
    if config.interface == "socketcan":
        check_socketcan_channel(config)
    try:  # python-can's configuration was read, if at all, when the bus was chosen (resolve_interface)
        return can.Bus(interface=config.interface, channel=config.channel, ignore_config=True, **kwargs)
    except Exception as exc:  # python-can raises many kinds, all mean "cannot open"
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BusError(f"cannot open {config.interface} channel {config.channel!r}: {reason}") from None


def enlarge_receive_buffer(bus: can.BusABC, size: int = 8 << 20) -> int | None:
    """Ask for a large kernel receive buffer on a SocketCAN bus; returns the size granted.

    SO_RCVBUFFORCE (needs CAP_NET_ADMIN) may exceed ``net.core.rmem_max``; else SO_RCVBUF.
    None for buses without a socket.
    """
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket):
        return None
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
