"""Which strike shapes give the adaptive law a faster tool than H: scripted strikes, no participants.

The same scripted strike (one synthetic hand of the population's mean
parameters, its strategy fixed, no learning, no motor noise in the strike's
sizes) runs one dynamic block with H (DC), L (DR) and A (DA) on the compiled
batch, for a grid of strike shapes along the dimensions the participants can
choose (:mod:`dyrac.experiment.participants.synthetic`, :mod:`dyrac.experiment.participants.learning`):

* ``pause``: the forward sub-movement's onset after the backswing's end; a
  negative pause starts it before the backswing ended, the two minimum-jerk
  sub-movements overlap and superimpose (Flash and Henis 1991; Morasso and
  Mussa-Ivaldi 1982): the hand reverses without stopping;
* ``overshoot``: how far beyond the target the forward swing aims, which sets
  where the impact falls on the hand's velocity profile (a large overshoot:
  before its peak, the hand still accelerating; a small one: after it);
* ``backswing_time``: a fast or slow backswing (its size is the population's).

Printed per shape: the median over the block's trials of the maximum output
velocity with H, L and A, A - H, where A falls (below H, between H and L,
above both), and when the impact came relative to the hand's velocity peak
(ms; negative: before it). Then where the learned strikes fall: the
study's 24 participants (``--seed``, default 1) run the training and reference
phases as ``dyrac experiment`` runs them, and each one's strategy for DC, DR
and DA at the end (the learner rebuilt from the trials) is summarised as the
median and range over participants.

Run: ``python benchmarks/strike_shapes.py [--trials 6] [--seed 1] [--record]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
from pathlib import Path

import numpy as np

import results_page  # benchmarks/results_page.py: --record

from dyrac.experiment.simulation.batch import BlockJob, run_blocks
from dyrac.experiment.participants.synthetic import POPULATION, Participant
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.harness.config import load_config

PAGE = results_page.ROOT / "docs" / "experiment" / "strikes.md"
NAME = "strike_shapes"
MODES = {"H": "DC", "L": "DR", "A": "DA"}
PAUSES = (0.04, 0.0, -0.05, -0.10, -0.15)  #: s
OVERSHOOTS = (0.05, 0.15, 0.35, 0.80)  #: rad
BACKSWING_TIMES = (0.20, 0.35)  #: s
SEED = 7


def hand(pause: float, overshoot: float, backswing_time: float) -> Participant:
    """The population's mean participant with this strike strategy and no scatter in it."""
    mean = {k: v[0] for k, v in POPULATION.items()}
    p = Participant(number=1, **mean)
    return dataclasses.replace(p, pause=pause, overshoot=overshoot, backswing_time=backswing_time,
                               strike_jitter=0.0, effort=1.0, learning_rate=0.0)


def impact_offsets(run) -> list[float]:
    """ms from the hand's forward velocity peak to the impact, per impacting trial (negative: the
    impact came before the peak, the hand still accelerating; the peak is looked for up to 60 ms
    after the impact, while the hand goes on through the target)."""
    cols = run.trace.as_dict()
    t, hv = cols["t"], cols["handle_vel"]
    out = []
    for r in run.records:
        if not r.impacted or r.impact_time is None:
            continue
        t_imp = r.t_start + float(r.impact_time)
        sel = (t >= r.t_start) & (t <= t_imp + 0.06)
        if not sel.any():
            continue
        i = int(np.argmax(hv[sel]))
        out.append(1000.0 * (t_imp - t[sel][i]))
    return out


def run_grid(trials: int) -> list[dict]:
    cfg, protocol = load_config(), load_study_protocol()
    specs = {s.condition: s for s in protocol.blocks(1, ("reference",), trials) if s.task == "dynamic"}
    jobs = []
    shapes = list(itertools.product(BACKSWING_TIMES, OVERSHOOTS, PAUSES))
    for n, (tb, over, pause) in enumerate(shapes):
        person = hand(pause, over, tb)
        for mode, cond in MODES.items():
            jobs.append(BlockJob(specs[cond], person, SEED, key=(n, mode), record_trace=True))
    runs = run_blocks(cfg, protocol, jobs, width=len(jobs), record_trace=True)
    by = {run.job.key: run for run in runs}
    out = []
    for n, (tb, over, pause) in enumerate(shapes):
        row = {"backswing_time": tb, "overshoot": over, "pause": pause}
        for mode in MODES:
            run = by[(n, mode)]
            v = [r.max_output_velocity for r in run.records if r.max_output_velocity is not None]
            row[mode] = float(np.median(v)) if v else float("nan")
            if mode == "A":
                off = impact_offsets(run)
                row["impact_after_peak_ms"] = float(np.median(off)) if off else float("nan")
                hv = [r.max_handle_velocity for r in run.records if r.max_handle_velocity is not None]
                row["hand"] = float(np.median(hv)) if hv else float("nan")
        h, lo, a = row["H"], row["L"], row["A"]
        row["where"] = ("above both" if a > max(h, lo) else "between" if a > min(h, lo)
                        else "below both")
        out.append(row)
    return out


