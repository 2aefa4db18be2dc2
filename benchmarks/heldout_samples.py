"""The simulated study on samples the fit never saw, beside the paper.

The participants' parameters are fitted on a few samples of 24 (the seeds in
``experiment/participants/participant_fit.toml``'s ``[samples]``, H and L only). This runs
the whole study (24 participants, every phase, every trial, the compiled
batch, as ``dyrac experiment --seed N --no-traces``) on other seeds, analyses
each sample as ``dyrac analyze`` does and prints, beside the paper's value:

* per measure, statistic and setting (H, L, A, A*): the median over the
  samples of each sample's median over participants, the range over the
  samples, whether the paper's value lies inside that range, and the median's
  ratio to the paper's;
* how much one sample of 24 scatters: the range over samples relative to
  their median;
* per test (L-H, A-H, A-L, A*-H, A*-L on every statistic): the median over
  samples of the median paired difference, its range, how many samples have
  the paper's sign and how many are significant, with the paper's difference,
  CI and p;
* per sample, how many verdicts are the paper's under its rule (p only) and
  under the directional rule.

A seed the fit saw is refused. ``--record`` writes what it prints into its
block of ``docs/experiment/heldout.md``.

Run: ``python benchmarks/heldout_samples.py [--seeds 2-7] [--jobs 2] [--record]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import results_page  # benchmarks/results_page.py: --record

from dyrac.experiment.analysis import report as an
from dyrac.cli.fit import seeds_arg
from dyrac.experiment.runs.fit import seen_seeds
from dyrac.experiment.participants.synthetic import FIT_PATH
from dyrac.experiment.domain.paper import PAPER
from dyrac.experiment.domain.store import read_trials, study_conditions
from dyrac.experiment.runs.study import StudyOptions, run_simulated_study
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.harness.config import load_config

PAGE = results_page.ROOT / "docs" / "experiment" / "heldout.md"
NAME = "heldout_samples"
SHORT = {"High": "H", "Low": "L", "Adaptive": "A", "Adaptive*": "A*"}


def run_sample(seed: int, jobs: int, trials: int | None) -> an.Analysis:
    cfg, protocol = load_config(), load_study_protocol()
    with tempfile.TemporaryDirectory(prefix="dyrac-heldout-") as tmp:
        opts = StudyOptions(seed=seed, traces=False, jobs=jobs, trials_per_block=trials)
        run_simulated_study(tmp, cfg, protocol, opts, progress=False)
        rows = read_trials(Path(tmp) / "trials.csv", study_conditions(Path(tmp)))
    return an.analyze(rows)


def _f(v: float) -> str:
    return an._fmt_v(v)


def report(seeds: list[int], samples: list[an.Analysis], fit_seeds: tuple[int, ...]) -> list[str]:
    out = [f"held-out samples: seeds {', '.join(map(str, seeds))} ({len(seeds)} samples of "
           f"{len(samples[0].participants)} participants, every phase); the fit saw seeds "
           f"{', '.join(map(str, fit_seeds)) or '(none recorded)'}", ""]
    out += ["Per setting: the median over samples of each sample's median over participants, "
            "the range over samples, the paper's value, whether it lies inside the range, "
            "median / paper, and the range / median (one sample's scatter).", ""]
    head = (f"{'measure':25s} {'stat':6s} {'set':3s} {'median':>7s} {'range':>17s} {'paper':>7s} "
            f"{'inside':>6s} {'ratio':>6s} {'scatter':>7s}")
    out.append(head)
    within = {"H/L": [], "A/A*": []}
    for m in an.MEASURES:
        for stat in ("median", m.best_name):
            for s in an.SETTINGS:
                vals = [a.setting(m.name, stat, s) for a in samples]
                if any(v is None for v in vals):
                    continue
                v = np.array([x.value for x in vals]) * m.scale
                med, lo, hi = float(np.median(v)), float(v.min()), float(v.max())
                pv = PAPER.summary(m.name, stat, s) * m.scale
                degenerate = (m.name, stat, s) in an.PAPER_DEGENERATE
                inside = "yes" if lo <= pv <= hi else "no"
                ratio = med / pv if pv else float("nan")
                if stat == "median":
                    within["H/L" if s in ("High", "Low") else "A/A*"].append(ratio)
                out.append(f"{m.name + ' ' + m.unit:25s} {stat:6s} {SHORT[s]:3s} {_f(med):>7s} "
                           f"{'[' + _f(lo) + ', ' + _f(hi) + ']':>17s} {_f(pv):>7s}"
                           f"{'*' if degenerate else ' '}{inside:>5s} {ratio:6.2f} "
                           f"{(hi - lo) / med:7.2f}")
    out += ["(* the paper's value is degenerate: every A* 10th-percentile interval in its figure "
            "data is [0, 0])", ""]
    hl = np.abs(np.array(within["H/L"]) - 1.0)
    out.append(f"H/L medians (8): median over samples within {100 * hl.max():.0f} % of the paper "
               f"on every one ({int((hl <= 0.05).sum())} of 8 within 5 %, "
               f"{int((hl <= 0.10).sum())} within 10 %)")
    per_sample = []
    for a in samples:
        r = [a.setting(m.name, "median", s).value / PAPER.summary(m.name, "median", s)
             for m in an.MEASURES for s in ("High", "Low")]
        per_sample.append(np.abs(np.array(r) - 1.0))
    n10 = [int((x <= 0.10).sum()) for x in per_sample]
    out.append(f"one sample's H/L medians within 10 % of the paper: {', '.join(map(str, n10))} of 8 "
               f"(samples in order); its worst ratio off by {100 * max(x.max() for x in per_sample):.0f} %")
    out += ["", "Tests: the median over samples of the median paired difference, its range, the "
            "samples with the paper's sign, the samples with p < 0.05; the paper's difference, "
            "CI and p.", ""]
    out.append(f"{'hyp':5s} {'measure':25s} {'stat':6s} {'pair':6s} {'median':>7s} {'range':>17s} "
               f"{'sign':>5s} {'p<.05':>5s}   paper")
    n = len(samples)
    for m in an.MEASURES:
        for stat in ("median", m.best_name):
            for first, second, _hp, _hd in an.PAIRS:
                rs = [a.pair(m.name, stat, first, second) for a in samples]
                d = np.array([r.median_diff for r in rs]) * m.scale
                pp = PAPER.pair(m.name, stat, first, second)
                same = sum(1 for r in rs if an.opposite_sign(r) is False)
                sig = sum(1 for r in rs if r.significant)
                pair = f"{SHORT[first]}-{SHORT[second]}"
                paper = (f"{an._signed(float(pp['median_diff']))} [{pp['ci'][0]:g}, {pp['ci'][1]:g}] "
                         f"p {an._fmt_paper_p(pp)}") if pp else ""
                out.append(f"{rs[0].hypothesis:5s} {m.name + ' ' + m.unit:25s} {stat:6s} {pair:6s} "
                           f"{an._signed(float(np.median(d))):>7s} "
                           f"{'[' + _f(d.min()) + ', ' + _f(d.max()) + ']':>17s} {same:>2d}/{n:<2d} "
                           f"{sig:>2d}/{n:<2d}  {paper}")
    out += ["", "Verdicts as the paper's, per sample: under the paper's rule (p only) on the 20 "
            "medians and all 40 tests; under the directional rule the same.", ""]
    for seed, a in zip(seeds, samples):
        g = an.agreement(a)
        (pm, pn), (pa, pan) = g.count("paper", "median"), g.count("paper", "all")
        (dm, dn), (da, dan) = g.count("directional", "median"), g.count("directional", "all")
        out.append(f"seed {seed:3d}: paper's rule {pm}/{pn} medians, {pa}/{pan} all; directional "
                   f"{dm}/{dn}, {da}/{dan}; effects of the paper's opposite sign {len(g.opposite)}: "
                   + ", ".join(f"{r.hypothesis} {r.measure}/{r.statistic} "
                               f"{SHORT[r.first]}-{SHORT[r.second]}" for r in g.opposite))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    results_page.add_record_option(ap)
    ap.add_argument("--seeds", type=seeds_arg, default=(2, 3, 4, 5, 6, 7),
                    help="the held-out samples (default 2-7)")
    ap.add_argument("--jobs", type=int, default=2, help="processes per study (default 2)")
    ap.add_argument("--trials", type=int, default=None,
                    help="trials per block (default: the protocol's; only for a quick look)")
    args = ap.parse_args()
    fit_seeds = seen_seeds(FIT_PATH)
    seen = sorted(set(args.seeds) & set(fit_seeds))
    if seen:
        print(f"error: --seeds {', '.join(map(str, seen))}: the fit saw these samples "
              f"({FIT_PATH.name}); they are not held out", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    samples = []
    for seed in args.seeds:
        samples.append(run_sample(seed, args.jobs, args.trials))
        print(f"  seed {seed}: done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    for line in report(list(args.seeds), samples, fit_seeds):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, NAME, PAGE))
