"""Options and output shared by the subcommands."""

from __future__ import annotations

import argparse
import json
import re
import sys
from typing import Any
from pathlib import Path

import can

from dyrac.loop.impedance import MODES
from dyrac.sim_ecu.operators import PROFILES

from dyrac.hal.log import FORMATS_HELP, LogSpec

from ..harness.bus_options import BusOptions, load_bus_config


class UsageError(ValueError):
    """Bad command-line input (one line, exit status 2)."""


#: optional parts: import name -> (extra that installs it, the package)
EXTRAS = {"rerun": ("rerun", "rerun-sdk"), "matplotlib": ("plot", "matplotlib"),
          "asammdf": ("mf4", "asammdf")}


def need(module: str, what: str) -> None:
    """A missing optional dependency disables only what needs it: one line, exit 2."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        extra, package = EXTRAS[module]
        raise UsageError(f"{what} needs {package}, which is not installed: "
                         f"pip install 'dyrac-bench[{extra}]'") from None


def need_module(module: str, what: str):  # -> the module
    """Import a dependency of one command; one line (exit 2) naming the package when it is missing."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise UsageError(f"{what} needs the {module} package, which is not installed: "
                         f"pip install {module}") from None


def need_rerun_if_asked(args: argparse.Namespace) -> None:
    from dyrac.telemetry.sinks import rerun_off

    if rerun_off():
        return
    if getattr(args, "rrd", None) or getattr(args, "viewer", False) or getattr(args, "connect", None):
        need("rerun", "Rerun telemetry (--rrd, --viewer, --connect)")


class OptionRangeError(Exception):
    """A number outside its option's range (one line, exit status 2): not a ValueError, so
    argparse lets it through with its own words instead of "invalid value"."""


class Range:
    """An argparse ``type``: a number within ``[lo, hi]``, the range saying what it is for.

    ``Range("--search", int, 1, 100_000, "random points per law")`` refuses
    ``--search 100000000`` as ``--search must be random points per law, 1 to
    100000, got 100000000``. NaN and infinities are refused; integers of more
    than 30 digits are refused before they are converted (no interpreter limit
    is ever met). ``lo_open``: the lower bound itself is excluded (a period > 0).
    ``zero``: 0 is also accepted (its meaning is in ``what``, e.g. "0: no limit").
    """

    def __init__(self, option: str, kind: type, lo: float, hi: float, what: str,
                 lo_open: bool = False, zero: bool = False) -> None:
        self.option, self.kind, self.lo, self.hi, self.what = option, kind, lo, hi, what
        self.lo_open, self.zero = lo_open, zero
        self.__name__ = kind.__name__  # argparse names the type in some messages

    def describe(self) -> str:
        span = (f"more than {self.lo:g} and at most {self.hi:g}" if self.lo_open
                else f"from {self.lo:g} to {self.hi:g}")
        return f"{self.what}, {span}" + (", or 0" if self.zero else "")

    def __call__(self, text: str) -> float | int:
        t = str(text).strip().replace("_", "")
        try:
            if len(t) > 30:
                raise ValueError
            value = self.kind(t)
        except ValueError:
            raise OptionRangeError(f"{self.option} must be {self.describe()}, got {_shown(text)}") from None
        ok = value == value and value not in (float("inf"), float("-inf")) and (
            (self.lo < value if self.lo_open else self.lo <= value) and value <= self.hi
            or (self.zero and value == 0))
        if not ok:
            raise OptionRangeError(f"{self.option} must be {self.describe()}, got {_shown(text)}")
        return value


