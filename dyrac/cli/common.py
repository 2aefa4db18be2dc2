"""Options and output shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from dyrac.loop.impedance import MODES
from dyrac.sim_ecu.operators import PROFILES


class UsageError(ValueError):
    """Bad command-line input (one line, exit status 2)."""


def add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file over the shipped defaults")


def add_bus(p: argparse.ArgumentParser, required: bool) -> None:
    p.add_argument("--interface", required=required,
                   help="python-can interface (socketcan, virtual, pcan, ...), or inproc")
    p.add_argument("--channel", help="interface channel (vcan0, can0, ...)")


def add_run_options(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--mode", choices=MODES, help="impedance mode: H high, L low, A adaptive "
                   "(default: the configuration's, A)")
    p.add_argument("--duration", type=float, default=3.0, metavar="SECONDS",
                   help="bench time to run (default 3)")
    p.add_argument("--wall", type=float, metavar="RAD",
                   help="render a wall at RAD (dynamic task; default: free air)")
    p.add_argument("--trace", metavar="FILE.csv", help="write one row per cycle")
    p.add_argument("--log", metavar="FILE", help="record every CAN frame (.blf, .asc, .log, .csv, .trc)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, e.g. drop:JOINT_CMD@1.0-1.2 (repeatable; grammar in "
                        "the README and hal/faults.py)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing files that are not previous outputs of the same kind")


def check_duration(value: float) -> float:
    if not value > 0 or value != value or value == float("inf"):
        raise UsageError(f"--duration must be a positive number of seconds, got {value:g}")
    return value


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if getattr(args, "interface", None):
        out["bus.interface"] = args.interface
    if getattr(args, "channel", None):
        out["bus.channel"] = args.channel
    if getattr(args, "mode", None):
        out["impedance.mode"] = args.mode
    if getattr(args, "wall", None) is not None:
        out["environment.wall_enabled"] = True
        out["environment.wall_position"] = float(args.wall)
    if getattr(args, "operator", None):
        out["operator.profile"] = args.operator
    return out


def check_operator(name: str | None) -> None:
    if name is not None and name not in PROFILES:
        raise UsageError(f"unknown operator {name!r} (choose from {', '.join(PROFILES)})")


def print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")
