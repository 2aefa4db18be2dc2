"""What Rerun telemetry costs the loop, measured side by side in one run.

The same lockstep run of the in-process bench (same configuration, same
operator, same bench time), repeated with telemetry off and on, in
alternation, so that the machine's load hits every variant alike (the
machines are shared: read differences and ratios, not absolute times).
Variants with telemetry write an ``.rrd`` file in a temporary folder:

* ``off``: the trace only (what the loop does anyway);
* ``end``: consumer without a thread; everything is sent after the run
  (``dyrac sim --rrd`` does this);
* ``thread``: the consumer thread sending a batch every ``--interval`` s of
  wall time while the loop runs (``--viewer``, and every real-time run).

Per variant: the loop's wall time per cycle (the run alone) and the total per
cycle (attach + run + last batch + closing the file), the best of
``--repeat`` runs (the one least disturbed by the rest of the machine); the
cost of telemetry is the difference to ``off``, in us per cycle, and the
ratio. Target: <= 5 us per cycle for the loop. Wall time on a shared machine
moves by several us per cycle from run to run, so the script also prints CPU
time: the loop thread's during the run, the consumer's, and the whole
process's (Rerun's encoder threads and the file included).

``--realtime`` adds runs of the in-process bench on the real-time clock (the
nodes answer within the cycle, no node threads), with and without the
consumer thread, and prints the wake-up lateness (best of two runs each):
in real time the question is whether the loop still meets its deadlines
while the consumer works in the gaps between cycles.

Run: ``python benchmarks/bench_telemetry.py [--seconds 10] [--repeat 5] [--realtime] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


from dyrac.harness.rig import SimRig
from dyrac.harness.config import load_config
from dyrac.loop.trace import Trace
from dyrac.telemetry.sinks import Sinks
from dyrac.telemetry.session import RunTelemetry

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

VARIANTS = ("off", "end", "thread")


def one_run(cfg: dict, seconds: float, variant: str, interval: float, folder: Path) -> dict:
    trace = Trace()
    t0 = time.perf_counter()
    p0 = time.process_time()
    tele = None
    if variant != "off":
        tele = RunTelemetry(Sinks(rrd=folder / f"{variant}.rrd"),
                            interval=None if variant == "end" else interval)
        tele.show_sim_task(cfg)
    with SimRig(cfg) as rig:
        c0 = time.thread_time()
        result = rig.run(cfg, seconds, trace=trace,
                           listeners=[tele.listener] if tele else ())
        loop_cpu = time.thread_time() - c0
    if tele is not None:
        tele.finish(result)
    total = time.perf_counter() - t0
    process_cpu = time.process_time() - p0
    if result.stop_reason:
        raise SystemExit(f"run stopped: {result.stop_reason}")
    n = result.cycles
    return {"cycles": n, "loop_us": result.wall_time_s / n * 1e6,
            "loop_cpu_us": loop_cpu / n * 1e6, "process_cpu_us": process_cpu / n * 1e6,
            "total_us": total / result.cycles * 1e6,
            "batches": tele.consumer.batches if tele else 0,
            "consumer_cpu_us": tele.consumer.cpu_s / result.cycles * 1e6 if tele else 0.0}


def bench_lockstep(seconds: float, repeat: int, interval: float) -> dict:
    cfg = load_config(overrides={"operator.profile": "step"})
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        one_run(cfg, 0.5, "thread", interval, Path(tmp))  # warm-up: imports, first file
        for i in range(repeat):
            for j in range(len(VARIANTS)):  # rotate the order: no variant always runs first
                v = VARIANTS[(i + j) % len(VARIANTS)]
                runs[v].append(one_run(cfg, seconds, v, interval, Path(tmp)))
    out: dict = {"seconds": seconds, "repeat": repeat, "interval_s": interval, "variants": {}}
    # the best of the repeats: the run least disturbed by the rest of the machine
    base_loop = min(r["loop_us"] for r in runs["off"])
    base_total = min(r["total_us"] for r in runs["off"])
    for v in VARIANTS:
        loop_us = min(r["loop_us"] for r in runs[v])
        total_us = min(r["total_us"] for r in runs[v])
        out["variants"][v] = {
            "cycles": runs[v][0]["cycles"], "batches": runs[v][0]["batches"],
            "consumer_cpu_us_per_cycle": min(r["consumer_cpu_us"] for r in runs[v]),
            "loop_thread_cpu_us_per_cycle": min(r["loop_cpu_us"] for r in runs[v]),
            "process_cpu_us_per_cycle": min(r["process_cpu_us"] for r in runs[v]),
            "loop_us_per_cycle": loop_us, "total_us_per_cycle": total_us,
            "loop_cost_us": loop_us - base_loop, "total_cost_us": total_us - base_total,
            "loop_ratio": loop_us / base_loop, "total_ratio": total_us / base_total}
    return out


def bench_realtime(seconds: float, interval: float) -> dict:
    """The in-process bench on the real-time clock, consumer thread off and on."""
    from dyrac.harness.parts import loop_settings, make_controller
    from dyrac.loop.clock import RealTimeClock
    from dyrac.loop.runner import TeleopLoop

    cfg = load_config(overrides={"operator.profile": "step"})
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in ("off", "thread", "off", "thread"):
            tele = RunTelemetry(Sinks(rrd=Path(tmp) / "rt.rrd"), interval) if variant == "thread" else None
            with SimRig(cfg) as rig:
                period = rig.master.period
                clock = RealTimeClock(period, cfg["loop"]["spin"])
                listeners = [Trace()] + ([tele.listener] if tele is not None else [])
                loop = TeleopLoop(rig.master, make_controller(cfg), clock,
                                  loop_settings(cfg, realtime=True), listeners,
                                  after_sync=rig.service_nodes)
                result = loop.run(round(seconds / period))
            if tele is not None:
                tele.finish(result)
            t = result.timing
            r = {"cycles": result.cycles, "overruns": t.overruns,
                 "lateness_p50_us": t.lateness_p50 * 1e6, "lateness_p99_us": t.lateness_p99 * 1e6,
                 "lateness_max_us": t.lateness_max * 1e6, "period_p99_us": t.period_p99 * 1e6}
            best = out.get(variant)
            if best is None or r["lateness_p99_us"] < best["lateness_p99_us"]:
                out[variant] = r
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--seconds", type=float, default=10.0, help="bench time per run (default 10)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per variant (default 5)")
    ap.add_argument("--interval", type=float, default=0.25, help="consumer thread interval, s")
    ap.add_argument("--realtime", action="store_true", help="also measure a real-time run")
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args()
    result = {"lockstep": bench_lockstep(args.seconds, args.repeat, args.interval)}
    if args.realtime:
        result["realtime"] = bench_realtime(min(args.seconds, 5.0), args.interval)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    lk = result["lockstep"]
    print(f"lockstep, {lk['seconds']:g} s of bench time per run, best of {lk['repeat']} runs "
          f"per variant (thread interval {lk['interval_s']:g} s); target <= 5 us/cycle")
    print(f"  {'variant':<8} {'loop us/cycle':>14} {'cost':>9} {'ratio':>6}   "
          f"{'total us/cycle':>14} {'cost':>9} {'ratio':>6}  batches  consumer CPU us/cycle")
    for v, r in lk["variants"].items():
        print(f"  {v:<8} {r['loop_us_per_cycle']:14.2f} {r['loop_cost_us']:+9.2f} {r['loop_ratio']:6.3f}   "
              f"{r['total_us_per_cycle']:14.2f} {r['total_cost_us']:+9.2f} {r['total_ratio']:6.3f}  "
              f"{r['batches']:>7}  {r['consumer_cpu_us_per_cycle']:8.2f}")
    base = lk["variants"]["off"]
    print("  CPU time per cycle (not disturbed by other processes' load): the loop's thread during "
          "the run, and the whole process (all threads, Rerun's own included) from start to file closed")
    print(f"  {'variant':<8} {'loop thread us':>14} {'cost':>9}   {'process us':>10} {'cost':>9}")
    for v, r in lk["variants"].items():
        print(f"  {v:<8} {r['loop_thread_cpu_us_per_cycle']:14.2f} "
              f"{r['loop_thread_cpu_us_per_cycle'] - base['loop_thread_cpu_us_per_cycle']:+9.2f}   "
              f"{r['process_cpu_us_per_cycle']:10.2f} "
              f"{r['process_cpu_us_per_cycle'] - base['process_cpu_us_per_cycle']:+9.2f}")
    if "realtime" in result:
        print("real time (in-process bench on the real-time clock), wake-up lateness:")
        for v, r in result["realtime"].items():
            print(f"  telemetry {v:<7} p50 {r['lateness_p50_us']:7.1f} us  p99 {r['lateness_p99_us']:8.1f} us"
                  f"  max {r['lateness_max_us']:8.1f} us  overruns {r['overruns']}  cycles {r['cycles']}")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_telemetry"))
