"""Does the loop keep its deadline, as deployed? Its cost and lateness beside like-for-like floors.

    python benchmarks/bench_realtime.py [--duration 10] [--repeat 5] [--priority 80] [--cpu 1]

The loop runs as it is deployed: alone in its thread, against the simulated
nodes in two other processes (``dyrac sim-ecu --node actuator`` and
``--node handle``, pinned to the other CPUs, SCHED_FIFO ``--node-priority``)
behind a bus that crosses processes on this host (``unixcan``: the host has
no AF_CAN). So the loop's cycle holds only its own work: SYNC, read, update,
write, supervision and the hand-off to telemetry. Each repeat runs, one after
the other, ``--duration`` s each:

1. ``cyclictest`` (rt-tests): SCHED_FIFO ``--priority`` on ``--cpu``, 1000 us,
   memory locked: the machine's wake-up latency with no work at all;
2. the loop, telemetry and frame log off;
3. the loop, telemetry (a Rerun ``.rrd``) and the frame log (``.blf``) on,
   consumed in another process (:mod:`dyrac.telemetry.offload`; on ``unixcan``
   the consumer hears the frames on its own bus);
4. the floor with the loop's duty (``benchmarks/duty_floor.c``, built with
   ``cc``): the loop's pacing (sleep to ``loop.spin`` before each absolute
   deadline, spin the rest) and, every cycle, as much CPU work as the loop's
   mean cost per cycle in run 3, same CPU, same priority, memory locked;
5. run 3 again with the node processes moved onto the loop's CPU (below it in
   priority): a frame then wakes a process on the same CPU, not across CPUs,
   which on a virtual machine is much cheaper for the sender (the goals are
   judged on run 3).

For the loop it prints its own CPU time per cycle (the thread's CPU clock,
``time.thread_time_ns``, from its wake-up to its next wait: waiting for the
nodes' answers costs none; the kernel's work for its system calls counts) p50 / p99 / max,
its mean and its duty (mean work / period),
a per-phase breakdown (SYNC, read, update, write, hand-off), lateness p50 / p99
/ max and overruns; for every run the steal time the hypervisor took
(``/proc/stat``). Then the median of the repeats with their spread (min..max)
and the goals: loop CPU p99 <= 100 us, lateness p99 (telemetry and log on)
within the duty floor's p99 + 50 us, 0 overruns.

cyclictest: if it is missing and this runs as root, the script installs it
(``apt-get update`` then ``apt-get install -y rt-tests``); otherwise it says so.
SCHED_FIFO and mlockall need root (or CAP_SYS_NICE and RLIMIT_MEMLOCK); what
was in effect is printed.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
PHASES = ("sync", "read", "update", "write", "hand-off")


# -- the machine ----------------------------------------------------------------------------
def steal_jiffies() -> int:
    """Steal time of all CPUs so far (USER_HZ ticks), 0 where /proc/stat has none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) if len(fields) > 8 else 0
    except (OSError, ValueError, IndexError):
        return 0


class Steal:
    """Steal time over a run, in ms of all CPUs together."""

    def __enter__(self) -> "Steal":
        self.j0 = steal_jiffies()
        return self

    def __exit__(self, *exc: object) -> None:
        self.ms = (steal_jiffies() - self.j0) * 1000.0 / os.sysconf("SC_CLK_TCK")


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


def run_cyclictest(exe: str, duration: float, priority: int, cpu: int) -> dict[str, float]:
    loops = int(duration * 1000)
    cmd = [exe, "-q", "-m", "-t1", "-i", "1000", "-l", str(loops), "-h", "20000", "-a", str(cpu)]
    if priority:
        cmd += ["-p", str(priority)]
    with Steal() as st:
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
            "samples": int(n), "steal_ms": st.ms}


def build_floor(tmp: Path) -> Path | None:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        print("no C compiler (cc): the duty floor is not measured")
        return None
    exe = tmp / "duty_floor"
    subprocess.run([cc, "-O2", "-o", str(exe), str(ROOT / "benchmarks" / "duty_floor.c")], check=True)
    return exe


def run_floor(exe: Path, duty_us: float, spin_us: float, duration: float, priority: int,
              cpu: int) -> dict[str, float]:
    with Steal() as st:
        out = subprocess.run([str(exe), "1000", f"{duty_us:.1f}", f"{spin_us:.1f}", str(int(duration * 1000)),
                              str(priority), str(cpu)], capture_output=True, text=True,
                             timeout=duration * 3 + 30)
    p50, p99, mx, overruns, cycles = (int(x) for x in out.stdout.split())
    return {"p50": p50 / 1e3, "p99": p99 / 1e3, "max": mx / 1e3, "overruns": overruns, "cycles": cycles,
            "duty_us": duty_us, "steal_ms": st.ms}


