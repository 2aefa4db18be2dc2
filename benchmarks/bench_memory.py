"""Peak resident memory of `dyrac sim` and `dyrac run` for 1x and 20x the bench time, side by side.

A run must not grow with its length: the trace streams to disk, the run
summary keeps peaks, not rows. Each variant runs as its own process (the
peak resident set size of that process, from ``wait4``), for ``--seconds``
and for 20 times that, alternated, best (lowest) of ``--repeat`` each:

* ``sim``: ``dyrac sim`` without a trace;
* ``sim --trace``: the same, writing the trace CSV;
* ``run --trace``: ``dyrac run --clock lockstep`` on python-can's ``virtual``
  bus, the simulated nodes serving in threads of the same process (there is
  no bus between processes on the host; the vcan tier has one). Lockstep
  keeps the 20x run short; the real-time clock keeps bounded buffers too.

Goal: the 20x figure within 10 % of the 1x figure.

Run: ``python benchmarks/bench_memory.py [--seconds 5] [--repeat 1] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

ROOT = Path(__file__).resolve().parents[1]

RUN_WITH_NODES = r"""
import sys, threading
from dyrac.harness.config import load_config
from dyrac.cli.main import main
sys.path.insert(0, sys.argv[1])
from tests.helpers import serve_nodes
cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": "mem-run",
                             "actuator.watchdog_timeout": 5.0, "handle.watchdog_timeout": 5.0,
                             "safety.relaxed_timing": True})
stop = threading.Event()
serve_nodes(cfg, stop)
code = main(sys.argv[2:])
stop.set()
sys.exit(code)
"""


def command(variant: str, seconds: float, folder: Path) -> list[str]:
    dyrac = [sys.executable, "-m", "dyrac.cli.main"]
    trace = ["--trace", str(folder / "t.csv")]
    if variant == "sim":
        return dyrac + ["sim", "--duration", str(seconds), "--json"]
    if variant == "sim --trace":
        return dyrac + ["sim", "--duration", str(seconds), "--json"] + trace
    if variant == "run --trace":
        return [sys.executable, "-c", RUN_WITH_NODES, str(ROOT), "run", "--interface", "virtual",
                "--channel", "mem-run", "--clock", "lockstep", "--duration", str(seconds),
                "--json"] + trace
    raise ValueError(variant)


def peak_rss_mb(cmd: list[str]) -> tuple[float, dict]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    out = proc.stdout.read()
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])}... failed ({proc.returncode}): {err.decode()[-300:]}")
    return usage.ru_maxrss / 1024.0, json.loads(out)  # ru_maxrss is in KiB on Linux


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--seconds", type=float, default=5.0, help="the 1x bench time (default 5 s)")
    ap.add_argument("--factor", type=float, default=20.0, help="the long run's multiple (default 20)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per variant and length (lowest kept)")
    ap.add_argument("--variants", default="sim,sim --trace,run --trace")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.variants.split(","):
            r: dict = {}
            for _ in range(args.repeat):
                for name, secs in (("1x", args.seconds), (f"{args.factor:g}x", args.seconds * args.factor)):
                    mb, summary = peak_rss_mb(command(variant, secs, Path(tmp)))
                    if name not in r or mb < r[name]["peak_rss_mb"]:
                        r[name] = {"peak_rss_mb": mb, "cycles": summary["cycles"],
                                   "stop_reason": summary["stop_reason"]}
            names = list(r)
            r["growth"] = r[names[1]]["peak_rss_mb"] / r[names[0]]["peak_rss_mb"] - 1.0
            result[variant] = r
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"peak resident memory, {args.seconds:g} s and {args.seconds * args.factor:g} s of bench time "
          f"(goal: within 10 %)")
    for variant, r in result.items():
        a, b = (v for k, v in r.items() if k != "growth")
        print(f"  {variant:<12} {a['peak_rss_mb']:7.1f} MB ({a['cycles']} cycles)   "
              f"{b['peak_rss_mb']:7.1f} MB ({b['cycles']} cycles)   {r['growth'] * 100:+5.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_memory"))
