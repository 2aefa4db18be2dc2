"""``dyrac top``: the bus decoded live in the terminal (passive; no display, no Rerun)."""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import threading
import time
from collections import deque
from typing import Callable, Iterable, TextIO

import can

from .common import add_log_identity, check_log_identity, DURATION, Range, UsageError, add_bus, add_config, check_duration, load_bus_settings

#: ANSI: cursor home, erase to the end of the line, erase below, hide / show the cursor
_HOME, _EOL, _BELOW, _HIDE, _SHOW = "\x1b[H", "\x1b[K", "\x1b[J", "\x1b[?25l", "\x1b[?25h"


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("top", help="the bus decoded live in the terminal: rates, E2E, node states",
                       description="Listen to a CAN bus (or read a frame log), never send, and show every "
                                   "message decoded with the DBC: its rate, the E2E status of its frames, "
                                   "its signals (enumerations as labels), the nodes' states and identities, "
                                   "the error counts. Redrawn in place on a terminal (works over ssh); "
                                   "--plain, or a pipe, prints the table every refresh instead. Ends on "
                                   "Ctrl-C/SIGTERM, --duration or the end of the log.")
    add_bus(p)
    p.add_argument("--log", metavar="FILE", help="read a frame log instead of a bus")
    add_config(p)
    p.add_argument("--interval", type=Range("--interval", float, 0.01, 3600, "seconds between refreshes"),
                   default=1.0, metavar="SECONDS",
                   help="refresh every this many seconds (wall time on a bus, capture time in a log; default 1)")
    p.add_argument("--duration", type=DURATION, metavar="SECONDS",
                   help="stop after this long (wall time on a bus, capture time in a log)")
    p.add_argument("--speed", type=Range("--speed", float, 0.001, 1000, "times the log's own pace",
                                             zero=True), default=0.0,
                   help="a log's pace: 1 plays it as recorded, 0 reads it as fast as it can (default)")
    p.add_argument("--plain", action="store_true",
                   help="no redrawing: print the whole table every refresh (the default when stdout is "
                        "not a terminal)")
    p.add_argument("--classic", dest="fd", action="store_false", default=None, help=argparse.SUPPRESS)
    add_log_identity(p)
    p.set_defaults(run=run)


class _Screen:
    """Where the table goes: redrawn in place on a terminal, printed whole otherwise."""

    def __init__(self, out: TextIO, plain: bool) -> None:
        self.out = out
        self.live = not plain
        self.first = True

    def show(self, lines: list[str]) -> None:
        if self.live:
            head = _HIDE + ("\x1b[2J" if self.first else "") + _HOME
            self.out.write(head + "".join(line + _EOL + "\n" for line in lines) + _BELOW)
        else:
            self.out.write(("" if self.first else "\n") + "\n".join(lines) + "\n")
        self.first = False
        self.out.flush()

    def close(self) -> None:
        if self.live and not self.first:
            self.out.write(_SHOW)
            self.out.flush()


def run(args: argparse.Namespace) -> int:
    from dyrac.hal.bus import enlarge_receive_buffer, open_bus
    from dyrac.hal.log import read_log
    from dyrac.telemetry.top import BusTable

    from ..harness.config import load_config
    from ..harness.parts import bus_config, protocol_from
    from dyrac.hal.interrupts import stop_on_signals

    if args.log and (args.interface or args.channel):
        raise UsageError("give either a live bus (-i/-c, or python-can's configuration) or --log FILE, not both")
    if not (math.isfinite(args.interval) and 0.01 <= args.interval <= 3600):
        raise UsageError(f"--interval must be a number of seconds in [0.01, 3600], got {args.interval:g}")
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise UsageError(f"--speed must be a finite number >= 0, got {args.speed:g}")
    if args.duration is not None:
        check_duration(args.duration)
    cfg = load_config(args.config) if args.log else load_bus_settings(args)
    protocol = protocol_from(cfg)
    if args.log:
        for line in check_log_identity(args.log, protocol, "top", args.require_identity):
            print(f"dyrac top: warning: {line}", file=sys.stderr)
    table = BusTable(protocol, max_delta=cfg["bus"]["max_delta_counter"])
    source = f"log {args.log}" if args.log else f"{cfg['bus']['interface']} {cfg['bus']['channel']}"
    title = f"dyrac top: {source}, DBC {protocol.path.name} {protocol.identity}"
    screen = _Screen(sys.stdout, plain=args.plain or not sys.stdout.isatty())

    def show(final: bool = False) -> None:
        # the last refresh of a log may cover a sliver of time: its rates would say little
        if not final or table.last_time - table.window_start >= args.interval / 2 or not table.rates:
            table.refresh()
        width = shutil.get_terminal_size((120, 40)).columns if screen.live else None
        screen.show(table.render(title, width=width, color=screen.live))

    with stop_on_signals() as stop:
        try:
            if args.log:
                frames = read_log(args.log, warn=lambda text: print(f"dyrac top: warning: {text}", file=sys.stderr))
                _from_log(table, frames, stop.is_set, show, args.interval, args.duration, args.speed)
            else:
                bus = open_bus(bus_config(cfg, protocol))
                enlarge_receive_buffer(bus)
                try:
                    _from_bus(table, bus, stop.is_set, show, args.interval, args.duration)
                finally:
                    bus.shutdown()
            show(final=True)
        finally:
            screen.close()
    if stop.is_set():
        print(f"dyrac top: {stop.reason}", file=sys.stderr)
    return stop.status


def _from_log(table, frames: Iterable[can.Message], stopped: Callable[[], bool], show: Callable[[], None],
              interval: float, duration: float | None, speed: float) -> None:
    """A log's frames, a refresh every ``interval`` s of capture time (paced by ``speed``)."""
    t0 = None
    wall0 = time.monotonic()
    next_show = interval
    for msg in frames:
        if stopped():
            return
        if t0 is None:
            t0 = msg.timestamp
        cap = msg.timestamp - t0
        if duration is not None and cap > duration:
            return
        if speed > 0:
            delay = wall0 + cap / speed - time.monotonic()
            if delay > 0:
                time.sleep(min(delay, 0.5))
        while cap >= next_show:
            show()
            next_show += interval
        table.feed(msg)


def _from_bus(table, bus: can.BusABC, stopped: Callable[[], bool], show: Callable[[], None], interval: float,
              duration: float | None, poll: float = 0.05) -> None:
    """A live bus: a reader thread empties the socket; this thread decodes and redraws."""
    queue: deque[can.Message] = deque()
    done = threading.Event()
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            while not done.is_set():
                msg = bus.recv(poll)
                while msg is not None:
                    queue.append(msg)
                    msg = bus.recv(0.0)
        except BaseException as exc:  # reported below
            errors.append(exc)

    th = threading.Thread(target=reader, name="dyrac-top-rx", daemon=True)
    th.start()
    t_end = None if duration is None else time.monotonic() + duration
    next_show = time.monotonic() + interval
    try:
        while not stopped() and th.is_alive():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            n = len(queue)
            for _ in range(n):
                table.feed(queue.popleft())
            if now >= next_show:
                show()
                next_show = now + interval
            elif not n:
                time.sleep(0.01)
    finally:
        done.set()
        th.join(2.0)
        while queue:
            table.feed(queue.popleft())
    if errors:
        raise errors[0]
