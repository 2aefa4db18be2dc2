"""The loop's own CPU per cycle, phase by phase, on ``unixcan``: this tree against another.

    python benchmarks/bench_cycle.py [--before DIR] [--cycles 20000] [--rounds 5]

A cycle of the real-time loop is SYNC, read, update, write and the hand-off
to the listeners. This benchmark measures the loop's own share of it, with
the thread's CPU clock, as ``bench_realtime.py`` does, but with no wall-clock
pacing and no other process: the loop's bus is a ``unixcan`` bus (the
project's bus between processes) and both simulated nodes sit on buses of
their own on the same channel, in the same process, serviced between SYNC and
the read (that time is not counted). So the read finds the nodes' answers
waiting on its socket and what is measured is the Python (and the system
calls) of taking them: decoding packets, E2E checks, the codecs, the
supervision; never a wait.

Each round runs in a fresh interpreter; with ``--before DIR`` (another
checkout, run with its own ``.venv`` when it has one) the rounds alternate
between that tree and this one, and the table gives both and their ratio
(before / after, > 1: this tree is faster). Figures: per phase p50 / p99 of
the rounds' median, and the cycle's total.

Run: ``python benchmarks/bench_cycle.py [--before DIR] [--cycles N] [--rounds N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

PHASES = ("sync", "read", "update", "write", "hand-off", "total")

#: one round in a fresh interpreter: prints per phase p50, p99 and mean, in us, as JSON
PROBE = r"""
import json, sys, tempfile, time
import numpy as np
cycles = int(sys.argv[1])
from dyrac.harness.config import load_config
from dyrac.harness.parts import (actuator_node, handle_node, limiter_from, loop_settings,
                                 make_controller, make_operator_from, protocol_from)
from dyrac.hal.devices import BenchMaster
from dyrac.hal.endpoint import Endpoint
from dyrac.hal.events import SafetyLog
from dyrac.hal.unixcan import UnixCanBus
from dyrac.loop.clock import LockstepClock
from dyrac.loop.runner import TeleopLoop
from dyrac.loop.trace import Trace

folder = tempfile.mkdtemp(prefix="bench-cycle-")
cfg = load_config(None, {"bus.interface": "unixcan", "bus.channel": "cycle"})
protocol = protocol_from(cfg)
ev = SafetyLog(lambda: 0.0)
delta = cfg["bus"]["max_delta_counter"]
buses = [UnixCanBus(channel="cycle", folder=folder) for _ in range(3)]
master = BenchMaster(Endpoint(buses[0], delta, "loop", ev), protocol)
act = actuator_node(Endpoint(buses[1], delta, "actuator", ev), protocol, cfg, ev)
hnd = handle_node(Endpoint(buses[2], delta, "handle", ev), protocol, cfg, make_operator_from(cfg), ev)
for ep in (master.endpoint, act.endpoint, hnd.endpoint):
    ep.install_filters()
tt = time.thread_time_ns
n = cycles + 64
acc = {p: np.zeros(n, dtype=np.int64) for p in ("sync", "read", "write", "hand-off", "nodes", "total")}
state = {"k": -1, "t0": 0}

def service():
    t = tt()
    act.endpoint.poll(0.0)
    hnd.endpoint.poll(0.0)
    acc["nodes"][state["k"]] += tt() - t

def timed(fn, name):
    a = acc[name]
    def inner(*args):
        t = tt()
        r = fn(*args)
        a[state["k"]] += tt() - t
        return r
    return inner

def run(count, record):
    clock = LockstepClock(master.period)
    trace = Trace()
    loop = TeleopLoop(master, make_controller(cfg, None), clock, loop_settings(cfg, True), [trace],
                      after_sync=service, limiter=limiter_from(cfg, master.period), events=ev)
    wait = clock.wait
    def timed_wait(k):
        t = tt()
        if record and 0 <= state["k"] < n:
            acc["total"][state["k"]] = t - state["t0"]
        wait(k)
        state["k"] += 1
        state["t0"] = tt()
    clock.wait = timed_wait
    master.sync = timed(BenchMaster.sync.__get__(master), "sync")
    master.read = timed(BenchMaster.read.__get__(master), "read")
    master.write = timed(BenchMaster.write.__get__(master), "write")
    trace.on_cycle = timed(trace.on_cycle, "hand-off")
    state["k"] = -1
    res = loop.run(count)
    for name in ("sync", "read", "write"):
        delattr(master, name)
    assert res.stop_reason is None, res.stop_reason
    return res

