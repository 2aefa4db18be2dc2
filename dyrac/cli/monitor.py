"""``dyrac monitor``: watch a bus (or a frame log) through the DBC, in Rerun; never sends."""

from __future__ import annotations

import argparse
import math
import sys

from dyrac.hal.bus import open_bus
from dyrac.hal.log import FORMATS_HELP, read_log
from dyrac.telemetry.options import add_telemetry_options
from dyrac.telemetry.sinks import recording_name, sinks_from

from ..harness.parts import bus_config, protocol_from
from ..harness.config import load_config
from .common import (add_log_identity, check_log_identity, DURATION, TELEMETRY_INTERVAL, UsageError, add_bus, add_config, check_duration, load_bus_settings, need,
                     overrides, print_json)
from dyrac.hal.interrupts import stop_on_signals
from .outputs import Output, add_force, check_outputs


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="decode every frame of a bus or a log into Rerun (passive)",
                       description="Attach to a live CAN bus (any python-can interface) or read a "
                                   "frame log, decode every frame with the DBC, check its E2E "
                                   "counter and CRC, and stream all signals and the bus health to "
                                   "Rerun (--viewer, --connect, --rrd). Never sends a frame. Runs "
                                   "until SIGINT/SIGTERM, --duration, or the end of the log.")
    add_bus(p)
    p.add_argument("--log", metavar="FILE", help=f"read a frame log ({FORMATS_HELP}) instead of a bus")
    add_config(p)
    p.add_argument("--duration", type=DURATION, metavar="SECONDS",
                   help="stop after this long (wall time on a bus, capture time in a log)")
    p.add_argument("--classic", dest="fd", action="store_false", default=None, help=argparse.SUPPRESS)
    add_telemetry_options(p, subject="bus", interval_type=TELEMETRY_INTERVAL)
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    add_force(p)
    add_log_identity(p)
    p.set_defaults(run=run)


def _describe(s: dict) -> str:
    lines = [f"{s['frames']} frames over {s['capture_time_s']:.3f} s, last SYNC cycle {s['last_cycle']}"]
    for name, m in s["messages"].items():
        bad = {k: v for k, v in m["e2e"].items() if k != "OK"}
        extra = f", {', '.join(f'{k} {v}' for k, v in bad.items())}" if bad else ""
        if m["timeouts"]:
            extra += f", {m['timeouts']} timeouts"
        lines.append(f"  {name:<16} {m['frames']:>8} frames, {m['valid']:>8} valid{extra}")
    e = s["errors"]
    lines.append("errors: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in e.items()))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from dyrac.telemetry.sinks import rerun_off

    if not rerun_off():
        need("rerun", "dyrac monitor")
    if args.log and (args.interface or args.channel):
        raise UsageError("give either a live bus (-i/-c, or python-can's configuration) or --log FILE, "
                         "not both")
    if args.duration is not None:
        check_duration(args.duration)
    interval = args.telemetry_interval if args.telemetry_interval is not None else 0.25
    if not (interval > 0 and math.isfinite(interval)):
        raise UsageError(f"--telemetry-interval must be a positive number of seconds, got {interval:g}")
    check_outputs([Output("--rrd", args.rrd, "rrd")],
                  [("log", args.log), ("configuration", args.config)], args.force)
    cfg = load_config(args.config, overrides(args)) if args.log else load_bus_settings(args)
    protocol = protocol_from(cfg)
    if args.log:
        for line in check_log_identity(args.log, protocol, "monitor", args.require_identity):
            print(f"dyrac monitor: warning: {line}", file=sys.stderr)
    sinks = sinks_from(args)

    from dyrac.hal.bus import enlarge_receive_buffer
    from dyrac.telemetry.monitor import BusMonitor, monitor_bus, monitor_frames

    rec = None
    if sinks.any:
        from dyrac.telemetry.blueprint import monitor_blueprint
        from dyrac.telemetry.recording import open_recording

        probe = BusMonitor(protocol, None)
        source = f"log {args.log}" if args.log else f"{cfg['bus']['interface']} {cfg['bus']['channel']}"
        rec = open_recording(sinks, monitor_blueprint(probe.views), app_id="dyrac-monitor",
                             name=recording_name("monitor", source))
    try:
        monitor = BusMonitor(protocol, rec, max_delta=cfg["bus"]["max_delta_counter"])
        with stop_on_signals() as stop:
            if args.log:
                frames = read_log(args.log, warn=lambda text: print(f"dyrac monitor: warning: {text}",
                                                                   file=sys.stderr))

                def until_stopped():
                    for m in frames:
                        if stop.is_set():
                            return
                        yield m

                monitor_frames(monitor, until_stopped(), interval=interval, until=args.duration)
            else:
                bus = open_bus(bus_config(cfg, protocol))
                enlarge_receive_buffer(bus)
                print(f"dyrac monitor: listening on {cfg['bus']['interface']} {cfg['bus']['channel']}",
                      file=sys.stderr, flush=True)
                try:
                    monitor_bus(monitor, bus, stop.is_set, duration=args.duration, interval=interval)
                finally:
                    bus.shutdown()
    finally:
        if rec is not None:
            from dyrac.telemetry.recording import close_recording

            close_recording(rec)
    summary = monitor.summary()
    summary["interrupted"] = stop.is_set()
    summary["stop_reason"] = stop.reason
    if args.json:
        print_json(summary)
    else:
        print(_describe(summary))
        if stop.is_set():
            print(f"dyrac monitor: {stop.reason}", file=sys.stderr)
    return stop.status
