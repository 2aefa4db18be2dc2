"""``dyrac sim-ecu``: the simulated nodes as a stand-alone process on a CAN bus."""

from __future__ import annotations

import argparse
import math
import sys

from dyrac.hal.bus import enlarge_receive_buffer, open_bus
from dyrac.hal.endpoint import Endpoint
from dyrac.sim_ecu.node import SimNode
from dyrac.sim_ecu.operators import PROFILES
from dyrac.sim_ecu.runner import RunnerSettings, run_nodes

from ..harness.parts import (actuator_node, bus_config, handle_node, make_operator_from,
                             protocol_from)
from .common import DURATION, Range, UsageError, add_bus, add_config, check_duration, load_bus_settings
from dyrac.hal.interrupts import stop_on_signals

#: s a node process has to end after SIGINT/SIGTERM/SIGHUP; past it the process ends with status 1
#: and every thread's stack on stderr, so a node never stays on a bus its master has left
EXIT_GRACE = 10.0


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim-ecu", help="serve simulated nodes on a CAN bus until stopped",
                       description="Run the simulated Dyrac ECU and/or the simulated handle device "
                                   "on a CAN channel, as the real firmware nodes would be. Runs "
                                   "until SIGINT/SIGTERM or for --duration seconds.")
    add_bus(p)
    add_config(p)
    p.add_argument("--node", choices=("all", "actuator", "handle"), default="all",
                   help="which simulated node(s) to run (default all)")
    p.add_argument("--operator", choices=tuple(PROFILES),
                   help="operator moving the simulated handle (default: the configuration's, step)")
    p.add_argument("--duration", type=DURATION, metavar="SECONDS", help="stop after this long")
    p.add_argument("--sync-timeout", type=Range("--sync-timeout", float, 0.001, 3600,
                                                  "seconds an ENABLED node waits for SYNC"),
                   default=RunnerSettings.sync_timeout,
                   metavar="SECONDS", help="ENABLED node without SYNC this long -> FAULT "
                   f"(default {RunnerSettings.sync_timeout:g}; at most the safety envelope's "
                   "timing.watchdog_timeout, 0.01 s, unless --relaxed-timing)")
    p.add_argument("--relaxed-timing", action="store_true",
                   help="on a bus without hardware (inproc, virtual, unixcan, a vcan) only: allow "
                   "--sync-timeout and the configured watchdogs up to the envelope's "
                   "override.watchdog_timeout (5 s), for tests on a loaded machine "
                   "(safety.relaxed_timing = true)")
    p.set_defaults(run=run)


def check_sync_timeout(value: float, cfg: dict) -> None:
    """``--sync-timeout`` within the safety envelope (one line, exit 2, otherwise).

    At most ``timing.watchdog_timeout``; with ``safety.relaxed_timing`` on a bus
    that reaches no hardware, at most ``override.watchdog_timeout`` (as the C
    node's ``--relaxed-timing``).
    """
    from dyrac.harness.parts import check_relaxable

    check_relaxable("--sync-timeout", value, "timing.watchdog_timeout", "override.watchdog_timeout",
                    cfg, switch="--relaxed-timing", error=UsageError, sep=" ", hint=True)


def run(args: argparse.Namespace) -> int:
    if args.duration is not None:
        check_duration(args.duration)
    if not (args.sync_timeout > 0 and math.isfinite(args.sync_timeout)):
        raise UsageError(f"--sync-timeout must be a positive number of seconds, got {args.sync_timeout:g}")
    if args.operator and args.node == "actuator":
        raise UsageError("--operator moves the handle; it does not apply to --node actuator")
    cfg = load_bus_settings(args, {"safety.relaxed_timing": True} if args.relaxed_timing else None)
    check_sync_timeout(args.sync_timeout, cfg)
    protocol = protocol_from(cfg)
    bc = bus_config(cfg, protocol)
    delta = cfg["bus"]["max_delta_counter"]
    buses = []
    nodes: dict[str, SimNode] = {}
    try:
        if args.node in ("all", "actuator"):
            buses.append(open_bus(bc))
            nodes["actuator"] = actuator_node(Endpoint(buses[-1], delta), protocol, cfg)
        if args.node in ("all", "handle"):
            buses.append(open_bus(bc))
            nodes["handle"] = handle_node(Endpoint(buses[-1], delta), protocol, cfg,
                                          make_operator_from(cfg))
        for n in nodes.values():
            n.endpoint.install_filters()
            enlarge_receive_buffer(n.endpoint.bus)  # no frame dropped while the node starts
        with stop_on_signals(grace=EXIT_GRACE) as stop:
            print(f"dyrac sim-ecu: {', '.join(nodes)} on {bc.interface} {bc.channel}", file=sys.stderr,
                  flush=True)
            errors = run_nodes(nodes, RunnerSettings(sync_timeout=args.sync_timeout), args.duration,
                               stop)  # type: ignore[arg-type]  # a Stop is an Event enough
    finally:
        for b in buses:
            b.shutdown()
    for line in errors:
        print(f"dyrac sim-ecu: {line}", file=sys.stderr)
    for name, n in nodes.items():
        print(f"dyrac sim-ecu: {name} ended {n.state.name} at cycle {n.cycle}, "
              f"{n.endpoint.refused()} frames refused", file=sys.stderr)
    if stop.reason is not None:  # a signal (the end of --duration sets the flag too, silently)
        print(f"dyrac sim-ecu: {stop.reason}", file=sys.stderr)
        return stop.status
    return 1 if errors else 0
