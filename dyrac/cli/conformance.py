"""``dyrac conformance``: the black-box test suite of one node over the bus."""

from __future__ import annotations

import argparse
import math
import sys

from dyrac.conformance import NodeSilent, Suite, SuiteSettings, Tester, TesterSettings
from dyrac.conformance.report import as_json, conforms, junit, text, write_junit
from dyrac.hal.bus import BusError, open_bus

from ..harness.config import load_config
from ..harness.parts import bus_config, protocol_from
from .common import Range, UsageError, add_bus, add_config, bus_options, load_bus_settings, print_json
from .outputs import Output, add_force, check_outputs


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("conformance", help="test one node (firmware or simulated) against the protocol",
                       description="Drive one node over the bus as the loop would and as faults would, "
                                   "and judge what it sends back: lifecycle table, status cycle, "
                                   "answers to SYNC, watchdog, SYNC supervision and the idle heartbeat (time "
                                   "without SYNC), E2E, set-point ranges, safe state, boot, "
                                   "identity. Exit 0 when every check passes, 1 otherwise; a check of a "
                                   "SHOULD that fails is a warning (WARN), not a failure. "
                                   "The node must be free to move (no hand on the handle).")
    p.add_argument("--node", required=True, choices=("actuator", "handle"), help="the node under test")
    add_bus(p)
    add_config(p)
    p.add_argument("--sim", action="store_true",
                   help="test the simulated node in this process (lockstep) instead of a bus")
    p.add_argument("--mutant", metavar="NAME", help="with --sim: a deliberately broken simulated node "
                   "(--mutants lists them)")
    p.add_argument("--mutants", action="store_true",
                   help="run the suite against every mutant of --node's kind and print which check "
                        "killed each (exit 0 when all were killed)")
    p.add_argument("--clock", choices=("realtime", "lockstep"),
                   help="realtime: SYNC every period of wall time (default on a bus); lockstep: each "
                        "SYNC waits for the node's answer (default with --sim; the vcan guest)")
    p.add_argument("--deadline", type=float, metavar="SECONDS",
                   help="realtime: the answer window after SYNC for the node's state frames; "
                        "lockstep: how long a node may send none of them before it is silent "
                        "(default: the configuration's loop.read_timeout_realtime / _lockstep)")
    p.add_argument("--watchdog-timeout", type=float, metavar="SECONDS",
                   help="the node's stated set-point timeout, judged as given: at least two SYNC "
                        "periods and at most the safety envelope's timing.watchdog_timeout (10 ms) "
                        "(default: the configuration's actuator/handle.watchdog_timeout)")
    p.add_argument("--safe-stiffness", type=float, metavar="N.m/rad",
                   help="the actuator's stated safe stiffness, judged as given: above 0 and at most "
                        "the safety envelope's actuator.soft_stiffness (10 N m/rad) (default: "
                        "actuator.safe_stiffness)")
    p.add_argument("--sync-timeout", type=Range("--sync-timeout", float, 0.001, 3600,
                                                  "the node's stated SYNC timeout in seconds"), metavar="SECONDS",
                   help="the node's stated SYNC timeout (SYNC supervision, the idle heartbeat's start), "
                        "judged as given: at most the safety envelope's timing.watchdog_timeout (10 ms; "
                        "the default), up to override.watchdog_timeout (5 s) with --relaxed-timing")
    p.add_argument("--relaxed-timing", action="store_true",
                   help="on a bus without hardware (virtual, unixcan, a vcan) only: a node started with "
                        "its own --relaxed-timing may state a --sync-timeout up to 5 s")
    p.add_argument("--timing-slack", type=Range("--timing-slack", float, 0, 60,
                                                  "seconds the node's timing without SYNC may be off"),
                   metavar="SECONDS",
                   help="over a bus: how far, in wall time, SYNC supervision and the idle heartbeat may "
                        "be off on this machine (default: 2 SYNC periods in real time, 0.05 s in "
                        "lockstep); a kernel that is not real time (a guest's) needs seconds. With --sim "
                        "there is none: the suite owns the node's clock")
    p.add_argument("--watch-boot", type=Range("--watch-boot", float, 0.1, 3600,
                                                "seconds to wait for the node's first frame"), metavar="SECONDS",
                   help="over a bus: listen first, then say when to power on (or start) the node, and "
                        "wait up to SECONDS for its first frame, so that the boot checks run (without it "
                        "they are reported as not run; --sim always watches the boot)")
    p.add_argument("--launch", metavar="COMMAND",
                   help="over a bus: start the node with COMMAND (split as a shell would, run without "
                        "one) once the suite listens, so that the boot checks run, and stop it (SIGTERM) "
                        "when the suite ends; waits --watch-boot s (default 30) for its first frame")
    p.add_argument("--junit", metavar="FILE.xml", help="write the results as JUnit XML")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    p.set_defaults(run=run)


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"--{name} must be a positive number, got {value:g}")


