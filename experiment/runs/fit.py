"""Fit the synthetic participants' free parameters to the paper's H and L results only.

``dyrac fit [--participants N] [--trials N] [--iterations N] [--jobs N]
[--seeds LIST] [--out FILE]`` (:mod:`dyrac.cli.fit`) writes
``experiment/participants/participant_fit.toml`` (or ``--out``), which :mod:`dyrac.experiment.participants.synthetic` reads at import: the
population means of the free parameters and one spread factor. The adaptive
conditions' results (PA, DA) are never looked at here: A and A* are
predictions of the fitted model. Their training blocks are simulated, as
practice: a participant's learning history is the study's (a condition met
for the first time starts from the strategy last used for its task, so what
a participant practised with A shapes its first H and L trials), but nothing
they score enters the cost.

What is fitted (:data:`FREE`): twelve population means and one spread factor
(the other parameters keep their literature values,
:data:`dyrac.experiment.participants.synthetic.BASE_POPULATION`). Each is listed with the
H/L figure it moves most, though the fit moves them all together:

* ``reach_time`` (the primary reach's duration): travel time with H;
* ``homing_time`` (the slow landing after it): travel time against ITAE (a
  long landing at a small error adds travel time and little ITAE);
* ``correction_time`` (a corrective sub-movement's duration): travel time
  and ITAE with H;
* ``undershoot`` (how short of the target the primary reach aims): ITAE;
* ``arm_stiffness`` and ``arm_damping_ratio`` (the hand's hold on the handle
  in reaches: how much of the soft tool's ringing the hand lets through and
  how fast it dies): travel time and ITAE with L;
* ``strike_speed`` (the fastest forward swing): output velocity with H,
  where the gain is about 1;
* ``overshoot`` (how far through the target the untrained strike aims: a
  swing still accelerating at the impact lets the stiff tool catch up less):
  gain with H;
* ``pause`` (the untrained pause at the reversal, which lets the soft
  tool's stored energy ring away): gain with L;
* ``backswing_time`` (the untrained backswing's duration): output velocity
  with L;
* ``tolerance`` (how close the cursor must look before a correction is
  skipped) and ``check_interval`` (how often the participant looks again):
  how long the soft tool's ringing is waited out, so travel time and ITAE
  with L;
* ``spread`` (one factor on every between-participant s.d.): the
  interquartile ranges of the per-participant medians.

Targets: for travel time, ITAE, output velocity and gain with H and with L,
the paper's median over participants of the per-participant medians and the
interquartile range of those medians, from the paper's figure data
(:mod:`dyrac.experiment.domain.paper`). Residuals: the log ratio simulated / paper
of each median, and of each IQR with weight :data:`IQR_WEIGHT` (log 1.1 / log 2:
each residual in units of its goal, a median within 10 %, an IQR within a
factor of 2).

Procedure (repeatable: fixed seed, common random numbers in every evaluation).
One evaluation simulates the participants through the training and reference
phases, every condition in the study's order, learning from trial to trial as
in the study, on the compiled batch (:mod:`dyrac.experiment.simulation.batch`), and
scores the reference phase's H and L blocks (PR, PC, DR, DC) by the analysis'
rules (familiarization shows no score, so nothing is learned there, and the
task switch comes after the reference phase: neither is simulated). The
participants are several samples of 24 (``--seeds``, default
:data:`DEFAULT_SEEDS`: four samples, 96 people), pooled into one population
whose median and IQR of per-participant medians are scored: one sample of 24
scatters by more than the goals (a sample's median moves by 4-39 %
from seed to seed), so a fit on one sample fits that sample's draw, not the
population. The study's own sample (seed 1, the default of ``dyrac
experiment``) and every other seed are never seen by the fit; the held-out
samples are judged by ``benchmarks/heldout_samples.py``. The iteration is Levenberg-Marquardt on the
parameters in log units (the pause in seconds): a forward-difference Jacobian
(steps of :data:`STEP`), the damped normal equations, each step limited to
+-50 % (the pause: +-0.02 s) and kept within each parameter's bounds (a
parameter at a bound that the step would push past it is held, and the step
solved for the others); a step that does not lower the cost is refused and the
damping raised. ``--iterations`` Jacobians in all; the evaluation with the
smallest cost is written after every improvement (an interrupted fit keeps
it). The Jacobian's evaluations run side by side in ``--jobs`` processes.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dyrac.hal import files

from dyrac.experiment.domain.study_protocol import StudyProtocol
from dyrac.experiment.participants.synthetic import BASE_POPULATION, FIT_PATH, Participant, population_with

#: the free parameters: name -> (start, low, high, the figure it moves most, or None); the bounds
#: lie within the population's clip range (BASE_POPULATION), so every value written is in effect
FREE = {"reach_time": (0.45, 0.30, 0.65, ("travel_time", "PR")),
        "homing_time": (0.25, 0.10, 0.60, ("travel_time", "PR")),
        "correction_time": (0.20, 0.12, 0.30, ("itae", "PR")),
        "undershoot": (0.04, 0.005, 0.30, ("itae", "PC")),
        "arm_stiffness": (25.0, 10.0, 45.0, ("itae", "PC")),
        "arm_damping_ratio": (0.45, 0.2, 0.8, ("travel_time", "PC")),
        "strike_speed": (14.0, 7.0, 30.0, ("max_output_velocity", "DC")),
        "overshoot": (0.30, 0.10, 0.90, ("gain", "DC")),
        "pause": (0.01, 0.0, 0.06, ("gain", "DR")),
        "backswing_time": (0.20, 0.12, 0.35, ("max_output_velocity", "DR")),
        "tolerance": (0.018, 0.008, 0.027, ("itae", "PC")),
        "check_interval": (0.25, 0.15, 0.40, ("travel_time", "PC")),
        "spread": (1.0, 0.3, 3.0, None)}
LINEAR = {"pause"}  #: parameters moved additively (their start can be 0)
#: the Jacobian's step: log units (20 %: the cost is a little rough at finer scales), the pause in seconds
STEP = {"pause": 0.015}
LOG_STEP = math.log(1.2)
HL_CONDITIONS = ("PR", "PC", "DR", "DC")
SETTING = {"PR": "High", "PC": "Low", "DC": "High", "DR": "Low"}
MEASURES = (("travel_time", "PR"), ("travel_time", "PC"), ("itae", "PR"), ("itae", "PC"),
            ("max_output_velocity", "DC"), ("max_output_velocity", "DR"), ("gain", "DC"), ("gain", "DR"))
#: the IQRs' residuals weigh by the goals' tolerances: a median is to be within 10 % of the
#: paper's, an IQR within a factor of 2, so an IQR off by 2x weighs as a median off by 10 %
IQR_WEIGHT = math.log(1.1) / math.log(2.0)
#: the samples of the shipped fit: four of 24 participants (96 in all); the study's sample
#: (seed 1) and every other seed are samples the fit never saw
DEFAULT_SEEDS = (101, 102, 103, 104)


def paper_targets() -> dict[tuple[str, str], tuple[float, float]]:
    """(measure, condition) -> (paper's median of per-participant medians, their IQR), SI units."""
    from dyrac.experiment.domain.paper import PAPER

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
    participants: tuple[int, ...]  #: participant numbers of every sample
    trials: int | None  #: trials per block (None: the protocol's)
    seeds: tuple[int, ...]  #: one sample of ``participants`` per seed, pooled into one population


def _evaluate(job: tuple) -> dict[tuple[str, str], tuple[float, float]]:
    """Every participant through the reduced protocol on the batch; (median, IQR) per target."""
    from dataclasses import asdict

    from dyrac.experiment.simulation.batch import BlockJob, run_chains

    setup, x = job
    protocol = StudyProtocol(setup.protocol_raw)
    population = population_for(x)
    chains = []
    for seed in setup.seeds:
        for p in setup.participants:
            person = Participant.draw(p, seed, population)
            learner = person.learner(seed)
            chains.append([BlockJob(spec, person, seed, key=(seed, p), record_trace=False,
                                    learner=learner)
                           for spec in protocol.blocks(p, ("training", "reference"), setup.trials)])
    runs = run_chains(setup.cfg, protocol, chains, width=len(chains), record_trace=False)
    for run in runs:  # a halted block leaves a participant without the blocks it scores
        if run.halted is not None:
            from dyrac.experiment.simulation.lockstep import BlockFailed

            raise BlockFailed(f"{run.job.spec.key} (participant {run.job.key}): the loop stopped: "
                              f"{run.halted}")
    # scored: the H and L blocks of the reference phase only (the A blocks are practice here)
    rows = [dict(asdict(r), participant=run.job.key) for run in runs
            if run.job.spec.phase == "reference" and run.job.spec.condition in HL_CONDITIONS
            for r in run.records]
    return summarise(rows)


def evaluate(setup: Setup, x: dict[str, float], pool: Any = None) -> dict[tuple[str, str], tuple[float, float]]:
    """Simulated (median, IQR) of the per-participant medians for every target."""
    return evaluate_many(setup, [x], pool)[0]


def evaluate_many(setup: Setup, xs: list[dict[str, float]], pool: Any = None) -> list[dict]:
    """:func:`evaluate` of several points, side by side in ``pool``'s processes when given."""
    jobs = [(setup, x) for x in xs]
    return list(pool.map(_evaluate, jobs, chunksize=1) if pool is not None else map(_evaluate, jobs))


def summarise(rows: list[dict[str, Any]]) -> dict[tuple[str, str], tuple[float, float]]:
    """(measure, condition) -> (median, IQR) of per-participant medians (the analysis' rules:
    counted precision trials, unsettled ones at their lower bound; dynamic trials with an impact)."""
    from dyrac.experiment.analysis.report import MEASURES as AM, _values, percentile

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


def cost_of(r: np.ndarray) -> float:
    return float(r @ r)


def _encode(x: dict[str, float]) -> np.ndarray:
    return np.array([x[n] if n in LINEAR else math.log(x[n]) for n in FREE])


def _decode(theta: np.ndarray) -> dict[str, float]:
    out = {}
    for n, v in zip(FREE, theta):
        _, lo, hi, _ = FREE[n]
        out[n] = min(hi, max(lo, float(v) if n in LINEAR else math.exp(float(v))))
    return out


def _projected_step(a: np.ndarray, g: np.ndarray, theta: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray) -> np.ndarray:
    """The damped Gauss-Newton step ``a d = -g`` with the parameters held that sit at a bound
    and would be pushed past it (their share of the step would only be clipped away)."""
    free = np.ones(len(theta), dtype=bool)
    d = np.zeros(len(theta))
    for _ in range(len(theta)):
        d = np.zeros(len(theta))
        if free.any():
            d[free] = np.linalg.solve(a[np.ix_(free, free)], -g[free])
        out = free & (((theta >= hi - 1e-12) & (d > 0)) | ((theta <= lo + 1e-12) & (d < 0)))
        if not out.any():
            break
        free &= ~out
    return d


def fit(setup: Setup, iterations: int, jobs: int, log=sys.stderr, out: Path | None = None,
        start: dict[str, float] | None = None, started_from: str | None = None,
        earlier: tuple[int, ...] = ()) -> tuple[dict[str, float], dict, float]:
    """Levenberg-Marquardt on the free parameters (module docstring) from ``start`` (default:
    the literature values); with ``out``, the best point so far is written after every
    improvement."""
    target = paper_targets()
    names = list(FREE)
    theta = _encode({n: (start or {}).get(n, FREE[n][0]) for n in names})
    ctx = multiprocessing.get_context("spawn")
    # workers leave Ctrl-C to this process (which ends them): no traceback from each of them
    jobs = min(jobs, len(names))  # a Jacobian's columns are the work: never more workers
    pool = ctx.Pool(jobs, initializer=signal.signal, initargs=(signal.SIGINT, signal.SIG_IGN)) \
        if jobs > 1 else None
    t_start = time.perf_counter()
    evals = 0

    def report(tag: str, x: dict, sim: dict, cost: float) -> None:
        print(f"{tag}: cost {cost:.4f} ({time.perf_counter() - t_start:.0f} s, {evals} evaluations) "
              + " ".join(f"{n}={v:.4g}" for n, v in x.items()), file=log, flush=True)
        print("   " + " ".join(f"{k[0]}/{k[1]}={sim[k][0]:.4g}({target[k][0]:.4g})" for k in MEASURES),
              file=log, flush=True)

    try:
        x = _decode(theta)
        sim = evaluate(setup, x, None)
        evals += 1
        r = residuals(sim, target)
        best = (cost_of(r), x, sim)
        report("start", x, sim, best[0])
        if out is not None:
            write_fit(out, x, sim, best[0], setup, evals, started_from, earlier)
        lam = 1e-2
        for it in range(max(0, iterations)):
            steps = np.array([STEP.get(n, LOG_STEP) for n in names])
            points = []
            for j in range(len(names)):
                th = theta.copy()
                th[j] += steps[j]
                # at an upper bound, difference downward
                if _decode(th)[names[j]] == _decode(theta)[names[j]]:
                    th[j] = theta[j] - steps[j]
                points.append(th)
            sims = evaluate_many(setup, [_decode(th) for th in points], pool)
            evals += len(points)
            jac = np.column_stack([(residuals(sj, target) - r) / (th - theta)[j]
                                   for j, (sj, th) in enumerate(zip(sims, points))])
            jtj, jtr = jac.T @ jac, jac.T @ r
            limit = np.array([0.02 if n in LINEAR else math.log(1.5) for n in names])
            lo = _encode({n: FREE[n][1] if FREE[n][1] > 0 or n in LINEAR else 1e-9 for n in names})
            hi = _encode({n: FREE[n][2] for n in names})
            for _attempt in range(3):
                a = jtj + lam * np.diag(np.diag(jtj) + 1e-9)
                d = _projected_step(a, jtr, theta, lo, hi)
                d = np.clip(d, -limit, limit)
                cand = _encode(_decode(theta + d))  # within the bounds
                xc = _decode(cand)
                sc = evaluate(setup, xc, None)
                evals += 1
                rc = residuals(sc, target)
                if cost_of(rc) < cost_of(r):
                    theta, r, x, sim = cand, rc, xc, sc
                    lam = max(1e-4, lam / 3)
                    break
                lam *= 4
            report(f"iteration {it + 1}", x, sim, cost_of(r))
            if cost_of(r) < best[0]:
                best = (cost_of(r), x, sim)
                if out is not None:
                    write_fit(out, x, sim, best[0], setup, evals, started_from, earlier)
    finally:
        if pool is not None:
            pool.terminate()
    cost, xb, simb = best
    return xb, simb, cost


def write_fit(path: Path, x: dict[str, float], sim: dict, cost: float, setup: Setup,
              evaluation: int | None = None, started_from: str | None = None,
              earlier: tuple[int, ...] = ()) -> None:
    """Write the fitted values (atomically: a temporary file, then a rename)."""
    target = paper_targets()
    lines = [FIT_HEADER,
             "# Fitted to the paper's H and L results only; A and A* are predictions.",
             f"# Protocol: participants {setup.participants[0]}-{setup.participants[-1]} of "
             f"{len(setup.seeds)} samples (seeds {' '.join(map(str, setup.seeds))}), pooled; "
             f"{setup.trials or 'all'} trials per block, training + reference (scored: PR PC DR DC).",
             f"# Cost (sum of squared log residuals): {cost:.4f}"
             + (f", at evaluation {evaluation}" if evaluation else "")
             + (f" of a fit started from the values of {started_from}" if started_from else ""), "",
             "[fitted]"]
    for k, v in x.items():
        lines.append(f"{k} = {v:.6g}")
    ident, digest = setup_key(setup)
    lines += ["", "# what the fit ran on: --start refuses a fit of another DBC, configuration or protocol",
              "[setup]", f'dbc_identity = "{ident}"', f'setup_sha256 = "{digest}"']
    lines += ["", "# the samples the fit saw (a study on any other seed is held out)", "[samples]",
              f"seeds = [{', '.join(map(str, setup.seeds))}]",
              "# seeds the earlier fits of this chain saw (--start), so not held out either",
              f"earlier = [{', '.join(map(str, earlier))}]",
              f"participants = {len(setup.participants)}"]
    lines += ["", "# what the fit reached: [simulated median, paper median, simulated IQR, paper IQR]",
              "[reached]"]
    for key in MEASURES:
        (sm, si), (tm, ti) = sim[key], target[key]
        lines.append(f"{key[0]}_{key[1]} = [{sm:.6g}, {tm:.6g}, {si:.6g}, {ti:.6g}]")
    files.write_atomic(path, ("\n".join(lines) + "\n").encode())  # a full disk leaves the last whole file


#: the first line of every fit's file: what ``--out`` may overwrite without ``--force``
FIT_HEADER = "# Fitted free parameters of the synthetic participants (dyrac fit)."
#: the header of the fits written before the command was ``dyrac fit`` (still a fit's file)
_OLD_HEADER = "# Fitted free parameters of the synthetic participants (python -m dyrac.experiment.fit)."
files.register("fit", "a fit's file (starting with its header line)",
               lambda p, b: b.startswith((FIT_HEADER.encode(), _OLD_HEADER.encode())))


def check_fit_out(out: Path, start: str | None, force: bool) -> None:
    """``--out`` through the package's one door: never the start file, a shipped file other
    than the shipped fit, or an existing file that is not a fit (unless ``force``)."""
    from dyrac.dbc.protocol import DEFAULT_DBC
    from dyrac.harness.config import DEFAULTS_PATH

    from dyrac.experiment.domain.paper import PATH as PAPER_PATH
    from dyrac.experiment.domain.study_protocol import STUDY_PROTOCOL_PATH

    inputs = [("--start file", start), ("shipped configuration", DEFAULTS_PATH),
              ("shipped DBC", DEFAULT_DBC), ("shipped protocol", STUDY_PROTOCOL_PATH),
              ("shipped paper results", PAPER_PATH)]
    files.check_outputs([files.Output("--out", out, "fit")], inputs, force)


def setup_key(setup: Setup) -> tuple[str, str]:
    """What a fit is keyed on: the DBC's protocol identity, and a SHA-256 of the configuration's
    and the study protocol's content (canonical JSON), so a fit started from another one
    (``--start``) continues the same problem or is refused."""
    import hashlib
    import json

    from dyrac.harness.parts import protocol_from

    text = json.dumps({"config": setup.cfg, "protocol": setup.protocol_raw}, sort_keys=True, default=str)
    return str(protocol_from(setup.cfg).identity), hashlib.sha256(text.encode()).hexdigest()


def check_start(path: Path, setup: Setup) -> str | None:
    """Refuse (``ValueError``) a ``--start`` fit made on another DBC, configuration or protocol;
    a warning (returned) for a fit too old to say what it ran on."""
    with path.open("rb") as f:
        recorded = tomllib.load(f).get("setup")
    if recorded is None:
        return f"{path.name} does not say which DBC and configuration it was fitted on (an older fit)"
    ident, digest = setup_key(setup)
    if recorded.get("dbc_identity") != ident:
        raise ValueError(f"fitted with the protocol identity {recorded.get('dbc_identity')}, this fit "
                         f"runs on {ident}: start from the literature values or from a fit of this DBC")
    if recorded.get("setup_sha256") != digest:
        raise ValueError("fitted with another configuration or study protocol: start from the "
                         "literature values or from a fit of this setup")
    return None


def seen_seeds(path: Path = FIT_PATH) -> tuple[int, ...]:
    """Every sample a fit's file was fitted on: its ``[samples]`` seeds and the earlier fits'."""
    if not path.exists():
        return ()
    with path.open("rb") as f:
        samples = tomllib.load(f).get("samples", {})
    return tuple(dict.fromkeys(int(v) for v in [*samples.get("seeds", ()), *samples.get("earlier", ())]))


def read_fit(path: Path = FIT_PATH, strict: bool = False) -> dict[str, float]:
    """The ``[fitted]`` values of a fit's file ({} if there is none; ``strict``: the file must
    exist and name only free parameters, each within its bounds)."""
    if not path.exists():
        if strict:
            raise FileNotFoundError(f"no such file: {path}")
        return {}
    with path.open("rb") as f:
        values = {k: float(v) for k, v in tomllib.load(f).get("fitted", {}).items()}
    if strict:
        for k, v in values.items():
            if k not in FREE:
                raise ValueError(f"{k} is not a free parameter ({', '.join(FREE)})")
            if not FREE[k][1] <= v <= FREE[k][2]:
                raise ValueError(f"{k} = {v:g} is outside [{FREE[k][1]:g}, {FREE[k][2]:g}]")
    return values

