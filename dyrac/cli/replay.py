"""``dyrac replay``: put a recorded frame log back on a bus, with its timing."""

from __future__ import annotations

import argparse
import math
import sys
import time

import can

from dyrac.hal.bus import BusConfig, open_bus
from dyrac.hal.log import read_log

from .common import UsageError, add_bus
from .interrupts import stop_on_signals


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a frame log onto a CAN bus",
                       description="Send the frames of a log (.blf, .asc, .log, .csv, .trc) onto a "
                                   "bus, spaced as they were recorded (or faster). Error frames "
                                   "are skipped. Use `dyrac monitor --log FILE` to look at a log "
                                   "without any bus.")
    p.add_argument("file", help="log file")
    add_bus(p, required=True)
    p.add_argument("--speed", type=float, default=1.0,
                   help="time scale: 2 plays twice as fast; 0 sends back to back (default 1)")
    p.add_argument("--classic", action="store_true", help="open the bus as classic CAN (no FD)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not args.channel:
        raise UsageError(f"--channel is required with --interface {args.interface}")
    if not (args.speed >= 0 and math.isfinite(args.speed)):
        raise UsageError(f"--speed must be a finite number >= 0, got {args.speed:g}")
    frames = read_log(args.file)
    first = next(frames, None)
    if first is None:
        print(f"dyrac replay: {args.file}: no frames", file=sys.stderr)
        return 0
    with stop_on_signals() as stop:
        bus = open_bus(BusConfig(interface=args.interface, channel=args.channel, fd=not args.classic))
        sent = skipped = 0
        print(f"dyrac replay: {args.file} onto {args.interface} {args.channel}", file=sys.stderr,
              flush=True)
        try:
            t0_log, t0 = first.timestamp, time.perf_counter()
            for msg in _chain(first, frames):
                if stop.is_set():
                    break
                if msg.is_error_frame:
                    skipped += 1
                    continue
                if args.speed > 0:
                    due = t0 + (msg.timestamp - t0_log) / args.speed
                    delay = due - time.perf_counter()
                    if delay > 0 and stop.wait(delay):
                        break
                out = can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                  is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                                  bitrate_switch=msg.bitrate_switch, is_remote_frame=msg.is_remote_frame,
                                  dlc=msg.dlc)
                bus.send(out)
                sent += 1
        except KeyboardInterrupt:  # a second signal
            stop.set()
        finally:
            bus.shutdown()
    how = f", {stop.reason}" if stop.is_set() else ""
    print(f"dyrac replay: {sent} frames sent, {skipped} error frames skipped{how}", file=sys.stderr)
    return stop.status


def _chain(first, rest):
    yield first
    yield from rest