def _check_output(args: argparse.Namespace) -> None:
    """``--junit`` through the one door: never the configuration, a shipped file, or a file
    that is not a JUnit report of this command (unless ``--force``)."""
    check_outputs([Output("--junit", args.junit, "junit")], [("configuration", args.config)],
                  args.force)


def _within_envelope(args: argparse.Namespace) -> None:
    """A node's stated figures may only be stricter than the protocol's, and are bounded."""
    from dyrac.dbc.envelope import load_envelope

    env = load_envelope()
    if args.watchdog_timeout is not None:
        if args.watchdog_timeout > env.timing_watchdog_timeout:
            raise UsageError(f"--watchdog-timeout {args.watchdog_timeout:g} is beyond "
                             f"{env.figure('timing.watchdog_timeout')}: a node's watchdog may only be faster")
        if args.watchdog_timeout < 0.002:
            raise UsageError(f"--watchdog-timeout {args.watchdog_timeout:g} is less than two SYNC periods (0.002 s)")
    if args.safe_stiffness is not None and args.safe_stiffness > env.actuator_soft_stiffness:
        raise UsageError(f"--safe-stiffness {args.safe_stiffness:g} is beyond "
                         f"{env.figure('actuator.soft_stiffness')}: a safe state may only be softer")


def run(args: argparse.Namespace) -> int:
    for name in ("deadline", "watchdog_timeout", "safe_stiffness"):
        _positive(name.replace("_", "-"), getattr(args, name))
    _within_envelope(args)
    _check_output(args)
    simulated = args.sim or args.mutants
    given = bus_options(args)
    if simulated and (given.interface or given.channel):
        raise UsageError(f"{'--sim' if args.sim else '--mutants'} tests simulated nodes in this "
                         "process; it takes no --interface or --channel")
    if args.mutant and not args.sim:
        raise UsageError("--mutant needs --sim")
    if simulated and (args.watch_boot is not None or args.launch is not None):
        raise UsageError("--sim builds the node and watches its boot itself; "
                         f"{'--launch' if args.launch is not None else '--watch-boot'} is for a bus")
    launch = None
    if args.launch is not None:
        import shlex

        try:
            launch = shlex.split(args.launch)
        except ValueError as exc:
            raise UsageError(f"--launch: {exc}") from None
        if not launch:
            raise UsageError("--launch needs a command")
    if simulated and args.timing_slack is not None:
        raise UsageError("--sim owns the node's own clock: it takes no --timing-slack")
    relaxed = {"safety.relaxed_timing": True} if args.relaxed_timing else None
    if simulated:
        cfg = load_config(args.config, relaxed)
    else:  # the bus as every bus command chooses it: -i/-c, --config's [bus], python-can's configuration
        try:
            cfg = load_bus_settings(args, relaxed)
        except BusError as exc:
            if str(exc).startswith("no CAN interface"):
                raise UsageError(f"{exc}; or test the simulated node with --sim") from None
            raise
    if args.sync_timeout is not None:
        from .sim_ecu import check_sync_timeout

        check_sync_timeout(args.sync_timeout, cfg)
    from dyrac.conformance.mutants import BY_NAME, MUTANTS

    if args.mutants:
        return _mutants(args, cfg, tuple(m for m in MUTANTS if m.node == args.node))
    mutant = None
    if args.mutant:
        mutant = BY_NAME.get(args.mutant)
        if mutant is None or mutant.node != args.node:
            names = ", ".join(m.name for m in MUTANTS if m.node == args.node)
            raise UsageError(f"unknown {args.node} mutant {args.mutant!r} (choose from {names})")
    clock = args.clock or ("lockstep" if args.sim else "realtime")
    if args.sim and clock == "realtime":
        raise UsageError("--sim runs in lockstep (the node in this process steps when serviced)")
    lp = cfg["loop"]
    deadline = args.deadline or (lp["read_timeout_realtime"] if clock == "realtime" else lp["read_timeout_lockstep"])
    node_cfg = cfg[args.node]
    settings = SuiteSettings(
        watchdog_timeout=args.watchdog_timeout or node_cfg["watchdog_timeout"],
        safe_stiffness=args.safe_stiffness or cfg["actuator"]["safe_stiffness"],
        sync_timeout=args.sync_timeout or SuiteSettings.sync_timeout)
    tset = TesterSettings(clock=clock, deadline=deadline, max_delta=cfg["bus"]["max_delta_counter"],
                          boot_wait=args.watch_boot or (30.0 if launch else 0.0), allowance=args.timing_slack)
    protocol = protocol_from(cfg)
    target = bus = node_proc = None
    if args.sim:
        from dyrac.conformance.sim import SimTarget

        target = SimTarget(args.node, cfg, mutant, powered=False)
        tester = Tester(target.protocol, target.tester_bus, args.node, tset, harness=target)
        where = f"simulated {args.node}" + (f" (mutant {mutant.name})" if mutant else "") + " in this process"
    else:
        bc = bus_config(cfg, protocol)
        bus = open_bus(bc)
        where = f"{args.node} on {bc.interface} {bc.channel}"
        power_on = None
        if launch is not None:
            def power_on() -> None:
                import subprocess

                nonlocal node_proc
                try:  # its output goes to stderr (file descriptor 2): stdout stays the suite's (--json)
                    node_proc = subprocess.Popen(launch, stdin=subprocess.DEVNULL, stdout=2)
                except OSError as exc:
                    raise UsageError(f"--launch: cannot start {launch[0]}: {exc.strerror or exc}") from None
        elif args.watch_boot is not None:
            def power_on() -> None:
                print(f"dyrac conformance: listening on {bc.interface} {bc.channel}: power on (or start) the "
                      f"{args.node} now; waiting up to {args.watch_boot:g} s for its first frame",
                      file=sys.stderr, flush=True)
        tester = Tester(protocol, bus, args.node, tset, power_on=power_on)
    suite = Suite(tester, settings)
    try:  # SIGINT/SIGTERM raise KeyboardInterrupt here (dyrac.cli.main): the node is still left DISABLED
        results = suite.run_all()
    finally:
        try:
            suite.leave()
        except (NodeSilent, Exception):  # best effort: the node is left DISABLED when it answers
            pass
        if node_proc is not None:
            _stop(node_proc)
        if target is not None:
            target.close()
        if bus is not None:
            bus.shutdown()
    if clock == "realtime":
        window = f"answer window {deadline * 1e3:g} ms"
    elif args.sim:
        window = "answers while the node is serviced"
    else:
        window = f"every answer awaited (a node silent for {deadline:g} s is gone)"
    title = (f"dyrac conformance: {where}, {clock}, {window}, "
             f"DBC {protocol.path.name} {protocol.identity}")
    if args.junit:
        write_junit(args.junit, junit(results, f"conformance.{args.node}"))
    if args.json:
        print_json({"node": args.node, "where": where, "clock": clock, "deadline_s": deadline,
                    "passed": conforms(results),
                    "checks": [as_json(r) for r in results]})
    else:
        print(text(results, title))
    return 0 if conforms(results) else 1


