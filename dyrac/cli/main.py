"""The ``dyrac`` command. One module per subcommand, each with ``add_subparser``."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from dyrac.dbc import DbcError, EncodeError
from dyrac.hal.bus import BusError
from dyrac.telemetry import TelemetryError

from ..harness.config import ConfigError
from ..harness.rig import IdentityError
from . import (analyze, busload, check, conformance, experiment, monitor, replay, run, sim, sim_ecu,
               sweep, sysid)
from .common import UsageError
from .interrupts import clear as clear_interrupt, interrupted_status, stop_on_signals

SUBCOMMANDS = (sim, run, sim_ecu, check, conformance, busload, replay, monitor, sysid, experiment, sweep,
               analyze)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), as every other error of the tool."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """``--version``: the version, and the shipped DBC with its protocol identity."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: object):
        super().__init__(option_strings, dest=dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the version, the shipped DBC and its protocol identity, and exit")

    def __call__(self, parser: argparse.ArgumentParser, *args: object) -> None:
        print(version_text())
        parser.exit(0)


def version_text() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from dyrac.dbc import load_protocol

    try:
        v = version("dyrac-bench")
    except PackageNotFoundError:
        v = "unknown (not installed)"
    try:
        p = load_protocol()
        ident = p.identity
        dbc = (f"{p.path.name} {ident.major}.{ident.minor}, protocol identity 0x{ident.dbc_hash:08x}")
    except (DbcError, OSError) as exc:
        dbc = f"shipped DBC unreadable: {exc}"
    return f"dyrac-bench {v} ({dbc})"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dyrac", description="Dyrac teleoperation bench: CAN-bus hardware "
                     "interface and firmware-in-the-loop harness.")
    parser.add_argument("-V", "--version", action=_Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


_parser: list[argparse.ArgumentParser] = []  # built once per process (in-process callers)


def main(argv: Sequence[str] | None = None) -> int:
    clear_interrupt()
    if not _parser:
        _parser.append(build_parser())
    parser = _parser[0]
    args = parser.parse_args(argv)
    try:
        # SIGTERM as SIGINT everywhere (status 143); commands that stop cleanly install their own
        with stop_on_signals(raise_=True):
            return int(args.run(args) or 0)
    except (UsageError, ConfigError, DbcError, BusError, EncodeError, TelemetryError,
            IdentityError) as exc:
        print(f"dyrac {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        status = interrupted_status()
        print(f"dyrac {args.command}: interrupted", file=sys.stderr)
        return status
    except BrokenPipeError:
        return 0
    except OSError as exc:  # a file or device the run needs: one line, not a traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"dyrac {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
