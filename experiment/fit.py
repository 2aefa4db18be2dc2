"""Fit the synthetic participants' free parameters to the paper's H and L results only.

``python -m dyrac.experiment.fit [--participants N] [--trials N] [--iterations N]
[--jobs N] [--out FILE]`` writes ``experiment/participant_fit.toml`` (or
``--out``), which :mod:`dyrac.experiment.operators` reads at import: the
population means of the free parameters and one spread factor. The adaptive
conditions (PA, DA) are never simulated or looked at here: A and A* are
predictions of the fitted model.

What is fitted (:data:`FREE`): six parameters, each paired with the one
H/L figure it moves most (the other parameters keep their literature values,
:data:`dyrac.experiment.operators.BASE_POPULATION`):

* ``reach_time`` (the primary reach's duration) <- travel time with H;
* ``arm_damping_ratio`` (how much the hand damps the handle, so how fast the
  soft tool's ringing dies) <- travel time with L;
* ``strike_speed`` (the fastest forward swing) <- output velocity with H,
  where the gain is about 1;
* ``overshoot`` (how far through the target the untrained strike aims: a
  swing still accelerating at the impact lets the stiff tool catch up less)
  <- gain with H;
* ``pause`` (the untrained pause at the reversal, which lets the soft
  tool's stored energy ring away) <- gain with L;
* ``spread`` (one factor on every between-participant s.d.) <- the
  geometric mean of the ratios of the interquartile ranges of the
  per-participant medians (all eight H/L figures).

ITAE and the output velocity with L are not paired with a parameter: they
follow, and the fit reports how close they came.

Targets: the paper's median over participants of the per-participant
medians for H and L and the interquartile ranges of those per-participant
medians, both computed from the paper's figure data
(:mod:`dyrac.experiment.paper`).

Procedure (repeatable: fixed seed, common random numbers in every
evaluation): a reduced protocol (training and reference phases, only the
H and L conditions PR, PC, DR, DC, the first ``--trials`` trials of each
block, ``--participants`` participants); then a diagonal secant iteration:
every parameter moves at once by its own figure's log ratio (paper /
simulated) divided by the parameter's elasticity (:data:`FREE` gives the
first guess of its sign and size; from the second step on it is the secant
of the last two evaluations, kept to the guessed sign and within a factor
of 4 of the guess), each step limited to +-40 % (the pause: +-0.02 s);
``--iterations`` evaluations in all; the evaluation with the smallest sum
of squared log residuals is written. One evaluation costs
participants x 8 blocks x trials; on two free cores 8 x 8 x 8 takes about
two minutes.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .operators import BASE_POPULATION, FIT_PATH, Participant, population_with
from .study_protocol import StudyProtocol, load_study_protocol

#: the free parameters: name -> (start, low, high, paired figure, first guess of the elasticity
#: d log(figure) / d log(parameter); for the pause d log(figure) / d pause in 1/s)
FREE = {"reach_time": (0.45, 0.25, 0.9, ("travel_time", "PR"), 0.8),
        "arm_damping_ratio": (0.45, 0.15, 1.2, ("travel_time", "PC"), -0.5),
        "strike_speed": (14.0, 7.0, 30.0, ("max_output_velocity", "DC"), 0.9),
        "overshoot": (0.30, 0.10, 0.50, ("gain", "DC"), -0.15),
        "pause": (0.01, 0.0, 0.06, ("gain", "DR"), -4.0),
        "spread": (1.0, 0.3, 3.0, None, 1.0)}
LINEAR = {"pause"}  #: parameters moved additively (their start can be 0)
HL_CONDITIONS = ("PR", "PC", "DR", "DC")
SETTING = {"PR": "High", "PC": "Low", "DC": "High", "DR": "Low"}
MEASURES = (("travel_time", "PR"), ("travel_time", "PC"), ("itae", "PR"), ("itae", "PC"),
            ("max_output_velocity", "DC"), ("max_output_velocity", "DR"), ("gain", "DC"), ("gain", "DR"))
IQR_WEIGHT = 0.5


def paper_targets() -> dict[tuple[str, str], tuple[float, float]]:
    """(measure, condition) -> (paper's median of per-participant medians, their IQR), SI units."""
    from .paper import PAPER

    out = {}
    for m, cond in MEASURES:
        setting = SETTING[cond]
        per = np.array(PAPER.participants(m, "median", setting))
        q1, q3 = np.percentile(per, [25, 75])
        out[(m, cond)] = (float(np.median(per)), float(q3 - q1))
    return out


def population_for(x: dict[str, float]) -> dict[str, tuple[float, float, float, float]]:
    """The population with the free parameters' means set and every s.d. scaled by ``spread``."""
    over = {k: v for k, v in x.items() if k != "spread"}
    return population_with(BASE_POPULATION, over, x.get("spread", 1.0))


@dataclass(frozen=True)
class Setup:
    cfg: dict[str, Any]
    protocol_raw: dict[str, Any]
    participants: tuple[int, ...]
    trials: int
    seed: int


def _participant(job: tuple) -> list[dict[str, Any]]:
    """One participant through the reduced protocol; its reference-phase records as dicts."""
    from dataclasses import asdict

    from .simulate import run_block

    setup, population, p = job
    protocol = StudyProtocol(setup.protocol_raw)
    person = Participant.draw(p, setup.seed, population)
    learner = person.learner(setup.seed)
    out = []
    for spec in protocol.blocks(p, ("training", "reference"), setup.trials):
        if spec.condition not in HL_CONDITIONS:
            continue
        res = run_block(setup.cfg, protocol, spec, person, setup.seed, record_trace=False,
                        learner=learner)
        if spec.phase == "reference":
            out += [dict(asdict(r), participant=p) for r in res.records]
    return out


def evaluate(setup: Setup, x: dict[str, float], pool: Any = None) -> dict[tuple[str, str], tuple[float, float]]:
    """Simulated (median, IQR) of the per-participant medians for every target."""
    population = population_for(x)
    jobs = [(setup, population, p) for p in setup.participants]
    results = pool.map(_participant, jobs, chunksize=1) if pool is not None else map(_participant, jobs)
    rows = [r for part in results for r in part]
    return summarise(rows)


def summarise(rows: list[dict[str, Any]]) -> dict[tuple[str, str], tuple[float, float]]:
    """(measure, condition) -> (median, IQR) of per-participant medians (the analysis' rules:
    counted precision trials, unsettled ones at their lower bound; dynamic trials with an impact)."""
    from .analysis import MEASURES as AM, _values, percentile

    by_name = {m.name: m for m in AM}
    out = {}
    people = sorted({r["participant"] for r in rows})
    for mname, cond in MEASURES:
        meds = []
        for p in people:
            v, _ = _values(rows, by_name[mname], "reference", cond, p, "bound")
            if len(v):
                meds.append(percentile(v, 50.0))
        if not meds:
            out[(mname, cond)] = (math.nan, math.nan)
            continue
        q1, q3 = np.percentile(meds, [25, 75])
        out[(mname, cond)] = (float(np.median(meds)), float(q3 - q1))
    return out


def residuals(sim: dict, target: dict) -> np.ndarray:
    r = []
    for key in MEASURES:
        (sm, si), (tm, ti) = sim[key], target[key]
        r.append(math.log(sm / tm) if sm > 0 and sm == sm else 3.0)
    for key in MEASURES:
        (sm, si), (tm, ti) = sim[key], target[key]
        r.append(IQR_WEIGHT * (math.log(si / ti) if si > 0 and si == si else 3.0))
    return np.array(r)


def _figure(sim: dict, target: dict, pair: tuple[str, str] | None) -> float:
    """log(simulated / paper) of a parameter's figure (spread: the mean log IQR ratio)."""
    if pair is not None:
        return math.log(sim[pair][0] / target[pair][0]) if sim[pair][0] > 0 else math.nan
    logs = [math.log(sim[k][1] / target[k][1]) for k in MEASURES if sim[k][1] > 0]
    return float(np.mean(logs)) if logs else math.nan


def fit(setup: Setup, iterations: int, jobs: int, log=sys.stderr,
        out: Path | None = None) -> tuple[dict[str, float], dict, float]:
    """The diagonal secant iteration (module docstring); with ``out``, the best point so far is
    written after every evaluation (an interrupted fit keeps it)."""
    target = paper_targets()
    names = list(FREE)
    x = {n: FREE[n][0] for n in names}
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(jobs) if jobs > 1 else None
    best: tuple[float, dict, dict] | None = None
    prev: tuple[dict, dict] | None = None  # (x, figure residuals) of the last evaluation
    try:
        for it in range(max(1, iterations)):
            t0 = time.perf_counter()
            sim = evaluate(setup, x, pool)
            r = residuals(sim, target)
            cost = float(r @ r)
            fig = {n: _figure(sim, target, FREE[n][3]) for n in names}
            print(f"eval {it + 1}: cost {cost:.4f} ({time.perf_counter() - t0:.0f} s) "
                  + " ".join(f"{n}={v:.4g}" for n, v in x.items()), file=log, flush=True)
            print("   " + " ".join(f"{k[0]}/{k[1]}={sim[k][0]:.4g}({target[k][0]:.4g})"
                                   for k in MEASURES), file=log, flush=True)
            if best is None or cost < best[0]:
                best = (cost, dict(x), sim)
                if out is not None:
                    write_fit(out, best[1], sim, cost, setup, it + 1)
            new = dict(x)
            for n in names:
                start, lo, hi, _, guess = FREE[n]
                e = guess
                if prev is not None:
                    px, pf = prev
                    dxn = (x[n] - px[n]) if n in LINEAR else math.log(x[n] / px[n]) if px[n] > 0 else 0.0
                    if abs(dxn) > 1e-9 and fig[n] == fig[n] and pf[n] == pf[n]:
                        sec = (fig[n] - pf[n]) / dxn
                        if sec * guess > 0:
                            e = max(abs(guess) / 4, min(abs(guess) * 4, abs(sec))) * math.copysign(1, guess)
                if fig[n] != fig[n]:
                    continue
                step = -fig[n] / e
                if n in LINEAR:
                    new[n] = min(hi, max(lo, x[n] + max(-0.02, min(0.02, step))))
                else:
                    step = max(-math.log(1.4), min(math.log(1.4), step))
                    new[n] = min(hi, max(lo, x[n] * math.exp(step)))
            prev = (dict(x), fig)
            x = new
    finally:
        if pool is not None:
            pool.terminate()
    assert best is not None
    cost, xb, simb = best
    return xb, simb, cost


def write_fit(path: Path, x: dict[str, float], sim: dict, cost: float, setup: Setup,
              evaluation: int | None = None) -> None:
    """Write the fitted values (atomically: a temporary file, then a rename)."""
    target = paper_targets()
    lines = ["# Fitted free parameters of the synthetic participants (python -m dyrac.experiment.fit).",
             "# Fitted to the paper's H and L results only; A and A* are predictions.",
             f"# Reduced protocol: participants {setup.participants[0]}-{setup.participants[-1]}, "
             f"{setup.trials} trials per block, training + reference, PR PC DR DC; seed {setup.seed}.",
             f"# Cost (sum of squared log residuals): {cost:.4f}"
             + (f", at evaluation {evaluation}" if evaluation else ""), "",
             "[fitted]"]
    for k, v in x.items():
        lines.append(f"{k} = {v:.6g}")
    lines += ["", "# what the fit reached: [simulated median, paper median, simulated IQR, paper IQR]",
              "[reached]"]
    for key in MEASURES:
        (sm, si), (tm, ti) = sim[key], target[key]
        lines.append(f"{key[0]}_{key[1]} = [{sm:.6g}, {tm:.6g}, {si:.6g}, {ti:.6g}]")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dyrac.experiment.fit", description=__doc__.split("\n")[0])
    ap.add_argument("--participants", type=int, default=8, help="participants per evaluation (default 8)")
    ap.add_argument("--trials", type=int, default=8, help="trials per block (default 8; even)")
    ap.add_argument("--iterations", type=int, default=5, help="evaluations (default 5)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--seed", type=int, default=11, help="seed of the fit's participants (default 11)")
    ap.add_argument("--out", default=str(FIT_PATH), help=f"output file (default {FIT_PATH})")
    args = ap.parse_args(argv)
    if args.participants < 2 or args.trials < 2 or args.trials % 2 or args.jobs < 1 or args.iterations < 0:
        print("error: need --participants >= 2, an even --trials >= 2, --jobs >= 1, --iterations >= 0",
              file=sys.stderr)
        return 2
    from dyrac.harness.config import load_config

    # the fit starts from the literature values, not from an earlier fit
    setup = Setup(load_config(None, None), load_study_protocol(None).raw,
                  tuple(range(1, args.participants + 1)), args.trials, args.seed)
    try:
        x, sim, cost = fit(setup, args.iterations, args.jobs, out=Path(args.out))
    except KeyboardInterrupt:
        print(f"interrupted: {args.out} holds the best evaluation so far (if any)", file=sys.stderr)
        return 130
    print(f"wrote {args.out} (cost {cost:.4f})")
    return 0


def read_fit(path: Path = FIT_PATH) -> dict[str, float]:
    if not path.exists():
        return {}
    with path.open("rb") as f:
        return {k: float(v) for k, v in tomllib.load(f).get("fitted", {}).items()}


if __name__ == "__main__":
    sys.exit(main())
