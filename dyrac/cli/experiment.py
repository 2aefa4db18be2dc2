"""``dyrac experiment``: run the paper's study, simulated (default) or on the bench with a person."""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from dyrac.telemetry.sinks import rerun_off

from ..harness.config import ConfigError, load_config
from ..harness.parts import protocol_from
from .common import Range, UsageError, add_bus, add_config, load_bus_settings, need_rerun_if_asked, print_json, seed_arg
from dyrac.hal.interrupts import stop_on_signals
from .outputs import Output, add_force, check_outputs

DEFAULT_OUT = "out/experiment"
PHASE_ALIASES = {"familiarization": "familiarization", "fam": "familiarization", "I": "familiarization",
                 "training": "training", "train": "training", "II": "training",
                 "reference": "reference", "ref": "reference", "III": "reference",
                 "task_switch": "task_switch", "switch": "task_switch", "IV": "task_switch"}


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment", help="run the paper's study (simulated participants, or --bench with a person)",
        description="Run the study protocol (experiment/domain/study_protocol.toml): familiarization, training, "
                    "reference and task-switch phases of precision and dynamic blocks under high, "
                    "low and self-adapting impedance, with the measures computed on the fly. By "
                    "default synthetic participants run in lockstep simulation; --bench runs one "
                    "participant's session on a CAN bus with a person on the handle. Writes "
                    "OUT/trials.csv (one row per trial) and OUT/traces/; a second run with the "
                    "same OUT resumes where the first stopped.")
    add_config(p)
    p.add_argument("--protocol", metavar="FILE", help="TOML file over the shipped protocol")
    p.add_argument("--out", metavar="DIR", default=DEFAULT_OUT,
                   help=f"study folder (default {DEFAULT_OUT}; created; resumed if it holds this study)")
    p.add_argument("--participants", type=Range("--participants", int, 1, 10_000, "a number of participants"),
                   metavar="N",
                   help="simulate participants 1..N (default: the protocol's, 24)")
    p.add_argument("--seed", type=seed_arg, default=1, metavar="S",
                   help="seed of the synthetic participants and their trials (default 1)")
    p.add_argument("--phases", metavar="LIST", default="all",
                   help="comma-separated phases to run: familiarization, training, reference, "
                        "task_switch (or I, II, III, IV; default all)")
    p.add_argument("--trials-per-block", type=Range("--trials-per-block", int, 1, 1000, "trials per block"),
                   metavar="N",
                   help="run only the first N trials of every block (quick studies; even N keeps "
                        "the counted precision pairs whole)")
    p.add_argument("--jobs", type=Range("--jobs", int, 1, 256, "worker processes"), default=1, metavar="N",
                   help="simulate participants in N processes (default 1; results are the same)")
    p.add_argument("--bus", action="store_true",
                   help="simulate every block on the in-process CAN bus (frames, E2E, simulated "
                        "nodes) instead of the batch simulator; the trials are the same (the "
                        "Rerun options imply it)")
    p.add_argument("--batch-width", type=Range("--batch-width", int, 1, 4096, "participants side by side"),
                   default=64, metavar="N",
                   help="participants simulated side by side per process by the batch simulator "
                        "(default 64)")
    p.add_argument("--no-traces", action="store_true", help="do not write OUT/traces/")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    add_force(p)
    g = p.add_argument_group("bench (a person on the real handle)")
    g.add_argument("--bench", action="store_true",
                   help="run on a CAN bus in real time, a person on the handle, a prompt before "
                        "each block")
    g.add_argument("--participant", type=Range("--participant", int, 1, 10_000, "a participant's number"),
                   metavar="P",
                   help="with --bench: the participant (1-based) whose plan to run")
    add_bus(p)
    t = p.add_argument_group("telemetry (Rerun task view per block; one process)")
    t.add_argument("--viewer", action="store_true",
                   help="show each block live in a Rerun viewer (spawned, or the one on port 9876)")
    t.add_argument("--connect", metavar="URL", nargs="?", const="default",
                   help="stream each block to a Rerun viewer already running")
    t.add_argument("--rrd", metavar="DIR",
                   help="write one Rerun recording per block into DIR (P01_reference_b1_PR.rrd, ...)")
    p.set_defaults(run=run)


def parse_phases(text: str) -> tuple[str, ...]:
    from dyrac.experiment.domain.study_protocol import PHASES

    if text.strip().lower() == "all":
        return PHASES
    out = []
    for part in (x.strip() for x in text.split(",")):
        if not part:
            continue
        name = PHASE_ALIASES.get(part, PHASE_ALIASES.get(part.lower()))
        if name is None:
            raise UsageError(f"--phases: unknown phase {part!r} (choose from {', '.join(PHASES)})")
        if name not in out:
            out.append(name)
    if not out:
        raise UsageError("--phases: no phase given")
    return tuple(p for p in PHASES if p in out)


