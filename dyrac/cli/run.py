"""``dyrac run``: the loop against devices on a real bus (hardware or ``dyrac sim-ecu``)."""

from __future__ import annotations

import argparse

from dyrac.loop.trace import TraceSummary
from dyrac.telemetry.options import add_telemetry_options, run_telemetry

from ..harness.config import load_config
from ..harness.rig import BusRig
from .common import UsageError, add_bus, add_run_options, check_duration, overrides
from .interrupts import stop_on_signals
from .outputs import check_run_outputs
from .report import open_trace, report_run


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the loop against devices on a CAN bus",
                       description="Run the 1 kHz loop against the handle device and the Dyrac ECU "
                                   "on a CAN bus: the bench's real devices, or simulated nodes "
                                   "started with `dyrac sim-ecu` on the same channel. SIGINT/SIGTERM "
                                   "halt the loop into its safe state; its files stay whole.")
    add_bus(p, required=True)
    add_run_options(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): wall-clock deadlines; lockstep: every node steps "
                        "on SYNC as fast as the slowest allows")
    add_telemetry_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    if not args.channel:
        raise UsageError(f"--channel is required with --interface {args.interface}")
    cfg = load_config(args.config, overrides(args))
    check_run_outputs(args, cfg)
    realtime = args.clock == "realtime"
    rows = TraceSummary()
    result = None
    with stop_on_signals() as stop:
        tele = run_telemetry(args, realtime=realtime)
        try:
            with BusRig(cfg, realtime=realtime, log=args.log, faults=args.fault) as rig:
                trace = open_trace(args.trace, background=realtime)
                try:
                    listeners = [rows] + ([tele.listener] if tele is not None else [])
                    result = rig.run(cfg, duration, trace=trace, listeners=listeners,
                                     stop=lambda: stop.reason or stop.is_set())
                finally:
                    if trace is not None:
                        trace.close()
        finally:
            if tele is not None:
                tele.finish(result)
    return report_run(args, result, rows, cfg, stop)
