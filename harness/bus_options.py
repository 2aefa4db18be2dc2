"""Which bus a command opens: the command line, the configuration, python-can's configuration.

The commands that open a bus (``run``, ``sim-ecu``, ``monitor``, ``replay``,
``experiment --bench``) take python-can's options (``-i``, ``-c``, ``-b``,
``--data-bitrate``, ``--fd``/``--no-fd``, ``--bus-kwargs``) as a
:class:`BusOptions`; :func:`load_bus_config` lays them over the configuration.
Precedence, per setting (the first that names it wins):

==================  =========================================================================
interface, channel  command line > ``[bus]`` of the ``--config`` file > python-can's own
                    configuration (``can.rc``, ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_CONFIG``,
                    ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``, in python-can's
                    order) > an error naming the four places. python-can's configuration is
                    read only when the first two leave one of them open. The shipped defaults'
                    ``inproc`` is only for the simulated bench (``dyrac sim``), never for a bus
                    command.
bit rates           ``-b``/``--data-bitrate`` > ``bus.bitrate``/``bus.data_bitrate`` of the file
                    > the DBC (``Baudrate``, ``BaudrateCANFD``). python-can's configured
                    ``bitrate`` does not override the DBC: a stale ``~/.canrc`` must not change
                    the bench's bus.
CAN FD              ``--fd``/``--no-fd`` > ``bus.fd`` > the shipped ``true``
adapter keywords    ``--bus-kwargs`` > ``[bus.options]`` > python-can's configuration, when it
                    was read (its other keys; ``can.Bus`` is then opened with
                    ``ignore_config=True``, so nothing else comes from it)
==================  =========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dyrac.hal.bus import resolve_interface

from .config import load_config, read_toml


@dataclass(frozen=True)
class BusOptions:
    """python-can's bus options as given on a command line (None: not given)."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    data_bitrate: int | None = None
    fd: bool | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)


def load_bus_config(path: str | Path | None, options: BusOptions,
                    overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The configuration (:func:`load_config`) with the bus resolved as the module says."""
    file_bus: dict[str, Any] = {}
    if path is not None:
        table = read_toml(path).get("bus", {})
        file_bus = table if isinstance(table, dict) else {}
    interface = options.interface or file_bus.get("interface") or None
    channel = options.channel or file_bus.get("channel") or None
    choice = resolve_interface(interface, channel)
    over = dict(overrides or {})
    over["bus.interface"] = choice.interface
    over["bus.channel"] = choice.channel
    if options.fd is not None:
        over["bus.fd"] = options.fd
    if options.bitrate is not None:
        over["bus.bitrate"] = options.bitrate
    if options.data_bitrate is not None:
        over["bus.data_bitrate"] = options.data_bitrate
    cfg = load_config(path, over)
    cfg["bus"]["options"] = {**choice.options, **cfg["bus"]["options"], **options.kwargs}
    return cfg