run(500, False)  # warm-up: imports, first frames, start-up of the nodes
for a in acc.values():
    a[:] = 0
import gc
gc.collect(); gc.freeze(); gc.disable()
res = run(cycles, True)
c = res.cycles - 1
out = {}
total = (acc["total"][1:c] - acc["nodes"][1:c]) / 1e3
named = np.zeros_like(total)
for name in ("sync", "read", "write", "hand-off"):
    v = acc[name][1:c] / 1e3
    named += v
    out[name] = v
out["update"] = total - named
out["total"] = total
print(json.dumps({k: [float(np.percentile(v, 50)), float(np.percentile(v, 99)), float(v.mean())]
                  for k, v in out.items()}))
for b in buses:
    b.shutdown()
"""

HERE = Path(__file__).resolve().parents[1]


def one_round(tree: Path | None, cycles: int) -> dict[str, list[float]]:
    env = dict(os.environ)
    python = sys.executable
    if tree is not None:  # its own environment (an editable install maps dyrac to its tree)
        own = tree / ".venv" / "bin" / "python"
        if own.is_file():
            python = str(own)
        else:
            env["PYTHONPATH"] = str(tree)
    out = subprocess.run([python, "-c", PROBE, str(cycles)], env=env, capture_output=True,
                         text=True, cwd=str(tree or HERE), check=False)
    if out.returncode != 0:
        raise SystemExit(f"round in {tree or HERE} failed: {out.stderr.strip().splitlines()[-3:]}")
    result: dict[str, list[float]] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def describe(tree: Path) -> str:
    """A checkout as its commit (``+`` when its tracked files differ from it)."""
    def git(*a: str) -> str:
        r = subprocess.run(["git", "-C", str(tree), *a], capture_output=True, text=True, check=False)
        return r.stdout.strip() if r.returncode == 0 else ""
    head = git("rev-parse", "--short", "HEAD")
    if not head:
        return str(tree)
    return head + ("+" if git("status", "--porcelain", "--untracked-files=no") else "")


def median_of(rounds: list[dict[str, list[float]]]) -> dict[str, list[float]]:
    return {p: [statistics.median(r[p][i] for r in rounds) for i in range(3)] for p in PHASES}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--before", metavar="DIR", help="another checkout, alternated with this tree")
    ap.add_argument("--cycles", type=int, default=20000, help="cycles per round (default 20000)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds per tree (default 5)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    before = Path(args.before).resolve() if args.before else None
    if before is not None and not (before / "loop" / "runner.py").is_file():
        raise SystemExit(f"{before}: not a checkout of the project (no loop/runner.py)")
    runs: dict[str, list[dict[str, list[float]]]] = {"after": []}
    if before is not None:
        runs["before"] = []
    for i in range(args.rounds):
        order: list[tuple[str, Path | None]] = [("after", None)]
        if before is not None:
            order = [("before", before), ("after", None)] if i % 2 == 0 else \
                [("after", None), ("before", before)]
        for name, tree in order:
            runs[name].append(one_round(tree, args.cycles))
    med = {name: median_of(r) for name, r in runs.items()}
    if args.json:
        print(json.dumps(med, indent=2))
        return 0
    print(f"loop's own CPU per cycle on unixcan, nodes answered in the same process (not counted); "
          f"{args.cycles} cycles per round, median of {args.rounds} rounds per tree"
          + (f", alternated; before = {describe(before)}, after = {describe(HERE)}" if before is not None else ""))
    if before is None:
        print("  phase       p50     p99    mean (us)")
        for p in PHASES:
            a = med["after"][p]
            print(f"  {p:9s} {a[0]:6.1f}  {a[1]:6.1f}  {a[2]:6.1f}")
        return 0
    print("  phase       before p50 / p99 / mean     after p50 / p99 / mean    ratio p50   p99  mean")
    for p in PHASES:
        b, a = med["before"][p], med["after"][p]
        ratios = "  ".join(f"{x / y:5.2f}" if y > 0 else "    -" for x, y in zip(b, a))
        print(f"  {p:9s}  {b[0]:7.1f} {b[1]:7.1f} {b[2]:7.1f}    {a[0]:7.1f} {a[1]:7.1f} {a[2]:7.1f}    {ratios}")
    print("  (ratio = before / after: > 1 means this tree is faster)")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_cycle"))
