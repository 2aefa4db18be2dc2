"""``dyrac run``: the loop against devices on a real bus (hardware or ``dyrac sim-ecu``)."""

from __future__ import annotations

import argparse
import signal
import threading

from dyrac.loop.trace import Trace
from dyrac.telemetry.options import add_telemetry_options, run_telemetry
from dyrac.telemetry.sinks import recording_name

from ..harness.rig import BusRig
from .common import (add_bus, add_run_options, check_duration, load_bus_settings, log_spec,
                     need_rerun_if_asked)
from .outputs import check_run_outputs
from .report import report_run


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the loop against devices on a CAN bus",
                       description="Run the 1 kHz loop against the handle device and the Dyrac ECU "
                                   "on a CAN bus: the bench's real devices, or simulated nodes "
                                   "started with `dyrac sim-ecu` on the same channel.")
    add_bus(p)
    add_run_options(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): wall-clock deadlines; lockstep: every node steps "
                        "on SYNC as fast as the slowest allows")
    add_telemetry_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    need_rerun_if_asked(args)
    cfg = load_bus_settings(args)
    check_run_outputs(args, cfg)
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    trace = Trace()
    result = None
    try:
        tele = run_telemetry(args, realtime=args.clock == "realtime", name=recording_name(
            "run", f"mode {cfg['impedance']['mode']}", f"{cfg['bus']['interface']} {cfg['bus']['channel']}",
            args.clock))
        try:
            with BusRig(cfg, realtime=args.clock == "realtime", log=log_spec(args),
                        faults=args.fault) as rig:
                result = rig.run(cfg, duration, trace=trace, stop=stop.is_set,
                                 observer=tele.attach if tele is not None else None)
        finally:
            if tele is not None:
                tele.finish(result)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return report_run(args, result, trace, cfg)
