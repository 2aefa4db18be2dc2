"""``dyrac run``: the loop against devices on a real bus (hardware or ``dyrac sim-ecu``)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from dyrac.loop.trace import Trace
from dyrac.telemetry.options import add_telemetry_options, run_telemetry

from ..harness.rig import BusRig
from ..harness.config import load_config
from .common import UsageError, add_bus, add_run_options, check_duration, overrides
from .report import report_run


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the loop against devices on a CAN bus",
                       description="Run the 1 kHz loop against the handle device and the Dyrac ECU "
                                   "on a CAN bus: the bench's real devices, or simulated nodes "
                                   "started with `dyrac sim-ecu` on the same channel.")
    add_bus(p, required=True)
    add_run_options(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): wall-clock deadlines; lockstep: every node steps "
                        "on SYNC as fast as the slowest allows")
    p.add_argument("--require-identity", action="store_true",
                   help="refuse to run when a node does not announce its protocol identity "
                        "(default: warn and run; a node announcing a different one is always refused)")
    add_telemetry_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    if not args.channel:
        raise UsageError(f"--channel is required with --interface {args.interface}")
    cfg = load_config(args.config, overrides(args))
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    trace = Trace()
    result = None
    try:
        tele = run_telemetry(args, realtime=args.clock == "realtime")
        try:
            with BusRig(cfg, realtime=args.clock == "realtime", log=args.log,
                        faults=args.fault) as rig:
                for line in rig.verify_identity(require=args.require_identity):
                    print(f"dyrac run: warning: {line}", file=sys.stderr)
                result = rig.run(cfg, duration, trace=trace, stop=stop.is_set,
                                 observer=tele.attach if tele is not None else None)
        finally:
            if tele is not None:
                tele.finish(result)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return report_run(args, result, trace, cfg)
