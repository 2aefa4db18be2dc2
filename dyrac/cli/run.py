"""``dyrac run``: the loop against devices on a real bus (hardware or ``dyrac sim-ecu``)."""

from __future__ import annotations

import argparse
import sys

from dyrac.loop.trace import TraceSummary
from dyrac.telemetry.offload import start_offload
from dyrac.telemetry.options import add_telemetry_options, run_telemetry
from dyrac.telemetry.sinks import recording_name, sinks_from

from ..harness.realtime import RealtimePhase, settings_from
from ..harness.rig import BusRig
from .common import (TELEMETRY_INTERVAL, Range, UsageError, add_bus, add_run_options, check_duration, load_bus_settings, log_spec,
                     need_rerun_if_asked)
from dyrac.hal.files import WriteError
from dyrac.hal.interrupts import stop_on_signals
from .outputs import check_run_outputs
from .report import close_trace, open_trace, report_run, stop_check


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the loop against devices on a CAN bus",
                       description="Run the 1 kHz loop against the handle device and the Dyrac ECU "
                                   "on a CAN bus: the bench's real devices, or simulated nodes "
                                   "started with `dyrac sim-ecu` on the same channel. SIGINT/SIGTERM "
                                   "halt the loop into its safe state; its files stay whole.")
    add_bus(p)
    add_run_options(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): wall-clock deadlines; lockstep: every node steps "
                        "on SYNC as fast as the slowest allows")
    p.add_argument("--require-identity", action="store_true",
                   help="refuse to run when a node does not announce its protocol identity "
                        "(default: warn and run; a node announcing a different one is always refused)")
    g = p.add_argument_group("real time (also the [realtime] table of the configuration)")
    g.add_argument("--rt-priority", type=Range("--rt-priority", int, 0, 99, "a SCHED_FIFO priority"), metavar="N",
                   help="run the loop's thread SCHED_FIFO at priority N (1-99; needs CAP_SYS_NICE)")
    g.add_argument("--cpus", metavar="LIST", help="pin the loop's thread to these CPUs (e.g. 1 or 0-1)")
    g.add_argument("--lock-memory", action="store_true", help="mlockall the process (needs RLIMIT_MEMLOCK)")
    g.add_argument("--no-gc-freeze", action="store_true",
                   help="leave the garbage collector running during the run")
    g.add_argument("--telemetry-thread", action="store_true",
                   help="real time: consume telemetry and the frame log in a thread of this process "
                        "(default: in another process, fed through shared memory)")
    add_telemetry_options(p, interval_type=TELEMETRY_INTERVAL)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    need_rerun_if_asked(args)
    over: dict = {}
    if args.rt_priority is not None:
        if not 0 <= args.rt_priority <= 99:
            raise UsageError(f"--rt-priority must be 0..99, got {args.rt_priority}")
        over["realtime.priority"] = args.rt_priority
    if args.cpus is not None:
        over["realtime.cpus"] = args.cpus
    if args.lock_memory:
        over["realtime.lock_memory"] = True
    if args.no_gc_freeze:
        over["realtime.freeze_gc"] = False
    cfg = load_bus_settings(args, over)
    check_run_outputs(args, cfg)
    rt = settings_from(cfg)
    realtime = args.clock == "realtime"
    sinks = sinks_from(args)
    offloaded = realtime and cfg["realtime"]["telemetry_process"] and not args.telemetry_thread
    rows = TraceSummary()
    result = None
    write_error: OSError | None = None
    extra: dict = {}
    name = recording_name("run", f"mode {cfg['impedance']['mode']}",
                          f"{cfg['bus']['interface']} {cfg['bus']['channel']}", args.clock)
    with stop_on_signals() as stop:
        off = None
        tele = None if offloaded else run_telemetry(args, realtime=realtime, name=name)
        try:
            with BusRig(cfg, realtime=realtime, log=None if offloaded else log_spec(args),
                        faults=args.fault, force=args.force) as rig:
                # the consumer process starts before the real-time settings: it must not inherit them
                off = start_offload(cfg, sinks.rrd, sinks.connect, sinks.viewer, log_spec(args),
                                    args.telemetry_interval, name=name) if offloaded else None
                for line in rig.verify_identity(require=args.require_identity):
                    print(f"dyrac run: warning: {line}", file=sys.stderr)
                trace = open_trace(args.trace, background=realtime)
                try:
                    listeners = [rows] + ([tele.listener] if tele is not None else []) + \
                        ([off] if off is not None else [])
                    with RealtimePhase(rt) as phase:
                        for line in phase.warnings:
                            print(f"dyrac run: warning: {line}", file=sys.stderr)
                        check = stop_check(stop, trace)
                        result = rig.run(cfg, duration, trace=trace, listeners=listeners,
                                         stop=check if off is None else
                                         (lambda: off.failed() or check()))  # its frame log too
                    extra["realtime"] = phase.in_effect
                finally:
                    write_error = close_trace(trace)
            write_error = write_error or rig.log_error  # the frame log's, once it is closed
        finally:
            if tele is not None:
                try:
                    tele.finish(result)
                except WriteError as exc:  # the recording's file (a full disk): exit 3 with the summary
                    write_error = write_error or exc
            if off is not None:
                st = off.finish()
                extra["telemetry_process"] = st.as_dict()
                if result is not None and args.log:
                    result.link["logged_frames"] = st.logged_frames
                if st.error:
                    print(f"dyrac run: warning: telemetry process: {st.error}", file=sys.stderr)
                if st.log_error and write_error is None:  # the run halted on it (exit 3)
                    write_error = WriteError(st.log_errno, st.log_error)
    return report_run(args, result, rows, cfg, stop, extra, write_error=write_error)
