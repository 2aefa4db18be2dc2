"""How long the ``dyrac`` command takes to start, beside Python itself and cantools, in one run.

Each command is started as a new process, ``--repeat`` times in turn (one
round runs every command once, so a burst of load on the shared machine hits
all of them alike); the figure is the median wall time from ``exec`` to exit.
Printed as absolute times and as ratios to ``python -c pass`` (the floor any
Python command pays) and to ``cantools --version`` (a Python CAN tool).

Targets on the project's 2-core machine: ``dyrac --version`` and ``dyrac --help``
at most 0.3 s, ``dyrac sim --duration 0.1`` at most 1 s.

Run: ``python benchmarks/bench_startup.py [--repeat 15] [--json] [--record]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    return str(BIN / name) if (BIN / name).exists() else (shutil.which(name) or name)


#: (label, argv, target in s or None)
COMMANDS = (
    ("python -c pass", [sys.executable, "-c", "pass"], None),
    ("cantools --version", [_tool("cantools"), "--version"], None),
    ("dyrac --version", [_tool("dyrac"), "--version"], 0.3),
    ("dyrac --help", [_tool("dyrac"), "--help"], 0.3),
    ("dyrac sim --duration 0.1", [_tool("dyrac"), "sim", "--duration", "0.1"], 1.0),
)


def once(argv: list[str]) -> float:
    t0 = time.perf_counter()
    out = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"bench_startup: {' '.join(argv)} failed ({out.returncode}): {out.stderr.strip()}")
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="rounds (default 15)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    add_record_option(ap)
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be at least 1")
    times: dict[str, list[float]] = {label: [] for label, _, _ in COMMANDS}
    for _label, argv, _ in COMMANDS:  # warm the file cache once
        once(argv)
    for _ in range(args.repeat):
        for label, argv, _ in COMMANDS:
            times[label].append(once(argv))
    median = {label: statistics.median(ts) for label, ts in times.items()}
    floor, cantools = median["python -c pass"], median["cantools --version"]
    rows = []
    for label, _, target in COMMANDS:
        m = median[label]
        rows.append({"command": label, "median_s": round(m, 4), "min_s": round(min(times[label]), 4),
                     "x_python": round(m / floor, 2), "x_cantools": round(m / cantools, 2),
                     "target_s": target, "within_target": None if target is None else m <= target})
    meta = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.node()}, "
            f"{os.cpu_count()} cores, Python {platform.python_version()}", "repeat": args.repeat,
            "load_average": [round(x, 2) for x in os.getloadavg()]}
    if args.json:
        print(json.dumps({"meta": meta, "rows": rows}, indent=2))
        return 0
    print(f"start-up, median of {args.repeat} rounds ({meta['date']}, {meta['machine']}, "
          f"load average {meta['load_average'][0]:g})")
    print(f"{'command':<28} {'median':>8} {'min':>8} {'x python':>9} {'x cantools':>11}  target")
    for r in rows:
        target = "" if r["target_s"] is None else \
            f"<= {r['target_s']:g} s {'ok' if r['within_target'] else 'MISSED'}"
        print(f"{r['command']:<28} {r['median_s']:>7.3f}s {r['min_s']:>7.3f}s {r['x_python']:>9.2f} "
              f"{r['x_cantools']:>11.2f}  {target}")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_startup"))