# -- the nodes ------------------------------------------------------------------------------
def start_nodes(channel: str, cpus: set[int], priority: int) -> list[subprocess.Popen]:
    def place() -> None:  # in the child, before exec: the nodes' CPUs and scheduling
        if cpus:
            os.sched_setaffinity(0, cpus)
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError:
                pass

    procs = []
    for node, extra in (("actuator", ()), ("handle", ("--operator", "chirp"))):
        p = subprocess.Popen(DYRAC + ["sim-ecu", "-i", "unixcan", "-c", channel, "--node", node, *extra,
                                      "--relaxed-timing", "--sync-timeout", "5"],
                             stderr=subprocess.PIPE, text=True, preexec_fn=place)
        line = p.stderr.readline()
        if "dyrac sim-ecu:" not in line:
            p.kill()
            raise RuntimeError(f"sim-ecu did not start: {line}{p.stderr.read()}")
        procs.append(p)
    return procs


def move_nodes(procs: list[subprocess.Popen], cpus: set[int]) -> None:
    """Every thread of the node processes onto ``cpus``."""
    for p in procs:
        for tid in os.listdir(f"/proc/{p.pid}/task"):
            try:
                os.sched_setaffinity(int(tid), cpus)
            except OSError:
                pass


def stop_nodes(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# -- the loop's own cost, per cycle ---------------------------------------------------------
class CycleProbe:
    """Thread CPU time of every cycle and of its phases, read around the loop's own calls.

    The loop is not changed: its clock's ``wait`` and its master's ``sync``, ``read``,
    ``write`` and its listeners' ``on_cycle`` are wrapped on the instances. A cycle's cost is the thread's CPU time from the return of ``wait``
    (the wake-up) to the next call of ``wait``; ``update`` is what is in no wrapped phase
    (the controller, limits, supervision, the row).
    """

    def __init__(self, cycles: int) -> None:
        n = cycles + 64
        self.total = np.zeros(n, dtype=np.int64)
        self.phase = {name: np.zeros(n, dtype=np.int64) for name in PHASES}
        self.k = -1
        self.t_start = 0
        self.cycles = cycles

    def attach(self, loop) -> None:
        tt = time.thread_time_ns
        clock, master = loop.clock, loop.master
        wait = clock.wait
        total = self.total
        n = len(total)

        def timed_wait(k: int) -> None:
            t = tt()
            if 0 <= self.k < n:
                total[self.k] = t - self.t_start
            wait(k)
            self.k += 1
            self.t_start = tt()

        clock.wait = timed_wait

        def timed(fn, name):
            acc = self.phase[name]

            def inner(*a):
                t = tt()
                r = fn(*a)
                k = self.k
                if k < n:
                    acc[k] += tt() - t
                return r
            return inner

        self.wrapped = [(master, "sync"), (master, "read"), (master, "write")]
        master.sync = timed(master.sync, "sync")
        master.read = timed(master.read, "read")
        master.write = timed(master.write, "write")
        for lst in loop.listeners:
            if hasattr(lst, "on_cycle"):
                lst.on_cycle = timed(lst.on_cycle, "hand-off")
                self.wrapped.append((lst, "on_cycle"))

    def detach(self) -> None:
        """The instances' own methods back (the rig's master serves the next run)."""
        for obj, name in self.wrapped:
            delattr(obj, name)

    def figures(self, cycles: int) -> dict[str, float]:
        c = min(cycles, len(self.total)) - 1  # the last cycle's end is the shutdown's first wait
        tot = self.total[1:c] / 1e3  # the first cycle pays the run's start-up
        out = {"cpu_p50": float(np.percentile(tot, 50)), "cpu_p99": float(np.percentile(tot, 99)),
               "cpu_max": float(tot.max()), "cpu_mean": float(tot.mean())}
        named = np.zeros_like(tot)
        for name in PHASES:
            v = self.phase[name][1:c] / 1e3
            if name != "update":
                named += v
            out[f"{name}_p50"], out[f"{name}_p99"] = float(np.percentile(v, 50)), float(np.percentile(v, 99))
        # update: the controller plus everything of the cycle outside the other phases
        rest = tot - named
        out["update_p50"], out["update_p99"] = float(np.percentile(rest, 50)), float(np.percentile(rest, 99))
        return out


def probe_cost() -> float:
    """CPU us per reading of the thread's CPU clock (a cycle's total holds eight, ten with telemetry)."""
    tt = time.thread_time_ns
    n = 20000
    t0 = tt()
    for _ in range(n):
        tt()
    return (tt() - t0) / n / 1e3


def run_loop(rig, cfg: dict, duration: float, priority: int, cpu: int, telemetry: bool,
             tmp: Path) -> dict[str, float]:
    from dyrac.harness.realtime import RealtimePhase, RealtimeSettings
    from dyrac.telemetry.offload import start_offload

    off = start_offload(cfg, str(tmp / "bench.rrd"), None, False, str(tmp / "bench.blf"),
                        name="bench_realtime") if telemetry else None
    probe = CycleProbe(int(round(duration * 1000)))
    settings = RealtimeSettings(priority=priority, cpus=(cpu,), lock_memory=True, freeze_gc=True)
    with Steal() as st, RealtimePhase(settings) as phase:
        try:
            res = rig.run(cfg, duration, listeners=[off] if off else [], observer=probe.attach)
        finally:
            probe.detach()
    stats = off.finish() if off else None
    t = res.timing
    out = {"p50": t.lateness_p50 * 1e6, "p99": t.lateness_p99 * 1e6, "max": t.lateness_max * 1e6,
           "overruns": t.overruns, "cycles": res.cycles, "stop": res.stop_reason or "",
           "missing": res.missing_inputs, "warnings": "; ".join(phase.warnings),
           "in_effect": phase.in_effect, "steal_ms": st.ms}
    out.update(probe.figures(res.cycles))
    out["duty"] = out["cpu_mean"] / (rig.master.period * 1e6)
    if stats is not None:
        out.update(rows=stats.consumed_rows, frames=stats.logged_frames,
                   dropped=stats.dropped_rows + stats.dropped_frames)
    return out


# -- the report -----------------------------------------------------------------------------
def spread(values: list[float], fmt: str = "{:.1f}") -> str:
    v = sorted(values)
    med = float(np.median(v))
    return f"{fmt.format(med)} ({fmt.format(v[0])}..{fmt.format(v[-1])})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_record_option(ap)
    ap.add_argument("--duration", type=float, default=10.0, help="s per run (default 10)")
    ap.add_argument("--repeat", type=int, default=5, help="repeats (default 5; medians are shown)")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the loop (0: none)")
    ap.add_argument("--node-priority", type=int, default=70, help="SCHED_FIFO priority of the nodes (0: none)")
    ap.add_argument("--cpu", type=int, default=(os.cpu_count() or 1) - 1,
                    help="the loop's CPU (and cyclictest's, the floor's); the nodes get the others")
    args = ap.parse_args()

    from dyrac.harness.config import load_config
    from dyrac.harness.rig import BusRig

    exe = ensure_cyclictest()
    others = set(range(os.cpu_count() or 1)) - {args.cpu} or {args.cpu}
    channel = f"bench-{os.getpid()}"
    cfg = load_config(None, {"bus.interface": "unixcan", "bus.channel": channel})
    root = os.geteuid() == 0
    print(f"{os.cpu_count()} CPUs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"{args.repeat} x {args.duration:g} s per run; loop on CPU {args.cpu} SCHED_FIFO "
          f"{args.priority or 'off'}, nodes (2 processes, unixcan) on CPU {','.join(map(str, sorted(others)))} "
          f"SCHED_FIFO {args.node_priority or 'off'}; mlockall; " + ("as root" if root else
          "not root: SCHED_FIFO and mlockall need CAP_SYS_NICE and RLIMIT_MEMLOCK"))
    print(f"loop: mode {cfg['impedance']['mode']}, operator chirp, spin {cfg['loop']['spin'] * 1e6:.0f} us, "
          f"answer window {cfg['loop']['read_timeout_realtime'] * 1e6:.0f} us; "
          f"thread CPU clock reading {probe_cost():.2f} us (8-10 per cycle inside the totals)")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        floor_exe = build_floor(tmp)
        nodes = start_nodes(channel, others, args.node_priority)
        try:
            with BusRig(cfg, realtime=True) as rig:
                for line in rig.verify_identity(timeout=2.0):
                    print(f"warning: {line}")
                for rep in range(args.repeat):
                    ct = run_cyclictest(exe, args.duration, args.priority, args.cpu) if exe else None
                    off = run_loop(rig, cfg, args.duration, args.priority, args.cpu, False, tmp)
                    on = run_loop(rig, cfg, args.duration, args.priority, args.cpu, True, tmp)
                    fl = run_floor(floor_exe, on["cpu_mean"], cfg["loop"]["spin"] * 1e6, args.duration,
                                   args.priority, args.cpu) if floor_exe else None
                    move_nodes(nodes, {args.cpu})
                    try:
                        beside = run_loop(rig, cfg, args.duration, args.priority, args.cpu, True, tmp)
                    finally:
                        move_nodes(nodes, others)
                    rows.append((ct, off, on, fl, beside))
                    report_repeat(rep, ct, off, on, fl, beside)
        finally:
            stop_nodes(nodes)
    report_summary(rows)
    return 0


def report_repeat(rep: int, ct, off, on, fl, beside) -> None:
    if ct is not None:
        print(f"[{rep + 1}] cyclictest (no work)        lateness p50 {ct['p50']:6.1f}  p99 {ct['p99']:6.1f}  "
              f"max {ct['max']:7.0f} us; steal {ct['steal_ms']:.0f} ms")
    if fl is not None:
        print(f"[{rep + 1}] floor, duty {fl['duty_us']:5.1f} us        lateness p50 {fl['p50']:6.1f}  "
              f"p99 {fl['p99']:6.1f}  max {fl['max']:7.0f} us, {fl['overruns']} overruns; "
              f"steal {fl['steal_ms']:.0f} ms")
    for name, r in (("loop, telemetry+log off", off), ("loop, telemetry+log on ", on),
                    ("  same, nodes beside it", beside)):
        extra = f"; {r['rows']} rows, {r['frames']} frames logged, {r['dropped']} dropped" if "rows" in r else ""
        print(f"[{rep + 1}] {name}    lateness p50 {r['p50']:6.1f}  p99 {r['p99']:6.1f}  max {r['max']:7.0f} us, "
              f"{r['overruns']} overruns of {r['cycles']}, {r['missing']} missing inputs; steal "
              f"{r['steal_ms']:.0f} ms{extra}")
        print(f"      CPU per cycle p50 {r['cpu_p50']:5.1f}  p99 {r['cpu_p99']:5.1f}  max {r['cpu_max']:6.0f} us "
              f"(mean {r['cpu_mean']:.1f}), duty {r['duty'] * 100:4.1f} %; p50/p99 "
              + ", ".join(
                  f"{ph} {r[ph + '_p50']:.1f}/{r[ph + '_p99']:.1f}" for ph in PHASES))
        if r["stop"]:
            print(f"      stopped: {r['stop']}")
    if off["warnings"]:
        print(f"    warnings: {off['warnings']}")


def report_summary(rows) -> None:
    n = len(rows)
    print()
    print(f"median (min..max) over {n} repeats:")
    ct = [r[0] for r in rows if r[0] is not None]
    fl = [r[3] for r in rows if r[3] is not None]
    if ct:
        print(f"  cyclictest           lateness p99 {spread([c['p99'] for c in ct], '{:.0f}')} us, "
              f"max {spread([c['max'] for c in ct], '{:.0f}')} us")
    if fl:
        print(f"  duty floor           lateness p99 {spread([f['p99'] for f in fl])} us, max "
              f"{spread([f['max'] for f in fl], '{:.0f}')} us, overruns {spread([f['overruns'] for f in fl], '{:.0f}')}")
    for i, name in ((1, "loop, telemetry off"), (2, "loop, telemetry on "), (4, "nodes beside loop  ")):
        rs = [r[i] for r in rows]
        print(f"  {name}  lateness p99 {spread([r['p99'] for r in rs])} us, max "
              f"{spread([r['max'] for r in rs], '{:.0f}')} us, overruns {spread([r['overruns'] for r in rs], '{:.0f}')}")
        print(f"  {'':21}CPU per cycle p50 {spread([r['cpu_p50'] for r in rs])}, p99 "
              f"{spread([r['cpu_p99'] for r in rs])}, max {spread([r['cpu_max'] for r in rs], '{:.0f}')} us, "
              f"duty {spread([r['duty'] * 100 for r in rs])} %")
        print(f"  {'':21}p99 per phase: " + ", ".join(
            f"{ph} {np.median([r[ph + '_p99'] for r in rs]):.1f}" for ph in PHASES) + " us")
    steal = [r[k]["steal_ms"] for r in rows for k in range(5) if r[k] is not None]
    print(f"  steal time per run: {spread(steal, '{:.0f}')} ms of all CPUs")
    on = [r[2] for r in rows]
    cpu99 = float(np.median([r["cpu_p99"] for r in on]))
    late99 = float(np.median([r["p99"] for r in on]))
    overruns = float(np.median([r["overruns"] for r in on]))
    print(f"goal: loop CPU per cycle p99 {cpu99:.1f} us <= 100 us: {'met' if cpu99 <= 100 else 'NOT met'}")
    if fl:
        floor99 = float(np.median([f["p99"] for f in fl]))
        print(f"goal: lateness p99 {late99:.1f} us (telemetry and log on) <= duty floor p99 + 50 = "
              f"{floor99 + 50:.1f} us: {'met' if late99 <= floor99 + 50 else 'NOT met'}")
    print(f"goal: overruns {overruns:.0f} (median, telemetry and log on) = 0: "
          f"{'met' if overruns == 0 else 'NOT met'}")


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_realtime"))
