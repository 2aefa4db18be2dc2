"""``dyrac sweep``: impedance laws x synthetic participants x both tasks, on the batch simulator."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..hal.interrupts import stop_on_signals
from ..harness.config import load_config
from .common import Range, UsageError, add_config, print_json, seed_arg
from .outputs import Output, add_force, check_outputs

DEFAULT_OUT = "out/sweep"
#: the first sweep when no --grid or --search is given
DEFAULT_GRID = ("stiffness_cutoff_hz=10,20", "hold_decay=0.15,0.3,0.6")


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep", help="sweep impedance laws and the stiffness motor's bandwidth over the "
                      "synthetic participants and both tasks",
        description="Run a grid (--grid) or a random search (--search with --range) over the "
                    "impedance law's parameters (a, v_min, v_max, k_min, hold_decay) and the "
                    "stiffness motor's bandwidth (stiffness_cutoff_hz), for the laws of --law, "
                    "with the paper's law and the fixed H and L always included; every point runs "
                    "each participant's reference PA and DA blocks on the batch simulator. Writes "
                    "OUT/points.csv, OUT/pareto.png, OUT/units.csv and OUT/laws/*.toml (each "
                    "point as a configuration for dyrac run --config); the same command resumes. "
                    f"Default grid: {' '.join('--grid ' + g for g in DEFAULT_GRID)}.")
    add_config(p)
    p.add_argument("--protocol", metavar="FILE", help="TOML file over the shipped study protocol")
    p.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"sweep folder (default {DEFAULT_OUT})")
    p.add_argument("--law", default="exponential,peak_hold", metavar="LIST",
                   help="adaptive laws to sweep: exponential, peak_hold (default both)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="values of one key (repeatable); keys: a, v_min, v_max, k_min, hold_decay, "
                        "stiffness_cutoff_hz")
    p.add_argument("--search", type=Range("--search", int, 1, 100_000, "random points per law"), metavar="N", help="N random points per law within the --range's")
    p.add_argument("--range", action="append", default=[], metavar="KEY=LO:HI",
                   help="with --search: the range of one key (repeatable)")
    p.add_argument("--participants", type=Range("--participants", int, 1, 10_000, "a number of participants"),
                   default=24, metavar="N",
                   help="synthetic participants 1..N (default 24, the paper's)")
    p.add_argument("--trials", type=Range("--trials", int, 2, 1000, "trials per block"), default=10, metavar="N", help="trials per block (default 10)")
    p.add_argument("--seed", type=seed_arg, default=1, metavar="S", help="participants' seed (default 1)")
    p.add_argument("--jobs", type=Range("--jobs", int, 1, 256, "worker processes"), default=2, metavar="N", help="local worker processes (default 2)")
    p.add_argument("--batch-width", type=Range("--batch-width", int, 1, 4096, "units side by side"),
                   default=64, metavar="N",
                   help="units simulated side by side in a batch (default 64)")
    p.add_argument("--chunk", type=Range("--chunk", int, 1, 100_000, "units per task"), default=32, metavar="N",
                   help="units per task handed to a worker (default 32)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://10.0.0.5:8786 (needs the "
                        "'cluster' extra; workers need this package installed)")
    p.add_argument("--training", action="store_true",
                   help="participants learn: each unit first runs the task's training block of the "
                        "adaptive condition with the point's law, learning from the score, then the "
                        "counted block (about three times the work)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    add_force(p)
    p.set_defaults(run=run)


def _points(args: argparse.Namespace) -> list[Any]:
    from dyrac.experiment.runs.sweep import SWEEP_LAWS, grid_points, parse_range, parse_values, search_points

    laws = [x.strip() for x in args.law.split(",") if x.strip()]
    bad = [x for x in laws if x not in SWEEP_LAWS]
    if bad or not laws:
        raise UsageError(f"--law: unknown law {bad[0] if bad else args.law!r} "
                         f"(choose from {', '.join(SWEEP_LAWS)})")
    if args.search is not None:
        if args.grid:
            raise UsageError("--grid and --search exclude each other")
        if args.search < 1:
            raise UsageError(f"--search must be at least 1, got {args.search}")
        if not args.range:
            raise UsageError("--search needs at least one --range KEY=LO:HI")
        ranges = {}
        for text in args.range:
            k, lo, hi = parse_range(text)
            ranges[k] = (lo, hi)
        return search_points(ranges, args.search, args.seed, laws)
    if args.range:
        raise UsageError("--range goes with --search")
    grid: dict[str, list[float]] = {}
    for text in args.grid or DEFAULT_GRID:
        k, vals = parse_values(text)
        if k in grid:
            raise UsageError(f"--grid: {k} given twice")
        grid[k] = vals
    return grid_points(grid, laws)


def run(args: argparse.Namespace) -> int:
    from dyrac.experiment.domain.study_protocol import load_study_protocol
    from dyrac.experiment.runs.sweep import SweepMismatch, SweepOptions, run_sweep

    for name in ("participants", "trials", "jobs", "batch_width", "chunk"):
        v = getattr(args, name)
        if v < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1, got {v}")
    if args.trials < 2:
        raise UsageError("--trials must be at least 2 (a counted precision pair)")
    if args.cluster is not None and not args.cluster.strip():
        raise UsageError("--cluster needs a scheduler address, e.g. tcp://10.0.0.5:8786")
    check_outputs([Output("--out", args.out, "sweep", folder=True)],
                  [("configuration", args.config), ("protocol", args.protocol)], args.force)
    protocol = load_study_protocol(args.protocol)
    cfg = load_config(args.config)
    points = _points(args)
    opts = SweepOptions(participants=tuple(range(1, args.participants + 1)), trials=args.trials,
                        seed=args.seed, jobs=args.jobs, width=args.batch_width, chunk=args.chunk,
                        cluster=args.cluster, training=args.training)
    tty = sys.stderr.isatty()

    def progress(done: int, total: int) -> None:
        if args.quiet:
            return
        line = f"units {done}/{total}"
        if tty:
            sys.stderr.write("\r" + line + ("\n" if done >= total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    # a signal ends the sweep at once (finished units are on disk; run again to resume)
    with stop_on_signals(raise_=True):
        try:
            s = run_sweep(args.out, cfg, protocol, points, opts, progress=progress)
        except SweepMismatch as exc:
            raise UsageError(str(exc)) from None
    marked = {r["marker"]: r for r in s.table if r["marker"]}
    front = [r for r in s.table if r["pareto"]]
    result = {"out": args.out, "points": s.points, "units_run": s.units_run,
              "units_skipped": s.units_skipped, "sim_time_s": round(s.sim_time_s, 1),
              "wall_time_s": round(s.wall_time_s, 2), "engine": "dask" if args.cluster else
              ("processes" if args.jobs > 1 else "this process"),
              "pareto": [r["point"] for r in front],
              "halted": [{"point": pt, "participant": n, "task": task, "reason": why}
                         for pt, n, task, why in s.halted],
              "marked": {k: {m: v[m] for m in ("point", "travel_time_ms", "itae_mrad_s2",
                                                "output_velocity", "gain")} for k, v in marked.items()}}
    for pt, n, task, why in s.halted:  # on stderr under --json too
        print(f"dyrac sweep: {pt}, participant {n}, {task}: halted: {why}", file=sys.stderr)
    if args.json:
        print_json(result)
        return 0
    print(f"{s.points} points, {s.units_run} units run ({s.units_skipped} already done): "
          f"{s.sim_time_s:.0f} s of bench time in {s.wall_time_s:.1f} s on {result['engine']}")
    w = max([len("point")] + [len(r["point"]) for r in s.table])
    print(f"  {'point':<{w}} {'travel ms':>9} {'[95 % CI]':>14} {'- H (p)':>15} {'ITAE':>6} "
          f"{'v_out':>6} {'[95 % CI]':>13} {'- H (p)':>15} {'gain':>5}")
    for r in sorted(s.table, key=lambda r: (not r["pareto"], r["travel_time_ms"] or 0)):
        tag = ("*" if r["pareto"] else " ") + (f" [{r['marker']}]" if r["marker"] else "") + (
            f" halted in {r['halted']} units" if r["halted"] else "")
        print(f"  {r['point']:<{w}} {_f(r['travel_time_ms'], 1):>9} {_ci(r, 'travel_time_ms', 0):>14} "
              f"{_vs(r, 'travel_time_ms', 1):>15} {_f(r['itae_mrad_s2'], 2):>6} "
              f"{_f(r['output_velocity'], 2):>6} {_ci(r, 'output_velocity', 1):>13} "
              f"{_vs(r, 'output_velocity', 2):>15} {_f(r['gain'], 3):>5}{tag}")
    print("  (95 % CI: bootstrap of the median over participants; - H: the median paired difference "
          "from H at the point's bandwidth, exact Wilcoxon p; * on the Pareto front of travel time "
          "and output velocity)")
    print(f"  table: {args.out}/points.csv, plot: {args.out}/pareto.png")
    if s.halted:
        print(f"  {len(s.halted)} units halted (motion beyond the safety envelope; units.csv: halted): "
              "their points' medians leave them out and none is on the front")
    return 0


def _ci(r: dict[str, Any], col: str, nd: int) -> str:
    lo, hi = r.get(f"{col}_lo"), r.get(f"{col}_hi")
    return "" if lo is None or hi is None else f"[{lo:.{nd}f}, {hi:.{nd}f}]"


def _vs(r: dict[str, Any], col: str, nd: int) -> str:
    d, p = r.get(f"{col}_vs_h"), r.get(f"{col}_vs_h_p")
    if d is None:
        return ""
    return f"{d:+.{nd}f} ({'<.001' if p is not None and p < 0.001 else _p(p)})"


def _p(p: float | None) -> str:
    return "-" if p is None else f"{p:.3f}".lstrip("0")


def _f(v: Any, nd: int) -> str:
    return "-" if v is None else f"{v:.{nd}f}"
