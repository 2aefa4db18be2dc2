"""``dyrac check``: bring-up of the bench bus (interface, nodes, protocol identity)."""

from __future__ import annotations

import argparse
import math

from dyrac.hal.bus import open_bus

from ..harness.bringup import BringUpReport, bring_up
from ..harness.parts import bus_config, protocol_from
from .common import Range, UsageError, add_bus, add_config, load_bus_settings, print_json


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="bring-up: is the bus sane and every node present and compatible?",
                       description="Open the bus, report what the interface exposes of its state, "
                                   "listen for every node's status frames, ask every node for its "
                                   "protocol identity and compare it with the DBC. Sends nothing "
                                   "that changes a node's state. Exit 0 ready, 1 not ready (one line "
                                   "per reason), 2 bad input.")
    add_bus(p)
    add_config(p)
    p.add_argument("--listen", type=Range("--listen", float, 0, 600, "seconds to listen", lo_open=True),
                   default=0.5, metavar="SECONDS",
                   help="how long to listen for status frames, and at most to wait for the "
                        "identities (default 0.5)")
    p.add_argument("--require-identity", action="store_true",
                   help="a node that does not announce its identity makes the bench not ready")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.listen) and 0 < args.listen <= 600):
        raise UsageError(f"--listen must be a number of seconds in (0, 600], got {args.listen:g}")
    cfg = load_bus_settings(args)
    protocol = protocol_from(cfg)
    bc = bus_config(cfg, protocol)
    bus = open_bus(bc)
    try:
        report = bring_up(bus, bc, protocol, cfg["bus"]["max_delta_counter"], listen=args.listen,
                          identify_timeout=max(0.3, args.listen), require_identity=args.require_identity)
    finally:
        bus.shutdown()
    if args.json:
        print_json(report.as_dict())
    else:
        print(render(report))
    return 0 if report.ready else 1


def render(r: BringUpReport) -> str:
    f = r.interface
    lines = [f"dyrac check: {f['interface']} {f['channel']} ({f.get('channel_info') or '-'}), "
             f"DBC {r.dbc} {r.identity}"]
    link = f.get("link") or {}
    parts = [f"protocol {f.get('protocol', '?')}"]
    if f.get("bus_state") is not None:
        parts.append(f"python-can state {f['bus_state']}")
    if "can_state" in link:
        parts.append(f"controller {link['can_state']}")
    if "error_counters" in link:
        parts.append(f"error counters tx {link['error_counters']['tx']} rx {link['error_counters']['rx']}")
    if "bitrate" in link:
        parts.append(f"bit rate {link['bitrate']}" + (f"/{link['data_bitrate']}" if "data_bitrate" in link else ""))
    elif "configured_bitrate" in f:
        parts.append(f"bit rate {f['configured_bitrate']}" +
                     (f"/{f['configured_data_bitrate']}" if "configured_data_bitrate" in f else "") +
                     " (the DBC's, passed to the adapter)")
    if "mtu" in link:
        parts.append(f"mtu {link['mtu']}")
    if "operstate" in link:
        parts.append(f"link {link['operstate']}")
    parts.append(f"{f.get('error_frames', 0)} error frames")
    lines.append("interface: " + ", ".join(parts))
    for name, n in r.nodes.items():
        if not n.present:
            lines.append(f"{name}: absent")
            continue
        if n.cycle_ms is None:
            cyc = "status cycle not measured"
        else:  # the cycle is the median interval; the mean and the max show the machine's stalls
            cyc = (f"status every {n.cycle_ms:.2f} ms (mean {n.cycle_mean_ms:.2f}, max {n.cycle_max_ms:.2f}, "
                   f"DBC {n.dbc_cycle_ms:g})")
        ident = (f"identity {n.identity} firmware {n.firmware_version} "
                 f"{'= DBC' if n.identity_matches else '!= DBC'}") if n.identity else \
            "identity frames fail E2E" if n.refused_identity else "identity not announced"
        lines.append(f"{name}: {n.state} ({'|'.join(n.faults) or 'no faults'}), {cyc}, {ident}")
    for w in r.warnings:
        lines.append(f"warning: {w}")
    for reason in r.reasons:
        lines.append(f"not ready: {reason}")
    lines.append("ready" if r.ready else f"not ready ({len(r.reasons)} reasons)")
    return "\n".join(lines)
