"""``dyrac busload``: worst-case bus load from the DBC alone."""

from __future__ import annotations

import argparse
import math

from dyrac.dbc import load_protocol
from dyrac.dbc.busload import bus_load

from .common import BITRATE, DATA_BITRATE, Range, UsageError, print_json


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("busload", help="worst-case bus load computed from the DBC",
                       description="Worst-case load (maximum bit stuffing) of the bus at the "
                                   "messages' cycle times, from the DBC alone.")
    p.add_argument("--dbc", metavar="FILE", help="DBC file (default: the shipped dbc/dyrac.dbc)")
    p.add_argument("--bitrate", type=BITRATE, metavar="BIT/S", help="override the nominal bit rate")
    p.add_argument("--data-bitrate", type=DATA_BITRATE, metavar="BIT/S", help="override the CAN FD data bit rate")
    p.add_argument("--limit", type=Range("--limit", float, 0, 1, "a fraction of the bus", lo_open=True),
                   default=0.5, metavar="FRACTION",
                   help="exit 1 when the load exceeds this (default 0.5)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    for name in ("bitrate", "data_bitrate"):
        v = getattr(args, name)
        if v is not None and v <= 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive")
    if not (args.limit > 0 and math.isfinite(args.limit)):
        raise UsageError(f"--limit must be a positive fraction, got {args.limit:g}")
    protocol = load_protocol(args.dbc, budget=False)  # a load over the budget is reported, not refused
    load = bus_load(protocol, args.bitrate, args.data_bitrate)
    if args.json:
        out = load.as_dict()
        out["dbc"] = str(protocol.path)
        out["limit"] = args.limit
        out["within_limit"] = load.total <= args.limit
        print_json(out)
    else:
        t = load.timing
        kind = (f"CAN FD, {t.bitrate / 1e6:g} Mbit/s arbitration, {t.data_bitrate / 1e6:g} Mbit/s data"
                if t.fd else f"classic CAN, {t.bitrate / 1e6:g} Mbit/s")
        print(f"{protocol.path.name}: {kind}")
        print(f"  {'message':<16} {'id':>6} {'bytes':>5} {'BRS':>4} {'period':>10} {'frame':>9} {'load':>7}")
        for m in load.messages:
            period = "unbounded" if m.period_s is None else f"{m.period_s * 1e3:g} ms" + (
                " ev" if m.kind == "event" else "")
            print(f"  {m.name:<16} 0x{m.frame_id:03X} {m.length:>5} {'yes' if m.brs else 'no':>4} "
                  f"{period:>10} {m.frame_time_s * 1e6:7.1f}us {m.load * 100:6.2f}%")
        print(f"  worst-case load: {load.total * 100:.1f}% (limit {args.limit * 100:g}%)")
        if load.unbounded:
            print(f"  unbounded (no cycle or delay time): {', '.join(load.unbounded)}")
    return 0 if load.total <= args.limit and not load.unbounded else 1