def _stop(proc) -> None:
    """End a node ``--launch`` started: SIGTERM, then SIGKILL after 5 s."""
    import subprocess

    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _mutants(args: argparse.Namespace, cfg: dict, mutants: tuple) -> int:
    from dyrac.conformance.sim import mutation_table

    rows = mutation_table(cfg, mutants)
    killed = sum(r["killed"] for r in rows)
    if args.json:
        print_json({"killed": killed, "total": len(rows), "mutants": rows})
    else:
        print(f"dyrac conformance: mutation score {killed}/{len(rows)} ({args.node})")
        for r in rows:
            by = r["meant"] if r["killed"] else "-"
            print(f"{'killed  ' if r['killed'] else 'SURVIVED'}  {r['mutant']:<24} {r['defect']:<48} by {by!r} "
                  f"({len(r['failed'])} checks failed)")
    if args.junit:
        from dyrac.conformance.suite import CheckResult

        res = [CheckResult(f"mutant: {r['mutant']} ({r['defect']})", r["killed"],
                           f"failed: {'; '.join(r['failed']) or 'nothing'}",
                           f"the check meant for it ({r['meant']}) passed") for r in rows]
        write_junit(args.junit, junit(res, f"conformance.mutants.{args.node}"))
    return 0 if killed == len(rows) else 1