def seed_arg(text: str) -> int:
    """A ``--seed`` on a command line (argparse type): a whole number >= 0, what numpy's
    generators take."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _shown(text: str) -> str:
    """A value as a refusal quotes it: whole when short, its start and length otherwise."""
    text = str(text)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


#: bench or wall time a command runs: up to 1e6 s (11.6 days)
DURATION = Range("--duration", float, 0, 1e6, "a positive number of seconds", lo_open=True)
#: python-can's bit rates: arbitration up to 1 Mbit/s (ISO 11898-1), CAN FD data up to 16 Mbit/s
BITRATE = Range("--bitrate", int, 10_000, 1_000_000, "an arbitration bit rate in bit/s")
DATA_BITRATE = Range("--data-bitrate", int, 10_000, 16_000_000, "a CAN FD data bit rate in bit/s")
#: telemetry batches: at least 10 ms apart (a Rerun batch per cycle would cost the loop), at most 1 min
TELEMETRY_INTERVAL = Range("--telemetry-interval", float, 0.01, 60, "seconds between telemetry batches")


def add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file over the shipped defaults")


_KWARG = re.compile(r"^(?P<name>[_a-zA-Z][_a-zA-Z0-9-]*)=(?P<value>\S*)$")


def _bus_kwarg(text: str) -> tuple[str, Any]:
    """One ``KEY=VALUE`` of --bus-kwargs, typed as python-can's tools type it."""
    m = _KWARG.match(text)
    if not m:
        raise argparse.ArgumentTypeError(f"--bus-kwargs takes KEY=VALUE, got {text!r}")
    return m["name"].replace("-", "_"), can.util.cast_from_string(m["value"])


def _positive_int(text: str) -> int:
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of bit/s, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def add_bus(p: argparse.ArgumentParser, required: bool = False) -> None:
    """python-can's bus options, as ``python -m can.logger`` has them.

    Not given: the ``[bus]`` table of ``--config``, then python-can's own
    configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``~/.canrc`` ...) decides;
    bit rates come from the DBC (see :mod:`dyrac.harness.bus_options`).
    ``required`` is kept for callers; the interface is never required on the
    command line, since python-can's configuration may name it.
    """
    g = p.add_argument_group("bus (python-can's options; docs/cli/index.md says what decides when "
                             "one is not given)")
    g.add_argument("-i", "--interface", metavar="INTERFACE",
                   help="python-can interface (socketcan, pcan, kvaser, vector, ixxat, virtual, ...); "
                        "default: --config's bus.interface, else python-can's configuration "
                        "(CAN_INTERFACE, ~/.canrc)")
    g.add_argument("-c", "--channel", metavar="CHANNEL",
                   help="interface channel (vcan0, can0, PCAN_USBBUS1, ...); same defaults")
    g.add_argument("-b", "--bitrate", type=BITRATE, metavar="BITRATE",
                   help="arbitration bit rate in bit/s (default: the DBC's)")
    g.add_argument("--data-bitrate", type=DATA_BITRATE, metavar="DATA_BITRATE",
                   help="CAN FD data-phase bit rate in bit/s (default: the DBC's)")
    g.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="open the bus as CAN FD or classic (default: the configuration's, FD)")
    g.add_argument("--bus-kwargs", nargs="+", type=_bus_kwarg, default=[], metavar="KEY=VALUE",
                   help="keyword arguments for can.Bus, e.g. `-i vector -c 0 --bus-kwargs "
                        "app_name=Bench serial=1234` or f_clock=40000000 (as python-can's tools)")


def bus_options(args: argparse.Namespace) -> BusOptions:
    """The bus options a command line gave (None where not given)."""
    return BusOptions(interface=getattr(args, "interface", None) or None,
                      channel=getattr(args, "channel", None) or None,
                      bitrate=getattr(args, "bitrate", None),
                      data_bitrate=getattr(args, "data_bitrate", None),
                      fd=getattr(args, "fd", None),
                      kwargs=dict(getattr(args, "bus_kwargs", None) or []))


