"""``dyrac replay``: put a recorded frame log back on a bus, with its timing."""

from __future__ import annotations

import argparse
import math
import sys
import time

import can

from dyrac.dbc import E2EReceiver
from dyrac.hal.bus import open_bus
from dyrac.hal.log import FORMATS_HELP, read_log

from ..harness.parts import bus_config, protocol_from
from .common import add_log_identity, check_log_identity, Range, UsageError, add_bus, add_config, load_bus_settings
from dyrac.hal.interrupts import stop_on_signals


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="replay a frame log onto a CAN bus",
        description=f"Send the frames of a log ({FORMATS_HELP}) onto a bus, spaced as they were "
                    "recorded (or faster), CAN FD frames with their flags (FD, BRS, ESI) and lengths. "
                    "Error frames are skipped. Use `dyrac monitor --log FILE` to look at a log "
                    "without any bus.",
        epilog="How it differs from `python -m can.player`: the same bus options (-i, -c, -b, "
               "--data-bitrate, --fd, --bus-kwargs; python-can's configuration when not given), "
               "plus the bench's own in-process bus (-i inproc, for tests and lockstep tools in one "
               "process), the DBC's bit rates and per-adapter CAN FD timing, a check that the "
               "log's frames fit the bus (CAN FD frames on a classic bus are refused before "
               "sending), --speed 0 for back-to-back sending, and a warning with the count when "
               "a log is cut short. For the frames' meaning and E2E statistics (CRC, counter, "
               "timeouts per message), replay prints each message's E2E statuses (Profile 5: CRC and "
               "counter, as the bench's receivers check them) for the frames it sent; `dyrac monitor "
               "--log FILE` shows the log in Rerun without any bus.")
    p.add_argument("file", help="log file")
    add_bus(p)
    add_config(p)
    p.add_argument("--speed", type=Range("--speed", float, 0.001, 1000, "times the log's own pace",
                                             zero=True), default=1.0,
                   help="time scale: 2 plays twice as fast; 0 sends back to back (default 1)")
    p.add_argument("--force", action="store_true",
                   help="replay even where live nodes or a master are heard (their frames within "
                        "30 ms): the log's set points would drive them")
    p.add_argument("--classic", dest="fd", action="store_false", default=None, help=argparse.SUPPRESS)
    add_log_identity(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not (args.speed >= 0 and math.isfinite(args.speed)):
        raise UsageError(f"--speed must be a finite number >= 0, got {args.speed:g}")
    cfg = load_bus_settings(args)
    protocol = protocol_from(cfg)
    for line in check_log_identity(args.file, protocol, "replay", args.require_identity):
        print(f"dyrac replay: warning: {line}", file=sys.stderr)
    bc = bus_config(cfg, protocol if cfg["bus"]["fd"] else None)
    delta = cfg["bus"]["max_delta_counter"]
    checks = {c.frame_id: (c.name, E2EReceiver(c.length, c.data_id, delta)) for c in protocol.messages}
    stats: dict[str, dict[str, int]] = {}
    unknown = 0

    def warn(text: str) -> None:
        print(f"dyrac replay: warning: {text}", file=sys.stderr)

    frames = read_log(args.file, warn=warn)
    first = next(frames, None)
    if first is None:
        print(f"dyrac replay: {args.file}: no frames", file=sys.stderr)
        return 0
    if first.is_fd and not bc.fd:
        raise UsageError(f"{args.file}: holds CAN FD frames; the bus is opened classic (--no-fd)")
    with stop_on_signals() as stop:
        bus = open_bus(bc)
        if not args.force:  # live nodes would take the log's set points (or a loop would fight it)
            from ..harness.live import LISTEN_S, describe, traffic_from

            seen = traffic_from(bus, protocol, None)
            if seen:
                bus.shutdown()
                raise UsageError(f"{bc.interface} {bc.channel} is live ({describe(seen)} frames in "
                                 f"{LISTEN_S * 1e3:g} ms): replaying onto live nodes drives them; "
                                 "stop them, or --force")
        sent = skipped = 0
        print(f"dyrac replay: {args.file} onto {bc.interface} {bc.channel}", file=sys.stderr, flush=True)
        try:
            t0_log, t0 = first.timestamp, time.perf_counter()
            for msg in _chain(first, frames):
                if stop.is_set():
                    break
                if msg.is_error_frame:
                    skipped += 1
                    continue
                if msg.is_fd and not bc.fd:
                    raise UsageError(f"{args.file}: CAN FD frame 0x{msg.arbitration_id:X} on a classic "
                                     f"bus (--no-fd), after {sent} frames")
                if args.speed > 0:
                    due = t0 + (msg.timestamp - t0_log) / args.speed
                    delay = due - time.perf_counter()
                    if delay > 0 and stop.wait(delay):
                        break
                out = can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                  is_extended_id=msg.is_extended_id, is_fd=msg.is_fd,
                                  bitrate_switch=msg.bitrate_switch,
                                  error_state_indicator=msg.error_state_indicator,
                                  is_remote_frame=msg.is_remote_frame, dlc=msg.dlc)
                bus.send(out)
                sent += 1
                check = checks.get(msg.arbitration_id)
                if check is None or msg.is_extended_id:
                    unknown += 1
                else:
                    name, rx = check
                    counts = stats.setdefault(name, {})
                    status = rx.check(msg.data).name
                    counts[status] = counts.get(status, 0) + 1
        except KeyboardInterrupt:  # a second signal
            stop.set()
        finally:
            bus.shutdown()
    how = f", {stop.reason}" if stop.is_set() else ""
    print(f"dyrac replay: {sent} frames sent, {skipped} error frames skipped{how}; {unknown} not in "
          f"{protocol.path.name}", file=sys.stderr)
    for name, counts in stats.items():
        bad = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()) if k != "OK")
        print(f"  {name:<17} {sum(counts.values()):>8} frames, E2E OK {counts.get('OK', 0)}"
              f"{', ' + bad if bad else ''}", file=sys.stderr)
    return stop.status


def _chain(first, rest):
    yield first
    yield from rest