def learned(seed: int, jobs: int) -> dict[str, dict[str, list[float]]]:
    """Per dynamic condition, every participant's strategy after the reference phase."""
    import tempfile
    from types import SimpleNamespace

    from dyrac.experiment.domain.store import read_trials
    from dyrac.experiment.runs.study import StudyOptions, run_simulated_study

    protocol = load_study_protocol()
    with tempfile.TemporaryDirectory(prefix="dyrac-strikes-") as tmp:
        opts = StudyOptions(seed=seed, traces=False, jobs=jobs,
                            phases=("familiarization", "training", "reference"))
        run_simulated_study(tmp, load_config(), protocol, opts, progress=False)
        rows = read_trials(Path(tmp) / "trials.csv")
    by_block: dict[tuple[int, str, int], list] = {}
    for r in rows:
        by_block.setdefault((r["participant"], r["phase"], r["block"]), []).append(SimpleNamespace(**r))
    out: dict[str, dict[str, list[float]]] = {c: {} for c in MODES.values()}
    for p in sorted({r["participant"] for r in rows}):
        learner = Participant.draw(p, seed).learner(seed)
        for spec in protocol.blocks(p, ("training", "reference")):
            recs = sorted(by_block.get((p, spec.phase, spec.block), []), key=lambda r: r.trial)
            learner.replay(recs)
        for cond in MODES.values():
            for k, v in learner.strategy("dynamic", cond).items():
                out[cond].setdefault(k, []).append(v)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    results_page.add_record_option(ap)
    ap.add_argument("--trials", type=int, default=6, help="trials per shape and setting (default 6)")
    ap.add_argument("--seed", type=int, default=1, help="the study whose learned strikes are shown")
    ap.add_argument("--jobs", type=int, default=2, help="processes for that study (default 2)")
    args = ap.parse_args()
    rows = run_grid(args.trials)
    print(f"scripted strikes: the population's mean hand (strike speed "
          f"{POPULATION['strike_speed'][0]:.1f} rad/s, backswing {POPULATION['backswing'][0]:.2f} rad), "
          f"{args.trials} trials per shape and setting, median maximum output velocity (rad/s)")
    print(f"{'back s':>6s} {'over':>5s} {'pause':>6s} {'H':>6s} {'L':>6s} {'A':>6s} {'A-H':>6s} "
          f"{'A > H':>5s} {'A is':>10s} {'hand':>5s} {'impact-peak ms':>14s}")
    for r in rows:
        print(f"{r['backswing_time']:6.2f} {r['overshoot']:5.2f} {r['pause']:+6.2f} {r['H']:6.2f} "
              f"{r['L']:6.2f} {r['A']:6.2f} {r['A'] - r['H']:+6.2f} {'yes' if r['A'] > r['H'] else 'no':>5s} "
              f"{r['where']:>10s} {r['hand']:5.1f} {r['impact_after_peak_ms']:+14.0f}")
    n_above = sum(r["A"] > r["H"] for r in rows)
    overl = [r for r in rows if r["pause"] < 0]
    stop = [r for r in rows if r["pause"] >= 0]
    print(f"A above H in {n_above} of {len(rows)} shapes: {sum(r['A'] > r['H'] for r in overl)} of "
          f"{len(overl)} with overlapping sub-movements (pause < 0), {sum(r['A'] > r['H'] for r in stop)} "
          f"of {len(stop)} with a stop at the reversal (pause >= 0)")
    got = learned(args.seed, args.jobs)
    print(f"learned strikes of the study's participants (seed {args.seed}) after the reference "
          f"phase, median [range] over participants:")
    for mode, cond in MODES.items():
        print(f"  {mode} ({cond}): " + ", ".join(
            f"{k} {np.median(v):.3g} [{min(v):.3g}, {max(v):.3g}]" for k, v in got[cond].items()))
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, NAME, PAGE))