def _telemetry_factory(args: argparse.Namespace, realtime: bool) -> Any:
    from dyrac.telemetry.sinks import rerun_off

    if not (args.viewer or args.connect or args.rrd) or rerun_off():
        return None
    from pathlib import Path

    from dyrac.telemetry.sinks import DEFAULT_URL, Sinks, recording_name
    from dyrac.telemetry.session import RunTelemetry

    connect = DEFAULT_URL if args.connect == "default" else args.connect
    rdir = Path(args.rrd) if args.rrd else None
    if rdir is not None:
        rdir.mkdir(parents=True, exist_ok=True)
    live = bool(args.viewer or connect)

    def make(participant: int, spec: Any) -> Any:
        rrd = rdir / f"P{participant:02d}_{spec.key}.rrd" if rdir is not None else None
        interval = 0.25 if (realtime or live) else None
        name = recording_name("experiment", "bench" if args.bench else "simulated",
                              f"participant P{participant:02d}", f"{spec.phase} block {spec.block}",
                              f"condition {spec.condition} (mode {spec.mode})")
        return RunTelemetry(Sinks(rrd=rrd, viewer=args.viewer, connect=connect), interval, name=name)

    return make


def run(args: argparse.Namespace) -> int:
    from dyrac.experiment.domain.study_protocol import load_study_protocol
    from dyrac.experiment.domain.store import StudyMismatch
    from dyrac.experiment.runs.study import StudyOptions, run_simulated_study

    protocol = load_study_protocol(args.protocol)
    phases = parse_phases(args.phases)
    if args.trials_per_block is not None and args.trials_per_block < 1:
        raise UsageError(f"--trials-per-block must be at least 1, got {args.trials_per_block}")
    if args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    if not 1 <= args.batch_width <= 4096:
        raise UsageError(f"--batch-width must be 1 to 4096, got {args.batch_width}")
    traces = not args.no_traces
    telemetry_wanted = bool(args.viewer or args.connect or args.rrd) and not rerun_off()
    need_rerun_if_asked(args)
    check_outputs([Output("--out", args.out, "study", folder=True),
                   Output("--rrd", args.rrd, "recordings", folder=True)],
                  [("configuration", args.config), ("protocol", args.protocol),
                   ("shipped protocol", _shipped_protocol())], args.force)
    if args.bench:
        return _run_bench(args, protocol, phases, traces)
    if args.participant is not None or args.interface or args.channel or args.bus_kwargs \
            or args.bitrate or args.data_bitrate or args.fd is not None:
        raise UsageError("--participant and the bus options (-i, -c, ...) go with --bench")
    n = args.participants if args.participants is not None else protocol.table("study")["participants"]
    if n < 1:
        raise UsageError(f"--participants must be at least 1, got {n}")
    if telemetry_wanted and args.jobs != 1:
        raise UsageError("the Rerun options need --jobs 1")
    cfg = load_config(args.config)
    protocol_from(cfg)  # the settings against the DBC, before the study folder is touched
    if cfg["bus"]["interface"] not in ("inproc", "virtual"):
        raise ConfigError(f"bus.interface: a simulated study runs on inproc or virtual, not "
                          f"{cfg['bus']['interface']!r} (use --bench for a real bus)")
    options = StudyOptions(participants=tuple(range(1, n + 1)), seed=args.seed, phases=phases,
                           trials_per_block=args.trials_per_block, traces=traces, jobs=args.jobs,
                           engine="bus" if (args.bus or telemetry_wanted) else "batch",
                           batch_width=args.batch_width)

    with stop_on_signals(raise_=True) as stop:  # finished blocks are on disk: run again to resume
        try:
            summary = run_simulated_study(args.out, cfg, protocol, options, progress=not args.quiet,
                                          telemetry=_telemetry_factory(args, realtime=False))
        except StudyMismatch as exc:
            raise UsageError(str(exc)) from None
    from dyrac.experiment.simulation.batch import ENGINES

    result = {"out": args.out, "engine": options.engine,
              "batch_engine": ENGINES[0] if options.engine == "batch" else None,
              "participants": n, "seed": args.seed, "phases": list(phases),
              "blocks_run": summary.blocks_run, "blocks_skipped": summary.blocks_skipped,
              "trials": summary.trials, "sim_time_s": round(summary.sim_time_s, 3),
              "wall_time_s": round(summary.wall_time_s, 3),
              "realtime_factor": round(summary.realtime_factor, 2) if summary.wall_time_s else None,
              "interrupted": summary.interrupted, "stop_reason": stop.reason,
              "halted": [{"block": block, "reason": reason} for block, reason in summary.halted],
              "blocks_not_run": summary.blocks_not_run}
    if summary.interrupted:
        print(f"dyrac experiment: {stop.reason or 'interrupted'}: {summary.blocks_run} blocks "
              f"finished and kept in {args.out}; run the same command again to resume",
              file=sys.stderr)
    if args.json:
        print_json(result)
    else:
        done = f", {summary.blocks_skipped} already done" if summary.blocks_skipped else ""
        ran = summary.wall_time_s > 0 and summary.blocks_run
        speed = f" ({summary.realtime_factor:.1f}x real time)" if ran else ""
        print(f"{summary.blocks_run} blocks, {summary.trials} trials{done}: "
              f"{summary.sim_time_s:.0f} s of bench time in {summary.wall_time_s:.1f} s{speed}; "
              f"trials in {args.out}/trials.csv (analyze with: dyrac analyze {args.out})")
    for block, reason in summary.halted:  # on stderr too under --json: never only in a file
        print(f"dyrac experiment: {block} halted: {reason}; its trials are not in trials.csv",
              file=sys.stderr)
    if summary.halted:
        print(f"dyrac experiment: {len(summary.halted)} blocks halted (blocks.csv: halted); their "
              f"participants' {summary.blocks_not_run} later blocks not run", file=sys.stderr)
    if summary.interrupted:
        return stop.status or 130
    return 1 if summary.halted else 0


