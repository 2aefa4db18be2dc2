"""``dyrac sim``: the whole bench simulated in one process (the main job)."""

from __future__ import annotations

import argparse

from dyrac.loop.trace import TraceSummary
from dyrac.sim_ecu.operators import PROFILES
from dyrac.telemetry.options import add_telemetry_options, run_telemetry
from dyrac.telemetry.sinks import recording_name

from ..harness.config import load_config
from ..harness.rig import SimRig
from .common import TELEMETRY_INTERVAL, add_run_options, check_duration, log_spec, need_rerun_if_asked, overrides
from dyrac.hal.files import WriteError
from dyrac.hal.interrupts import stop_on_signals
from .outputs import check_run_outputs
from .report import close_trace, open_trace, report_run, stop_check


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run the simulated bench (lockstep, in-process bus)",
                       description="Run the loop, the simulated Dyrac ECU and the simulated handle "
                                   "in one process on an in-process CAN FD bus, in lockstep time. "
                                   "SIGINT/SIGTERM halt the run; its files stay whole.")
    add_run_options(p)
    p.add_argument("--operator", choices=tuple(PROFILES), help="operator profile (default: step)")
    p.add_argument("-i", "--interface", choices=("inproc", "virtual"),
                   help="in-process bus: the project's inproc (default) or python-can's virtual")
    add_telemetry_options(p, interval_type=TELEMETRY_INTERVAL)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    duration = check_duration(args.duration)
    need_rerun_if_asked(args)
    cfg = load_config(args.config, overrides(args))
    check_run_outputs(args, cfg)
    rows = TraceSummary()
    result = None
    write_error: OSError | None = None
    with stop_on_signals() as stop:
        tele = run_telemetry(args, realtime=False, name=recording_name(
            "sim", f"mode {cfg['impedance']['mode']}", f"operator {cfg['operator']['profile']}",
            f"wall {cfg['environment']['wall_position']:g} rad" if cfg["environment"]["wall_enabled"]
            else None, "lockstep"))
        try:
            if tele is not None:
                tele.show_sim_task(cfg)
            with SimRig(cfg, log=log_spec(args), faults=args.fault) as rig:
                trace = open_trace(args.trace)
                try:
                    listeners = [rows] + ([tele.listener] if tele is not None else [])
                    result = rig.run(cfg, duration, trace=trace, listeners=listeners,
                                     stop=stop_check(stop, trace))
                finally:
                    write_error = close_trace(trace)
            write_error = write_error or rig.log_error  # the frame log's, once it is closed
        finally:
            if tele is not None:
                try:
                    tele.finish(result)
                except WriteError as exc:  # the recording's file (a full disk): exit 3 with the summary
                    write_error = write_error or exc
    return report_run(args, result, rows, cfg, stop, write_error=write_error)
