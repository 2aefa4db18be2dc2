"""Opening a bus from configuration: any python-can interface, or in-process."""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from typing import Any

import can

#: name of the project's own in-process interface (see :mod:`dyrac.hal.inproc`)
INPROC = "inproc"


class BusError(RuntimeError):
    """A bus could not be opened (one-line message naming interface and channel)."""


@dataclass(frozen=True)
class BusConfig:
    """Where the bench's CAN bus is.

    :param interface: a python-can interface name (``socketcan``, ``virtual``,
        ``pcan``, ...) or ``inproc`` for the in-process bus.
    :param channel: the interface's channel (``vcan0``, ``can0``, ``PCAN_USBBUS1``).
    :param fd: open the bus in CAN FD mode (the shipped DBC needs it).
    :param bitrate: nominal bit rate in bit/s, passed to interfaces that set
        it themselves (not to socketcan, where ``ip link`` sets it).
    :param data_bitrate: CAN FD data-phase bit rate in bit/s (same rule).
    :param options: further keyword arguments for ``can.Bus``.
    """

    interface: str = INPROC
    channel: str = "dyrac"
    fd: bool = True
    bitrate: int | None = None
    data_bitrate: int | None = None
    options: dict[str, Any] = field(default_factory=dict)


def open_bus(config: BusConfig, **extra: Any) -> can.BusABC:
    """Open the bus ``config`` names; ``extra`` goes to the bus constructor."""
    if not config.channel:
        raise BusError(f"interface {config.interface!r} needs a channel (--channel)")
    if config.interface == INPROC:
        from .inproc import InProcessBus

        return InProcessBus(channel=config.channel, fd=config.fd, **extra)
    kwargs: dict[str, Any] = dict(config.options)
    kwargs.update(extra)
    kwargs["fd"] = config.fd
    if config.interface not in ("socketcan", "virtual"):
        if config.bitrate is not None:
            kwargs.setdefault("bitrate", config.bitrate)
        if config.fd and config.data_bitrate is not None:
            kwargs.setdefault("data_bitrate", config.data_bitrate)
    try:
        return can.Bus(interface=config.interface, channel=config.channel, **kwargs)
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
