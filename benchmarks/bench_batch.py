"""The batch simulator against the bus path: trials per second, both in one run; the study's time.

0. The core alone: 2 s strikes against the wall (the ``strike`` operator of
   ``sim_ecu/operators.py``, no task, no participant) on ``SimRig`` (8 runs) and
   as ``--width`` lanes of one batch: runs per second and their ratio.
1. The same blocks (participants 1..P, the reference phase, the first T
   trials of each block) on the bus path (``experiment.simulate.run_block``:
   frames, E2E, simulated nodes on the in-process bus, one block after the
   other) and on the batch simulator (``experiment.batch.run_blocks``, every
   block a lane of one batch), in this process, one after the other; it
   checks that both give the same trials and prints trials per second, real-time
   factors and their ratio.
2. With ``--study``: the whole 24-participant study (every phase, traces
   written) through ``run_simulated_study`` on the batch simulator with
   ``--jobs`` processes, timed.

Run: ``python benchmarks/bench_batch.py [--participants 4] [--trials 6] [--width 64]
[--study] [--jobs 2] [--json]``. The machines are shared: quote figures from a quiet one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time

from dyrac.experiment.batch import BlockJob, run_blocks
from dyrac.experiment.operators import Participant
from dyrac.experiment.simulate import run_block
from dyrac.experiment.study import StudyOptions, run_simulated_study
from dyrac.experiment.study_protocol import load_study_protocol
from dyrac.harness.batch import BatchBench, lane_for
from dyrac.harness.config import load_config
from dyrac.harness.parts import make_operator_from
from dyrac.harness.rig import SimRig


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=4)
    ap.add_argument("--trials", type=int, default=6, help="trials per block (default 6)")
    ap.add_argument("--width", type=int, default=64, help="batch width (default 64)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--study", action="store_true", help="also time the full 24-participant study")
    ap.add_argument("--jobs", type=int, default=2, help="processes for --study (default 2)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cfg = load_config()
    protocol = load_study_protocol()
    strike = load_config(None, {"operator.profile": "strike", "environment.wall_enabled": True})
    t0 = time.perf_counter()
    for _ in range(8):
        with SimRig(strike) as rig:
            rig.run(strike, 2.0)
    core_bus = 8 / (time.perf_counter() - t0)
    lanes = [lane_for(strike, make_operator_from(strike), 2.0) for _ in range(args.width)]
    t0 = time.perf_counter()
    BatchBench(strike, args.width).run(lanes)
    core_batch = args.width / (time.perf_counter() - t0)
    jobs = []
    for p in range(1, args.participants + 1):
        person = Participant.draw(p, args.seed)
        for spec in protocol.blocks(p, ("reference",), args.trials):
            jobs.append(BlockJob(spec, person, args.seed, key=(p, spec.key)))

    t0 = time.perf_counter()
    bus = {j.key: run_block(cfg, protocol, j.spec, j.person, j.seed, record_trace=True) for j in jobs}
    bus_wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    runs = run_blocks(cfg, protocol, jobs, width=args.width, record_trace=True)
    batch_wall = time.perf_counter() - t0
    same = all([dataclasses.asdict(r) for r in run.records]
               == [dataclasses.asdict(r) for r in bus[run.job.key].records] for run in runs)
    trials = sum(len(r.records) for r in runs)
    bus_sim = sum(o.result.sim_time_s for o in bus.values())
    batch_sim = sum(r.sim_time_s for r in runs)
    out = {"core": {"bus_runs_per_s": round(core_bus, 2), "batch_runs_per_s": round(core_batch, 2),
                    "ratio": round(core_batch / core_bus, 1)},
           "blocks": len(jobs), "trials": trials, "same_trials": same,
           "bus": {"wall_s": round(bus_wall, 2), "trials_per_s": round(trials / bus_wall, 2),
                   "realtime_factor": round(bus_sim / bus_wall, 1)},
           "batch": {"width": args.width, "wall_s": round(batch_wall, 2),
                     "trials_per_s": round(trials / batch_wall, 2),
                     "realtime_factor": round(batch_sim / batch_wall, 1)},
           "throughput_ratio": round(bus_wall / batch_wall, 2)}
    if args.study:
        with tempfile.TemporaryDirectory(prefix="dyrac-bench-batch-") as tmp:
            opts = StudyOptions(seed=args.seed, jobs=args.jobs, batch_width=args.width)
            t0 = time.perf_counter()
            s = run_simulated_study(tmp, cfg, protocol, opts, progress=not args.json)
            wall = time.perf_counter() - t0
        out["study"] = {"participants": 24, "jobs": args.jobs, "blocks": s.blocks_run, "trials": s.trials,
                        "bench_time_s": round(s.sim_time_s, 1), "wall_s": round(wall, 1),
                        "realtime_factor": round(s.sim_time_s / wall, 1)}
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0 if same else 1
    c = out["core"]
    print(f"core (2 s strikes, no participant): bus path {c['bus_runs_per_s']:.2f} runs/s, batch "
          f"(w {args.width}) {c['batch_runs_per_s']:.2f} runs/s: {c['ratio']:.1f}x")
    b, v = out["bus"], out["batch"]
    print(f"{len(jobs)} blocks, {trials} trials (participants 1-{args.participants}, reference phase, "
          f"{args.trials} trials per block); same trials both ways: {same}")
    print(f"  bus path     : {b['wall_s']:7.2f} s  {b['trials_per_s']:8.2f} trials/s  "
          f"{b['realtime_factor']:6.1f}x real time")
    print(f"  batch (w {args.width:3d}) : {v['wall_s']:7.2f} s  {v['trials_per_s']:8.2f} trials/s  "
          f"{v['realtime_factor']:6.1f}x real time")
    print(f"  throughput ratio: {out['throughput_ratio']:.1f}x")
    if args.study:
        st = out["study"]
        print(f"24-participant study, every phase, --jobs {st['jobs']}: {st['blocks']} blocks, "
              f"{st['trials']} trials, {st['bench_time_s']:.0f} s of bench time in {st['wall_s']:.1f} s "
              f"({st['realtime_factor']:.0f}x real time)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