def _shipped_protocol() -> Any:
    from dyrac.experiment.domain.study_protocol import STUDY_PROTOCOL_PATH

    return STUDY_PROTOCOL_PATH


def _run_bench(args: argparse.Namespace, protocol: Any, phases: tuple[str, ...], traces: bool) -> int:
    from dyrac.experiment.runs.lab_session import run_lab_session
    from dyrac.experiment.runs.display import ConsoleListener
    from dyrac.experiment.domain.store import StudyMismatch
    from dyrac.experiment.runs.study import StudyOptions

    if args.participant is None or args.participant < 1:
        raise UsageError("--bench needs --participant P (1-based)")
    if args.bus:
        raise UsageError("--bus is for simulated studies (--bench always runs on the bus)")
    if args.participants is not None or args.jobs != 1:
        raise UsageError("--participants and --jobs are for simulated studies; --bench runs "
                         "one --participant")
    cfg = load_bus_settings(args)
    if cfg["bus"]["interface"] == "inproc":
        raise UsageError("--bench runs on a CAN bus (socketcan, virtual, ...), not inproc")
    protocol_from(cfg)
    options = StudyOptions(participants=(args.participant,), seed=args.seed, phases=phases,
                           trials_per_block=args.trials_per_block, traces=traces)
    # a signal at a prompt ends the session there; during a block the session's own
    # handlers halt the loop into its safe state first (the block's trials are kept)
    with stop_on_signals(raise_=True) as stop:
        try:
            s = run_lab_session(args.out, cfg, protocol, args.participant, options,
                                listeners=[ConsoleListener()],
                                telemetry=_telemetry_factory(args, realtime=True))
        except StudyMismatch as exc:
            raise UsageError(str(exc)) from None
        except EOFError:
            print("dyrac experiment: no more input: session ended", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            s = None
    if s is None:
        reason = stop.reason or "interrupted"
        print(f"dyrac experiment: {reason} at a prompt; trials in {args.out}/trials.csv",
              file=sys.stderr)
        if args.json:
            print_json({"out": args.out, "participant": args.participant, "interrupted": True,
                        "stop_reason": reason})
        return stop.status or 130
    status = 128 + s.signal if s.signal else (130 if s.interrupted else (1 if s.halted else 0))
    stopped = f"interrupted ({signal.Signals(s.signal).name})" if s.signal else (
        "interrupted" if s.interrupted else None)
    if s.halted is not None:
        stopped = stopped or s.halted[1]
    halted = None if s.halted is None else {"block": s.halted[0], "reason": s.halted[1]}
    if args.json:
        print_json({"out": args.out, "participant": args.participant, "blocks_run": s.blocks_run,
                    "blocks_skipped": s.blocks_skipped, "trials": s.trials,
                    "interrupted": s.interrupted, "stop_reason": stopped, "halted": halted,
                    "quit": s.quit})
    else:
        print(f"participant {args.participant}: {s.blocks_run} blocks, {s.trials} trials this session"
              f"{', interrupted' if s.interrupted else ''}{', halted' if s.halted else ''}; "
              f"trials in {args.out}/trials.csv")
    if s.halted is not None:  # on stderr too under --json
        print(f"dyrac experiment: {s.halted[0]} halted: {s.halted[1]}; the trials before the halt "
              "are kept, run again to go on with the block", file=sys.stderr)
    return status
