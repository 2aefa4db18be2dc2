"""How long the paper's study takes to simulate.

Runs the full plan of a few synthetic participants (every phase, full
blocks, traces written) in lockstep, times it, and extrapolates to the
paper's 24 participants: a participant's plan is the same length for
everyone (the blocks differ in order and in how long the approaches to the
dynamic task's start take), and blocks are independent, so the full study
takes 24 / measured participants times as long in one process, and about
that divided by the number of processes when each has a free core.

Prints, on this machine and now (the machines are shared: run it on a quiet
one before quoting the numbers):

* bench time and wall time per participant, the real-time factor;
* the disk use of a participant's traces;
* the estimate for 24 participants with ``--jobs`` 1 and with one process per core.

Run: ``python benchmarks/bench_experiment.py [--participants 1] [--jobs 1] [--phases all] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


from dyrac.cli.experiment import parse_phases
from dyrac.harness.config import load_config
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.experiment.runs.study import StudyOptions, run_simulated_study

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

PAPER_PARTICIPANTS = 24


def du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--participants", type=int, default=1, help="participants to simulate (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--phases", default="all", help="phases to run (default all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = load_config()
    protocol = load_study_protocol()
    phases = parse_phases(args.phases)
    with tempfile.TemporaryDirectory(prefix="dyrac-bench-exp-") as tmp:
        opts = StudyOptions(participants=tuple(range(1, args.participants + 1)), seed=args.seed,
                            phases=phases, jobs=args.jobs)
        t0 = time.perf_counter()
        s = run_simulated_study(tmp, cfg, protocol, opts, progress=True)
        wall = time.perf_counter() - t0
        disk = du(Path(tmp) / "traces")
    n = args.participants
    per_sim, per_wall = s.sim_time_s / n, wall / n
    cores = os.cpu_count() or 1
    serial = per_wall * args.jobs * PAPER_PARTICIPANTS  # one process's wall time for the study
    out = {
        "participants": n, "phases": list(phases), "jobs": args.jobs, "blocks": s.blocks_run,
        "trials": s.trials, "bench_time_s": round(s.sim_time_s, 1), "wall_time_s": round(wall, 1),
        "realtime_factor": round(s.sim_time_s / wall, 2),
        "per_participant": {"bench_time_s": round(per_sim, 1), "wall_time_s": round(per_wall, 1),
                            "trace_bytes": disk // n},
        "estimate_24": {"bench_time_h": round(per_sim * PAPER_PARTICIPANTS / 3600, 2),
                        "wall_time_min_jobs_1": round(serial / 60, 1),
                        f"wall_time_min_jobs_{cores}": round(serial / cores / 60, 1),
                        "trace_megabytes": round(disk / n * PAPER_PARTICIPANTS / 1e6, 1)},
    }
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    e = out["estimate_24"]
    print(f"{n} participant(s), phases {', '.join(phases)}, {args.jobs} process(es): "
          f"{s.blocks_run} blocks, {s.trials} trials, {s.sim_time_s:.0f} s of bench time in "
          f"{wall:.1f} s ({s.sim_time_s / wall:.1f}x real time)")
    print(f"per participant: {per_sim:.0f} s of bench time, {per_wall:.1f} s wall, "
          f"{disk / n / 1e6:.1f} MB of traces")
    print(f"the full {PAPER_PARTICIPANTS}-participant study: {e['bench_time_h']:.2f} h of bench time; "
          f"about {e['wall_time_min_jobs_1']:.0f} min in one process, "
          f"{e[f'wall_time_min_jobs_{cores}']:.0f} min with --jobs {cores}; "
          f"{e['trace_megabytes']:.0f} MB of traces")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_experiment"))
