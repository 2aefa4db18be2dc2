"""Does the loop keep its deadline? The whole bench in real time, next to cyclictest, in one run.

    python benchmarks/bench_realtime.py [--duration 10] [--priority 80] [--cpus 1] [--repeat 1]

Runs, one after the other, each ``--duration`` seconds of wall time:

1. ``cyclictest`` (rt-tests): one thread, SCHED_FIFO ``--priority``, a 1000 us
   interval, memory locked, a histogram in microseconds: the machine's own
   wake-up latency, the floor any user-space loop stands on;
2. the whole bench in real time: the loop and both simulated nodes on the
   in-process bus (the host has no vcan: the nodes are serviced right after
   SYNC in the loop's thread, as ``dyrac sim`` does, but paced by the
   real-time clock), with the real-time settings (SCHED_FIFO ``--priority``,
   ``--cpus``, mlockall, gc frozen), telemetry and frame log **off**;
3. the same with telemetry (a Rerun ``.rrd``) and the frame log (``.blf``)
   **on**, consumed in another process through the shared-memory ring
   (:mod:`dyrac.telemetry.offload`).

It prints lateness p50 / p99 / max and overruns of each, and the two goals:
bench p99 within cyclictest's p99 + 50 us, and telemetry + log costing at most
10 us of p99. Lateness is the wake-up of each cycle after its deadline
(``RealTimeClock``: it sleeps to 200 us before the deadline and spins the
rest, so a wake-up of the sleep later than that shows as lateness).

cyclictest: if it is missing and this runs as root, the script installs it
(``apt-get update`` then ``apt-get install -y rt-tests``); otherwise it says so
and prints the bench figures alone.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def ensure_cyclictest() -> str | None:
    path = shutil.which("cyclictest")
    if path:
        return path
    if os.geteuid() != 0:
        print("cyclictest not found: sudo apt-get update && sudo apt-get install -y rt-tests")
        return None
    print("cyclictest not found: installing rt-tests (apt-get update, apt-get install -y rt-tests)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "update", "-q"], check=False, env=env, stdout=subprocess.DEVNULL)
    subprocess.run(["apt-get", "install", "-y", "-q", "rt-tests"], check=False, env=env,
                   stdout=subprocess.DEVNULL)
    return shutil.which("cyclictest")


def run_cyclictest(exe: str, duration: float, priority: int, cpus: str) -> dict[str, float]:
    loops = int(duration * 1000)
    cmd = [exe, "-q", "-m", "-t1", "-i", "1000", "-l", str(loops), "-h", "20000"]
    if priority:
        cmd += ["-p", str(priority)]
    if cpus:
        cmd += ["-a", cpus]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=duration * 3 + 30)
    hist = np.zeros(20001)
    overflow = 0
    mx = None
    for line in out.stdout.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)$", line.strip())
        if m:
            hist[int(m.group(1))] += int(m.group(2))
        elif line.startswith("# Max Latencies"):
            mx = int(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows"):
            overflow = int(line.split(":")[1].split()[0])
    n = hist.sum() + overflow
    if n == 0:
        raise RuntimeError(f"cyclictest gave no histogram: {out.stderr.strip()[:200]}")
    cdf = np.cumsum(hist) / n

    def pct(p: float) -> float:
        i = int(np.searchsorted(cdf, p / 100.0))
        return float(i) if i <= 20000 else float("inf")

    return {"p50": pct(50), "p99": pct(99), "max": float(mx if mx is not None else np.nonzero(hist)[0].max()),
            "samples": int(n), "overflows": overflow}


def run_bench(duration: float, priority: int, cpus: str, telemetry: bool, tmp: Path) -> dict[str, float]:
    from dyrac.hal.bus import BusConfig, open_bus
    from dyrac.harness.config import load_config
    from dyrac.harness.realtime import RealtimePhase, RealtimeSettings, parse_cpus
    from dyrac.harness.rig import SimRig
    from dyrac.telemetry.offload import Offload, OffloadTargets

    cfg = load_config(None, {"operator.profile": "chirp"})
    with SimRig(cfg) as rig:
        rig.realtime = True  # the in-process bench, paced by the wall clock
        off = tap = None
        if telemetry:
            tap = open_bus(BusConfig(interface="inproc", channel=rig.buses[0]._channel_name))
            off = Offload(OffloadTargets(rrd=str(tmp / "bench.rrd"), log=str(tmp / "bench.blf")), tap=tap)
            off.wait_ready()
        settings = RealtimeSettings(priority=priority, cpus=parse_cpus(cpus) if cpus else (),
                                    lock_memory=True, freeze_gc=True)
        with RealtimePhase(settings) as phase:
            res = rig.run(cfg, duration, listeners=[off] if off else [])
        stats = off.finish() if off else None
        if tap is not None:
            tap.shutdown()
    t = res.timing
    out = {"p50": t.lateness_p50 * 1e6, "p99": t.lateness_p99 * 1e6, "max": t.lateness_max * 1e6,
           "overruns": t.overruns, "cycles": res.cycles, "stop": res.stop_reason or "",
           "warnings": "; ".join(phase.warnings), "in_effect": phase.in_effect}
    if stats is not None:
        out.update(rows=stats.consumed_rows, frames=stats.logged_frames,
                   dropped=stats.dropped_rows + stats.dropped_frames)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_record_option(ap)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (0: none)")
    ap.add_argument("--cpus", default="", help="CPU list for the loop and cyclictest, e.g. 1")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    exe = ensure_cyclictest()
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; {args.duration:g} s each, "
          f"SCHED_FIFO {args.priority or 'off'}, cpus {args.cpus or 'all'}")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for rep in range(args.repeat):
            ct = run_cyclictest(exe, args.duration, args.priority, args.cpus) if exe else None
            off = run_bench(args.duration, args.priority, args.cpus, False, Path(d))
            on = run_bench(args.duration, args.priority, args.cpus, True, Path(d))
            rows.append((ct, off, on))
            for name, r in (("cyclictest", ct), ("bench, telemetry+log off", off),
                            ("bench, telemetry+log on", on)):
                if r is None:
                    continue
                extra = f", {r['overruns']} overruns of {r['cycles']}" if "overruns" in r else \
                    f", {r['samples']} samples"
                if "rows" in r:
                    extra += f"; consumed {r['rows']} rows, logged {r['frames']} frames, dropped {r['dropped']}"
                print(f"[{rep + 1}] {name:<26} lateness p50 {r['p50']:7.1f} us  p99 {r['p99']:7.1f} us  "
                      f"max {r['max']:8.1f} us{extra}")
            if off["warnings"]:
                print(f"    warnings: {off['warnings']}")
            print(f"    in effect: {off['in_effect']}")
            time.sleep(0.5)
    med = lambda i, key: float(np.median([r[i][key] for r in rows]))  # noqa: E731
    print()
    print(f"median over {len(rows)} repeats: " + (f"cyclictest p99 {med(0, 'p99'):.0f} us, " if rows[0][0] else "")
          + f"bench p99 {med(1, 'p99'):.1f} us (off) / {med(2, 'p99'):.1f} us (on), max "
          f"{med(1, 'max'):.0f} / {med(2, 'max'):.0f} us, overruns {med(1, 'overruns'):.0f} / {med(2, 'overruns'):.0f}")
    off_p99, on_p99 = med(1, "p99"), med(2, "p99")
    if rows[0][0] is not None:
        goal = med(0, "p99") + 50
        print(f"goal 1: bench p99 {max(off_p99, on_p99):.1f} us <= cyclictest p99 + 50 = {goal:.0f} us: "
              f"{'met' if max(off_p99, on_p99) <= goal else 'NOT met'}")
    cost = on_p99 - off_p99
    print(f"goal 2: telemetry+log cost {cost:+.1f} us of p99 (<= 10 us): {'met' if cost <= 10 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_realtime"))