def load_bus_settings(args: argparse.Namespace, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The configuration of a command that opens a bus, with its bus resolved."""
    over = overrides(args)
    over.pop("bus.interface", None)
    over.pop("bus.channel", None)
    over.update(extra or {})
    return load_bus_config(getattr(args, "config", None), bus_options(args), over)


def add_run_options(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument("--mode", choices=MODES, help="impedance mode: H high, L low, A adaptive "
                   "(default: the configuration's, A)")
    p.add_argument("--duration", type=DURATION, default=3.0, metavar="SECONDS",
                   help="bench time to run (default 3)")
    p.add_argument("--wall", type=Range("--wall", float, -10, 10, "a wall position in rad"), metavar="RAD",
                   help="render a wall at RAD (dynamic task; default: free air)")
    p.add_argument("--trace", metavar="FILE.csv", help="write one row per cycle")
    p.add_argument("--log", metavar="FILE", help=f"record every CAN frame ({FORMATS_HELP})")
    p.add_argument("--log-max-size", type=_size, default=0, metavar="BYTES",
                   help="rotate the frame log after this many bytes (e.g. 100M; files NAME_000.EXT, "
                        "NAME_001.EXT, ...; default: one file)")
    p.add_argument("--log-max-duration", type=Range("--log-max-duration", float, 1, 1e6,
                                                    "seconds of bench time per file", zero=True),
                   default=0.0, metavar="SECONDS",
                   help="rotate the frame log after this much bench time per file")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, e.g. drop:JOINT_CMD@1.0-1.2 (repeatable; grammar in "
                        "docs/bench/safety.md and hal/faults.py)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--force", action="store_true",  # (dyrac run: also where another master is heard)
                   help="overwrite existing files that are not previous outputs of the same kind")


def _size(text: str) -> int:
    units = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
    t = text.strip().upper().removesuffix("B")
    unit = t[-1:] if t[-1:] in units else ""
    try:
        value = float(t[: len(t) - len(unit)])
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a size in bytes (e.g. 100M), got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a size >= 0, got {text!r}")
    size = int(value * units[unit])
    if size and not LOG_PART_MIN <= size <= LOG_PART_MAX:
        # smaller parts would be a file per few frames (thousands a second at 1 kHz)
        raise OptionRangeError(f"--log-max-size must be bytes per file, from 64K to 1024G, or 0 (one "
                               f"file), got {text}")
    return size


#: the sizes a rotated log's part may have
LOG_PART_MIN, LOG_PART_MAX = 64 << 10, 1 << 40


def log_spec(args: argparse.Namespace) -> LogSpec | None:
    """The frame log a run's --log options ask for (None: no log)."""
    seconds = getattr(args, "log_max_duration", 0.0)
    if not seconds >= 0 or seconds == float("inf"):
        raise UsageError(f"--log-max-duration must be a finite number of seconds >= 0, got {seconds:g}")
    size = getattr(args, "log_max_size", 0)
    if args.log is None:
        if size or seconds:
            raise UsageError("--log-max-size and --log-max-duration go with --log FILE")
        return None
    return LogSpec(args.log, max_bytes=size, max_seconds=seconds)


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


#: frames of a log read for its identity frames before it is decoded (they come at boot)
IDENTITY_SCAN = 200_000


def add_log_identity(p: argparse.ArgumentParser) -> None:
    """``--require-identity`` of the commands that decode a frame log."""
    p.add_argument("--require-identity", action="store_true",
                   help="refuse a log whose identity frames name another protocol than the DBC's, "
                        "or that holds none (default: a warning naming both)")


def check_log_identity(path: str | Path, protocol: Any, command: str, require: bool) -> list[str]:
    """A frame log against the DBC it is about to be decoded with: the identity frames among
    its first :data:`IDENTITY_SCAN` frames, each compared with ``protocol.identity``.

    A node that announced another protocol: a warning line naming both identities (returned),
    or with ``require`` a :class:`UsageError`. No identity frame at all: refused with
    ``require``, else nothing (logs recorded before DBC 1.1 have none).
    """
    from dyrac.dbc.identity import ProtocolIdentity
    from dyrac.hal.log import read_log

    want = protocol.identity
    ids = {protocol.ACTUATOR_IDENTITY.frame_id: ("actuator", protocol.ACTUATOR_IDENTITY),
           protocol.HANDLE_IDENTITY.frame_id: ("handle", protocol.HANDLE_IDENTITY)}
    seen: dict[str, ProtocolIdentity] = {}
    n = 0
    for msg in read_log(path, warn=lambda text: None):  # damage is reported by the real read
        n += 1
        hit = ids.get(msg.arbitration_id)
        if hit is not None and len(msg.data) == hit[1].length and hit[0] not in seen:
            try:
                major, minor, dbc_hash, _fw = hit[1].decode(bytes(msg.data))
            except Exception:
                continue
            seen[hit[0]] = ProtocolIdentity(int(major), int(minor), int(dbc_hash))
        if n >= IDENTITY_SCAN or len(seen) == len(ids):
            break
    lines = [f"{path}: the {node} announced protocol {got}, the DBC {protocol.path.name} is {want}; "
             "its frames are decoded with the DBC's layout" for node, got in seen.items() if got != want]
    if require and lines:
        raise UsageError(lines[0].split("; ")[0] + "; --require-identity refuses to decode it")
    if require and not seen:
        raise UsageError(f"{path}: no identity frame in its first {min(n, IDENTITY_SCAN):,} frames; "
                         "--require-identity refuses to decode it")
    return lines
