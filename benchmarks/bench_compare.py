"""Lockstep speed of this tree against an older checkout, alternated in one run.

The machine is shared and noisy: only runs taken side by side say anything.
This script runs the in-process lockstep bench (``dyrac sim``'s main job,
trace kept in memory, as ``bench_core.py`` does) in a fresh interpreter per
run, alternating this tree and the other one, ``--rounds`` times per mode,
and prints the best and the median per cycle of each, and their ratio.

The other tree is any checkout of the project, e.g. the commit before a
restructure::

    git worktree add /tmp/before ff48d2a
    python benchmarks/bench_compare.py --before /tmp/before

It is run with this interpreter and ``PYTHONPATH`` set to that tree, so it
needs no install of its own: a tree whose layer folders are mapped into
``dyrac`` (``pyproject.toml``'s package-dir) is laid out as installed in a
temporary folder of symbolic links first, since otherwise this tree's own
editable install would supply every ``dyrac.*`` module the other tree's
``dyrac/`` folder does not hold. Each run prints where its loop module came
from, and a run of the wrong tree stops the benchmark (trees from before the
one ``dyrac`` namespace used top-level packages; both layouts are recognised).

Run: ``python benchmarks/bench_compare.py --before DIR [--seconds 3] [--rounds 5] [--json]``.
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

#: one run, in a fresh interpreter: prints the wall and CPU time per cycle in us
PROBE = r"""
import sys, time
mode, seconds = sys.argv[1], float(sys.argv[2])
try:
    from dyrac.harness.rig import SimRig as Rig
    from dyrac.harness.config import load_config
    from dyrac.loop.trace import Trace
except ImportError:  # a tree from before the dyrac namespace and the harness layer
    from dyrac.bench import SimBench as Rig
    from dyrac.config import load_config
    from loop.trace import Trace
import dyrac.loop.runner as _where
cfg = load_config()
with Rig(cfg) as rig:
    rig.run(cfg, 0.2, mode=mode, trace=Trace())  # warm-up: imports, first frames
    c0 = time.thread_time()
    r = rig.run(cfg, seconds, mode=mode, trace=Trace())
    cpu = time.thread_time() - c0
assert r.stop_reason is None, r.stop_reason
print(_where.__file__)
print(r.wall_time_s / r.cycles * 1e6, cpu / r.cycles * 1e6)
"""

HERE = Path(__file__).resolve().parents[1]


def installed_layout(tree: Path, base: Path) -> Path:
    """``base``, holding ``dyrac/`` as installed from ``tree``: symbolic links to the files of
    ``tree/dyrac`` and to each layer folder ``pyproject.toml`` maps into it; ``tree`` itself when
    it maps nothing (an older layout)."""
    import tomllib

    try:
        meta = tomllib.loads((tree / "pyproject.toml").read_text())
        mapping = meta["tool"]["setuptools"]["package-dir"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return tree
    pkg = base / "dyrac"
    pkg.mkdir(parents=True)
    for entry in (tree / "dyrac").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for name, folder in mapping.items():
        if name.startswith("dyrac."):
            (pkg / name.split(".", 1)[1]).symlink_to(tree / folder)
    return base


def one_run(tree: Path | None, mode: str, seconds: float, path: Path | None = None) -> tuple[float, float]:
    """One probe of ``tree`` (None: this tree, as installed), imported from ``path``."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(path or tree)
    out = subprocess.run([sys.executable, "-c", PROBE, mode, str(seconds)], env=env,
                         capture_output=True, text=True, check=False,
                         cwd=str(path or tree or HERE))  # "-c" puts the working folder first on sys.path
    if out.returncode != 0:
        raise SystemExit(f"run in {tree or HERE} failed: {out.stderr.strip().splitlines()[-1:]}")
    *_, where, figures = out.stdout.strip().splitlines()
    expected = (tree or HERE).resolve()
    if not Path(where).resolve().is_relative_to(expected):
        raise SystemExit(f"bench_compare: the run meant for {expected} imported {where}: it would "
                         "measure the wrong tree")
    wall, cpu = figures.split()
    return float(wall), float(cpu)


def compare_mode(mode: str, before: Path, layout: Path, rounds: int, seconds: float) -> dict:
    """``rounds`` alternated runs of each tree in ``mode``: best, median and their ratios."""
    runs: dict[str, list[tuple[float, float]]] = {"before": [], "after": []}
    for i in range(rounds):
        order = (("before", before), ("after", None)) if i % 2 == 0 else \
            (("after", None), ("before", before))
        for name, tree in order:
            runs[name].append(one_run(tree, mode, seconds, layout if tree is not None else None))
    r: dict = {}
    for name, v in runs.items():
        wall, cpu = [w for w, _ in v], [c for _, c in v]
        r[name] = {"best_us": min(wall), "median_us": statistics.median(wall),
                   "cpu_best_us": min(cpu), "cpu_median_us": statistics.median(cpu), "runs": v}
    for key in ("best_us", "median_us", "cpu_best_us", "cpu_median_us"):
        r[f"ratio_{key[:-3]}"] = r["before"][key] / r["after"][key]
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--before", required=True, metavar="DIR", help="the other checkout")
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--rounds", type=int, default=5, help="alternated runs per tree and mode")
    ap.add_argument("--modes", default="H,L,A", help="impedance modes (default H,L,A)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    before = Path(args.before).resolve()
    if not (before / "loop" / "runner.py").is_file():
        raise SystemExit(f"{before}: not a checkout of the project (no loop/runner.py)")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        layout = installed_layout(before, Path(tmp))
        result = {mode: compare_mode(mode, before, layout, args.rounds, args.seconds)
                  for mode in args.modes.split(",")}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"lockstep, {args.seconds:g} s simulated per run, {args.rounds} alternated runs per tree "
          f"and mode; before = {before}")
    print("  mode   wall per cycle, best (median)                  CPU per cycle, best (median)")
    print("         before          after          ratio            before          after          ratio")
    for mode, r in result.items():
        b, a = r["before"], r["after"]
        print(f"  {mode:4s}   {b['best_us']:5.1f} ({b['median_us']:5.1f})  {a['best_us']:5.1f} "
              f"({a['median_us']:5.1f})  {r['ratio_best']:.3f} ({r['ratio_median']:.3f})    "
              f"{b['cpu_best_us']:5.1f} ({b['cpu_median_us']:5.1f})  {a['cpu_best_us']:5.1f} "
              f"({a['cpu_median_us']:5.1f})  {r['ratio_cpu_best']:.3f} ({r['ratio_cpu_median']:.3f})")
    print("  (us; ratio = before / after: > 1 means this tree is faster; 20x real time is 50 us per cycle)")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_compare"))
