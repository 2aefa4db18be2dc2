"""The batch simulators against the bus path: trials per second, all in one run; the study's time.

0. The core alone: 2 s strikes against the wall (the ``strike`` operator of
   ``sim_ecu/operators.py``, no task, no participant) on ``SimRig`` (8 runs) and
   as ``--width`` lanes of one numpy batch: runs per second and their ratio.
1. The same blocks (participants 1..P, the reference phase, the first T
   trials of each block) on the bus path (``experiment.simulate.run_block``:
   frames, E2E, simulated nodes on the in-process bus, one block after the
   other), on the numpy batch and on the compiled batch
   (``experiment.batch.run_blocks`` with ``engine="numpy"`` / ``"compiled"``,
   every block a lane), in this process, one after the other; it checks that
   all three give the same trials and prints trials per second, real-time
   factors and the ratios to the bus path. The compiled kernel is loaded (or
   compiled, the first time) before it is timed; that time is printed too.
2. With ``--study``: the whole 24-participant study (every phase) through
   ``run_simulated_study`` on the compiled batch with ``--jobs`` processes,
   timed without traces and with them (the traces are written compressed:
   most of that time is the compression).

Run: ``python benchmarks/bench_batch.py [--participants 4] [--trials 6] [--width 64]
[--study] [--jobs 2] [--json]``. The machines are shared: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time

from dyrac.experiment.simulation.batch import BlockJob, run_blocks
from dyrac.experiment.participants.synthetic import Participant
from dyrac.experiment.simulation.lockstep import run_block
from dyrac.experiment.runs.study import StudyOptions, run_simulated_study
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.harness.batch import BatchBench, lane_for
from dyrac.harness.config import load_config
from dyrac.harness.parts import make_operator_from
from dyrac.harness.rig import SimRig

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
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
    run_blocks(cfg, protocol, jobs[:1], width=1, record_trace=False, engine="compiled")  # load the kernel
    kernel_load = time.perf_counter() - t0
    walls, same = {}, True
    for engine in ("numpy", "compiled"):
        t0 = time.perf_counter()
        runs = run_blocks(cfg, protocol, jobs, width=args.width, record_trace=True, engine=engine)
        walls[engine] = time.perf_counter() - t0
        same = same and all([dataclasses.asdict(r) for r in run.records]
                            == [dataclasses.asdict(r) for r in bus[run.job.key].records] for run in runs)
    trials = sum(len(r.records) for r in runs)
    sim = sum(o.result.sim_time_s for o in bus.values())

    def path(wall: float) -> dict:
        return {"wall_s": round(wall, 3), "trials_per_s": round(trials / wall, 2),
                "realtime_factor": round(sim / wall, 1), "ratio_to_bus": round(bus_wall / wall, 1)}

    out = {"core": {"bus_runs_per_s": round(core_bus, 2), "batch_runs_per_s": round(core_batch, 2),
                    "ratio": round(core_batch / core_bus, 1)},
           "blocks": len(jobs), "trials": trials, "same_trials": same, "bus": path(bus_wall),
           "numpy": {"width": args.width, **path(walls["numpy"])},
           "compiled": {"width": args.width, "kernel_load_s": round(kernel_load, 2),
                        **path(walls["compiled"])},
           "throughput_ratio": round(bus_wall / walls["compiled"], 1)}
    if args.study:
        out["study"] = {}
        for traces in (False, True):
            with tempfile.TemporaryDirectory(prefix="dyrac-bench-batch-") as tmp:
                opts = StudyOptions(seed=args.seed, jobs=args.jobs, batch_width=args.width,
                                    traces=traces)
                t0 = time.perf_counter()
                s = run_simulated_study(tmp, cfg, protocol, opts, progress=False)
                wall = time.perf_counter() - t0
            out["study"]["with_traces" if traces else "no_traces"] = {
                "participants": 24, "jobs": args.jobs, "blocks": s.blocks_run, "trials": s.trials,
                "bench_time_s": round(s.sim_time_s, 1), "wall_s": round(wall, 1),
                "realtime_factor": round(s.sim_time_s / wall, 1)}
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0 if same else 1
    c = out["core"]
    print(f"core (2 s strikes, no participant): bus path {c['bus_runs_per_s']:.2f} runs/s, batch "
          f"(w {args.width}) {c['batch_runs_per_s']:.2f} runs/s: {c['ratio']:.1f}x")
    print(f"{len(jobs)} blocks, {trials} trials (participants 1-{args.participants}, reference phase, "
          f"{args.trials} trials per block); same trials on all three paths: {same}")
    for name, label in (("bus", "bus path         "), ("numpy", f"numpy batch (w {args.width})"),
                        ("compiled", f"compiled (w {args.width})  ")):
        b = out[name]
        print(f"  {label}: {b['wall_s']:8.2f} s  {b['trials_per_s']:8.2f} trials/s  "
              f"{b['realtime_factor']:7.1f}x real time  {b['ratio_to_bus']:6.1f}x the bus path")
    print(f"  (the compiled kernel took {out['compiled']['kernel_load_s']:.1f} s to load or compile, "
          "not counted)")
    if args.study:
        for key, text in (("no_traces", "without traces"), ("with_traces", "with traces   ")):
            st = out["study"][key]
            print(f"24-participant study, every phase, compiled, --jobs {st['jobs']}, {text}: "
                  f"{st['blocks']} blocks, {st['trials']} trials, {st['bench_time_s']:.0f} s of bench "
                  f"time in {st['wall_s']:.1f} s ({st['realtime_factor']:.0f}x real time)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_batch"))
