"""``dyrac analyze``: the paper's statistics of a study folder: tables and per-participant plots."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import UsageError, need, print_json, seed_arg
from dyrac.hal.interrupts import stop_on_signals
from .outputs import Output, add_force, atomic_folder, check_outputs


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "analyze", help="the paper's analysis of a study (tables, hypotheses, plots)",
        description="Read DIR/trials.csv (from dyrac experiment) and write the paper's analysis: "
                    "per-participant medians and 10th/90th percentiles, Wilcoxon signed-rank tests "
                    "for Low-High, Adaptive-High, Adaptive-Low, Adaptive*-High and Adaptive*-Low, "
                    "median differences with 95 % bootstrap CIs, the verdicts on B1, B2, H1.1-H1.4 "
                    "and H2.1-H2.4, each beside the paper's own figure; as tables.md, tables.csv, "
                    "settings.csv, participants.csv and PNG plots (per-participant statistics with "
                    "CIs, and the velocities around every impact when DIR/traces exists).")
    p.add_argument("dir", metavar="DIR", help="study folder holding trials.csv (or the CSV itself)")
    p.add_argument("--out", metavar="DIR", help="where to write (default DIR/analysis)")
    p.add_argument("--unsettled", choices=("bound", "drop"), default="bound",
                   help="counted precision trials that never settled: enter with the lower bound "
                        "they prove (default) or leave them out")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the bootstrap CIs (default 0)")
    p.add_argument("--no-plots", action="store_true", help="tables only")
    p.add_argument("--json", action="store_true", help="print the verdicts and tests as JSON")
    add_force(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dyrac.experiment.analysis.report import PAIR_HEAD, agreement, agreement_lines, analyze, pair_line, pair_rows, write_report
    from dyrac.experiment.domain.store import read_trials, study_conditions

    if not args.no_plots:
        need("matplotlib", "dyrac analyze's plots (--no-plots for tables only)")
    src = Path(args.dir)
    csv_path = src if src.suffix == ".csv" else src / "trials.csv"
    if not csv_path.is_file():
        raise UsageError(f"{csv_path}: no such file (run dyrac experiment --out {src} first)")
    out = Path(args.out) if args.out else (csv_path.parent / "analysis")
    check_outputs([Output("--out", out, "analysis", folder=True)],
                  [("input", csv_path), ("study", csv_path.parent / "study.json")], args.force)
    try:
        rows = read_trials(csv_path, study_conditions(csv_path.parent))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not rows:
        raise UsageError(f"{csv_path}: no trials")
    with stop_on_signals(raise_=True):  # an interrupt leaves the previous files whole
        a = analyze(rows, unsettled=args.unsettled, seed=args.seed)
        with atomic_folder(out) as tmp:
            written = [out / p.relative_to(tmp) for p in write_report(
                a, tmp, plots=not args.no_plots, rows=rows, traces_dir=csv_path.parent / "traces")]
    if args.json:
        g = agreement(a)
        print_json({"participants": a.participants, "counts": a.counts,
                    "verdicts": a.verdicts(), "verdicts_directional": a.verdicts("directional"),
                    "agreement": {f"{rule}/{w}": list(v) for (rule, w), v in g.counts.items()},
                    "tests": pair_rows(a),
                    "files": [str(p) for p in written]})
        return 0
    print(f"{len(a.participants)} participants, {a.counts['trials']} trials -> {out}/")
    print("the medians' tests: the median paired difference, its 95 % CI and p; the verdict under "
          "the paper's rule (p only) and under the directional rule; the paper's own")
    print("  " + PAIR_HEAD)
    for r in a.pairs:
        if r.statistic == "median":
            print("  " + pair_line(r))
    for line in agreement_lines(a):
        print(line)
    return 0
    return 0
