"""The paper's analysis of a study: per-participant statistics, Wilcoxon tests, hypotheses.

Input: ``trials.csv`` of a study (:mod:`dyrac.experiment.domain.store`), simulated or run
on the bench. The paper's "Statistical Evaluation", step by step:

1. **Settings.** Precision: High = PR, Low = PC, Adaptive = PA of the
   reference phase, Adaptive* = PA of the task-switch phase. Dynamic: High =
   DC, Low = DR, Adaptive = DA, Adaptive* = DA of the task-switch phase. The
   training phase is not analysed (as in the paper).
2. **Values.** Precision: travel time and ITAE of the counted trials (the
   second of each pair, 0.3 rad from the previous target; 10 per block).
   A counted trial that never settled has no travel time; by default
   (``unsettled="bound"``) it enters with the lower bound it proves
   (:mod:`dyrac.experiment.domain.measures`), which ranks it among the slowest without
   inventing a value larger than the data show (this understates how bad
   such trials were, so it works against hypothesis B1); ``"drop"`` leaves
   them out. Trials without any movement are left out. Dynamic: maximum
   output velocity and gain of every trial with an impact.
3. **Per participant and setting**: the median (typical performance) and,
   for "very good trials", the 10th percentile for the precision measures
   (lower is better) and the 90th for the dynamic ones (higher is better),
   with the paper's percentile definition (MATLAB's ``prctile``: with 10
   values the 10th percentile lies midway between the best and the second
   best; numpy's ``hazen`` method). The per-participant 95 % confidence
   interval of that statistic (the error bars of the figures) is
   :func:`quantile_ci`: distribution-free, from the order statistics at the
   real-valued ranks where the order statistic's (beta) distribution puts
   2.5 % beyond the quantile on each side. The same statistics, and their
   CIs, summarise each setting over the participants (the median over
   participants of the per-participant medians and of the 10th/90th
   percentiles).
4. **Pairs.** Low-High (B1, B2), Adaptive-High (H1.1, H1.3), Adaptive-Low
   (H1.2, H1.4), Adaptive*-High (H2.1, H2.3), Adaptive*-Low (H2.2, H2.4),
   over the participants that have both settings: Wilcoxon's signed-rank
   test (two-sided, exact: :func:`scipy.stats.wilcoxon` with
   ``method="exact"``, as the paper's p-values are; zero differences
   dropped) of the paired per-participant statistics; the effect size is
   the median of the paired differences (first minus second), its 95 %
   confidence interval a percentile bootstrap over participants
   (:func:`scipy.stats.bootstrap`, 10 000 resamples, seeded: the same data
   give the same interval), the paper's method.
5. **Verdicts** at alpha = 0.05, under two rules side by side.
   *The paper's rule* (:data:`PAPER_RULE`), exactly as its "Statistical
   Evaluation" states it: "H1.1 and H1.4 (no significant difference in
   performance between adaptive setting and reference setting results) are
   supported if the null-hypothesis of Wilcoxon's signed-rank test could not
   be rejected at the 5 %-level. H1.2 and H1.3 (significantly better
   performance of adaptive setting results than counter-reference setting
   results) are supported if the null-hypothesis of Wilcoxon's signed-rank
   test could be rejected at a level better than 5 %." (lines 962-963; H2.1
   to H2.4 are the same tests on the task switch, line 964). The rule looks
   at p only, not at the sign of the difference. B1 and B2 have no rule of
   their own; the paper's results read a significant Low - High difference as
   "supporting hypothesis B1" and none as "contradicting" it (lines 1761,
   1767), so the same direction-blind rule: supported when p < 0.05.
   *The directional rule* adds the sign to the hypotheses that expect a
   difference (B1, B2, H1.2, H1.3, H2.2, H2.3): supported when p < 0.05 and
   the median difference points the expected way (B1: Low - High shows High
   better; the others: the first setting better). The two differ only where
   a difference is significant and of the unexpected sign. The paper's own
   verdicts follow its rule; a simulated effect of the sign opposite to the
   paper's is listed by :func:`agreement` whatever the verdicts.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from scipy import stats

ALPHA = 0.05
BOOTSTRAP = 10_000
SETTINGS = ("High", "Low", "Adaptive", "Adaptive*")
#: (task, setting) -> (phase, condition)
SETTING_SOURCE = {
    ("precision", "High"): ("reference", "PR"),
    ("precision", "Low"): ("reference", "PC"),
    ("precision", "Adaptive"): ("reference", "PA"),
    ("precision", "Adaptive*"): ("task_switch", "PA"),
    ("dynamic", "High"): ("reference", "DC"),
    ("dynamic", "Low"): ("reference", "DR"),
    ("dynamic", "Adaptive"): ("reference", "DA"),
    ("dynamic", "Adaptive*"): ("task_switch", "DA"),
}


@dataclass(frozen=True)
class Measure:
    name: str  #: trials.csv column
    task: str
    label: str
    unit: str  #: unit of the tables
    scale: float  #: table value = value * scale
    lower_is_better: bool
    goal: float | None = None  #: the goal shown to the participants (plots)

    @property
    def best_q(self) -> float:
        """The "very good trials" percentile."""
        return 10.0 if self.lower_is_better else 90.0

    @property
    def best_name(self) -> str:
        return "p10" if self.lower_is_better else "p90"


MEASURES = (
    Measure("travel_time", "precision", "Travel time", "ms", 1000.0, True, 0.3),
    Measure("itae", "precision", "ITAE", "mrad s^2", 1000.0, True),
    Measure("max_output_velocity", "dynamic", "Maximum output velocity", "rad/s", 1.0, False, 10.0),
    Measure("gain", "dynamic", "Gain", "-", 1.0, False),
)

#: (first, second, hypothesis for precision, hypothesis for dynamic)
PAIRS = (
    ("Low", "High", "B1", "B2"),
    ("Adaptive", "High", "H1.1", "H1.3"),
    ("Adaptive", "Low", "H1.2", "H1.4"),
    ("Adaptive*", "High", "H2.1", "H2.3"),
    ("Adaptive*", "Low", "H2.2", "H2.4"),
)
#: hypotheses that expect a significant difference (the others expect none), and whether
#: the pair's first setting is the one expected to perform better
EXPECT_DIFFERENCE = {"B1": False, "B2": True, "H1.2": True, "H1.3": True, "H2.2": True, "H2.3": True}
HYPOTHESES = {
    "B1": "precision: high impedance better than low",
    "B2": "dynamic: low impedance better than high",
    "H1.1": "precision: adaptive no different from high",
    "H1.2": "precision: adaptive better than low",
    "H1.3": "dynamic: adaptive better than high",
    "H1.4": "dynamic: adaptive no different from low",
    "H2.1": "precision, task switch: adaptive* no different from high",
    "H2.2": "precision, task switch: adaptive* better than low",
    "H2.3": "dynamic, task switch: adaptive* better than high",
    "H2.4": "dynamic, task switch: adaptive* no different from low",
}


def percentile(x: np.ndarray, q: float) -> float:
    """The paper's percentile (MATLAB ``prctile``; numpy's ``hazen``)."""
    return float(np.percentile(x, q, method="hazen"))


def _upper_rank(n: int, q: float, a: float) -> float | None:
    """The real rank r (1..n) at which P(U_(r) >= q) = 1 - a, U_(r) ~ Beta(r, n + 1 - r) the
    r-th of n uniform order statistics; None when even the largest does not reach it."""
    from scipy.optimize import brentq

    def f(r: float) -> float:
        return float(stats.beta.sf(q, r, n + 1.0 - r)) - (1.0 - a)

    if f(float(n)) < 0.0:
        return None
    if f(1.0) >= 0.0:
        return 1.0
    return float(brentq(f, 1.0, float(n), xtol=1e-10))


def _at_rank(s: np.ndarray, r: float) -> float:
    i = int(math.floor(r))
    frac = r - i
    if i >= len(s):
        return float(s[-1])
    return float((1.0 - frac) * s[i - 1] + frac * s[i])


def quantile_ci(x: np.ndarray, q: float, conf: float = 0.95) -> tuple[float, float]:
    """Distribution-free confidence interval of the q-quantile (q in 0..1).

    The exact order-statistic interval (the one :func:`scipy.stats.quantile_test`'s
    ``confidence_interval`` gives) is conservative at the study's cell sizes: its
    coverage is 97-99 % at n = 10 and 20, as only whole ranks are available. Here
    each endpoint sits at the real-valued rank r where the beta distribution of the
    r-th order statistic's probability puts ``(1 - conf) / 2`` beyond the quantile
    (the binomial extended to real ranks), linearly interpolated between the two
    order statistics around it; its coverage is within about 1.5 points of ``conf``
    for n = 10..24 (``tests/test_analysis.py`` measures it). It lies inside
    quantile_test's interval.

    Where one side cannot be bounded at this n (the 10th percentile of 10 values:
    even the smallest value lies above it with probability 0.9^10 = 35 %), that
    side is open (NaN) and the other is one-sided at ``conf``.
    """
    s = np.sort(np.asarray(x, dtype=float))
    n = len(s)
    if n == 0:
        return math.nan, math.nan
    lo_r, up = ci_ranks(n, q, conf)
    hi = _at_rank(s, up) if up is not None else math.nan
    lo = _at_rank(s, lo_r) if lo_r is not None else math.nan
    return lo, hi


@functools.lru_cache(maxsize=256)
def ci_ranks(n: int, q: float, conf: float = 0.95) -> tuple[float | None, float | None]:
    """The real-valued ranks (1..n) of :func:`quantile_ci`'s endpoints; None: that side is open."""
    a = (1.0 - conf) / 2.0
    up = _upper_rank(n, q, a)
    lo_r = _upper_rank(n, 1.0 - q, a)  # the lower endpoint, counted from the top
    if up is None and lo_r is not None:
        lo_r = _upper_rank(n, 1.0 - q, 2.0 * a)
    elif lo_r is None and up is not None:
        up = _upper_rank(n, q, 2.0 * a)
    return (n + 1.0 - lo_r if lo_r is not None else None), up


@dataclass
class Cell:
    """One participant x setting x measure."""

    n: int
    median: float
    best: float
    median_ci: tuple[float, float]
    best_ci: tuple[float, float]
    unsettled: int = 0


@dataclass
class PairResult:
    measure: str
    statistic: str  #: median or p10/p90
    first: str
    second: str
    hypothesis: str
    n: int
    median_diff: float
    ci: tuple[float, float]
    p: float
    verdict: str  #: under the paper's rule (direction-blind): supported, contradicted, n/a
    directional: str = "n/a"  #: under the directional rule

    @property
    def significant(self) -> bool:
        return self.p < ALPHA


@dataclass
class SettingSummary:
    """One measure x setting x statistic over the participants: the median over participants
    of the per-participant statistic, with its 95 % CI (:func:`quantile_ci`)."""

    measure: str
    setting: str
    statistic: str  #: median, p10 or p90 (of each participant's trials)
    n: int
    value: float
    ci: tuple[float, float]


@dataclass
class Analysis:
    participants: list[int]
    cells: dict[tuple[str, str, int], Cell]  #: (measure, setting, participant)
    pairs: list[PairResult]
    counts: dict[str, int] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    settings: list[SettingSummary] = field(default_factory=list)

    def setting(self, measure: str, statistic: str, setting: str) -> SettingSummary | None:
        for r in self.settings:
            if (r.measure, r.statistic, r.setting) == (measure, statistic, setting):
                return r
        return None

    def pair(self, measure: str, statistic: str, first: str, second: str) -> PairResult:
        for r in self.pairs:
            if (r.measure, r.statistic, r.first, r.second) == (measure, statistic, first, second):
                return r
        raise KeyError((measure, statistic, first, second))

    def verdicts(self, rule: str = "paper") -> dict[str, dict[str, str]]:
        """hypothesis -> {measure/statistic: verdict} under the paper's rule or the directional one."""
        if rule not in ("paper", "directional"):
            raise ValueError(f"rule must be 'paper' or 'directional', got {rule!r}")
        out: dict[str, dict[str, str]] = {}
        for r in self.pairs:
            out.setdefault(r.hypothesis, {})[f"{r.measure}/{r.statistic}"] = (
                r.verdict if rule == "paper" else r.directional)
        return out


def _values(rows: list[dict[str, Any]], m: Measure, phase: str, cond: str, participant: int,
            unsettled: str) -> tuple[np.ndarray, int]:
    vals: list[float] = []
    n_uns = 0
    for r in rows:
        if r["participant"] != participant or r["phase"] != phase or r["condition"] != cond:
            continue
        if m.task == "precision":
            if not r.get("counted"):
                continue
            v = r.get(m.name)
            if v is None:
                bound = r.get(f"{m.name}_bound")
                if bound is None:
                    continue  # no movement: no measure
                n_uns += 1
                if unsettled == "drop":
                    continue
                v = bound
        else:
            v = r.get(m.name)
            if v is None:
                continue
        vals.append(float(v))
    return np.array(vals), n_uns


def bootstrap_median_ci(d: np.ndarray, rng: np.random.Generator, n: int = BOOTSTRAP,
                        conf: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of the median of ``d`` (:func:`scipy.stats.bootstrap`)."""
    d = np.asarray(d, dtype=float)
    if len(d) == 0:
        return math.nan, math.nan
    if len(d) == 1 or np.all(d == d[0]):
        return float(d[0]), float(d[0])
    res = stats.bootstrap((d,), np.median, n_resamples=n, confidence_level=conf,
                          method="percentile", random_state=rng, vectorized=True)
    ci = res.confidence_interval
    return float(ci.low), float(ci.high)


def wilcoxon_p(d: np.ndarray) -> float:
    """Exact two-sided Wilcoxon signed-rank p of the paired differences ``d``."""
    d = np.asarray(d, dtype=float)
    if len(d) == 0 or np.all(d == 0):
        return math.nan if len(d) == 0 else 1.0
    with np.errstate(all="ignore"):
        return float(stats.wilcoxon(d, alternative="two-sided", method="exact").pvalue)


#: the paper's verdict rule, as its text states it (lines 962-963)
PAPER_RULE = ("H1.1 and H1.4 (no significant difference in performance between adaptive setting "
              "and reference setting results) are supported if the null-hypothesis of Wilcoxon's "
              "signed-rank test could not be rejected at the 5 %-level. H1.2 and H1.3 "
              "(significantly better performance of adaptive setting results than "
              "counter-reference setting results) are supported if the null-hypothesis of "
              "Wilcoxon's signed-rank test could be rejected at a level better than 5 %.")


def _verdict(hyp: str, p: float) -> str:
    """The paper's rule: p alone decides (a difference expected: p < alpha; none: p >= alpha)."""
    if p != p:
        return "n/a"
    if hyp in EXPECT_DIFFERENCE:
        return "supported" if p < ALPHA else "contradicted"
    return "supported" if p >= ALPHA else "contradicted"


def _verdict_directional(hyp: str, p: float, diff: float, lower_is_better: bool) -> str:
    """The directional rule: an expected difference must also have the expected sign."""
    if p != p:
        return "n/a"
    if hyp in EXPECT_DIFFERENCE:
        first_better = diff < 0 if lower_is_better else diff > 0
        expected = first_better == EXPECT_DIFFERENCE[hyp] and diff != 0
        return "supported" if (p < ALPHA and expected) else "contradicted"
    return "supported" if p >= ALPHA else "contradicted"


def analyze(rows: list[dict[str, Any]], unsettled: str = "bound", seed: int = 0) -> Analysis:
    """The paper's analysis of ``rows`` (:func:`dyrac.experiment.domain.store.read_trials`)."""
    if unsettled not in ("bound", "drop"):
        raise ValueError(f"unsettled must be 'bound' or 'drop', got {unsettled!r}")
    participants = sorted({r["participant"] for r in rows})
    cells: dict[tuple[str, str, int], Cell] = {}
    counts = {"trials": len(rows), "unsettled": 0, "no_impact": 0, "no_movement": 0}
    for r in rows:
        if r["phase"] not in ("reference", "task_switch"):
            continue
        if r["task"] == "dynamic" and not r.get("impacted"):
            counts["no_impact"] += 1
        if r["task"] == "precision" and r.get("counted"):
            if r.get("dead_time") is None:
                counts["no_movement"] += 1
            elif not r.get("settled"):
                counts["unsettled"] += 1
    for m in MEASURES:
        for s in SETTINGS:
            phase, cond = SETTING_SOURCE[(m.task, s)]
            for p in participants:
                v, n_uns = _values(rows, m, phase, cond, p, unsettled)
                if len(v) == 0:
                    continue
                cells[(m.name, s, p)] = Cell(
                    n=len(v), median=percentile(v, 50.0), best=percentile(v, m.best_q),
                    median_ci=quantile_ci(v, 0.5), best_ci=quantile_ci(v, m.best_q / 100.0),
                    unsettled=n_uns)
    summaries: list[SettingSummary] = []
    for m in MEASURES:
        for stat in ("median", m.best_name):
            key = "median" if stat == "median" else "best"
            for s in SETTINGS:
                v = np.array([getattr(cells[(m.name, s, p)], key) for p in participants
                              if (m.name, s, p) in cells])
                if len(v) == 0:
                    continue
                summaries.append(SettingSummary(m.name, s, stat, len(v), percentile(v, 50.0),
                                                quantile_ci(v, 0.5)))
    rng = np.random.default_rng(seed)
    pairs: list[PairResult] = []
    for m in MEASURES:
        for stat in ("median", m.best_name):
            for first, second, hp, hd in PAIRS:
                hyp = hp if m.task == "precision" else hd
                both = [p for p in participants
                        if (m.name, first, p) in cells and (m.name, second, p) in cells]
                key = "median" if stat == "median" else "best"
                d = np.array([getattr(cells[(m.name, first, p)], key)
                              - getattr(cells[(m.name, second, p)], key) for p in both])
                if len(d) < 2:
                    pairs.append(PairResult(m.name, stat, first, second, hyp, len(d), math.nan,
                                            (math.nan, math.nan), math.nan, "n/a"))
                    continue
                p_val = wilcoxon_p(d)
                diff = float(np.median(d))
                ci = bootstrap_median_ci(d, rng)
                pairs.append(PairResult(m.name, stat, first, second, hyp, len(d), diff, ci, p_val,
                                        _verdict(hyp, p_val),
                                        _verdict_directional(hyp, p_val, diff, m.lower_is_better)))
    return Analysis(participants, cells, pairs, counts, {"unsettled": unsettled, "seed": seed},
                    summaries)


# -- output ---------------------------------------------------------------------------
def _measure(name: str) -> Measure:
    return next(m for m in MEASURES if m.name == name)


def _fmt_p(p: float) -> str:
    if p != p:
        return "n/a"
    if p < 0.001:
        return "< 0.001"
    return f"{p:.2g}" if p < 0.1 else f"{p:.2f}"


def _fmt_v(v: float) -> str:
    if v != v:
        return "n/a"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


@dataclass(frozen=True)
class Agreement:
    """How the verdicts and signs of an analysis compare with the paper's own."""

    #: (rule, "median" | "best" | "all") -> (verdicts equal to the paper's, tests compared)
    counts: dict[tuple[str, str], tuple[int, int]]
    #: every test whose median difference has the sign opposite to the paper's (a zero on
    #: either side is not a sign)
    opposite: list[PairResult]
    #: every test whose verdict differs from the paper's under the paper's rule
    differ: list[PairResult]

    def count(self, rule: str = "paper", which: str = "median") -> tuple[int, int]:
        return self.counts[(rule, which)]


def paper_directional(r: PairResult) -> str | None:
    """The paper's own result under the directional rule (its difference's sign and its p)."""
    pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
    if pp is None:
        return None
    return _verdict_directional(r.hypothesis, float(pp["p"]), float(pp["median_diff"]),
                                _measure(r.measure).lower_is_better)


def opposite_sign(r: PairResult) -> bool | None:
    """Whether the median difference's sign is opposite to the paper's (None: no paper value)."""
    pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
    if pp is None or r.median_diff != r.median_diff:
        return None
    return r.median_diff * float(pp["median_diff"]) < 0


def agreement(a: Analysis) -> Agreement:
    """Count the verdicts equal to the paper's, under its rule and under the directional rule
    (the paper's own differences judged by the same rule), on the medians, on the 10th/90th
    percentiles and on all tests; list the effects of the opposite sign."""
    tally: dict[tuple[str, str], list[int]] = {}
    opposite, differ = [], []
    for r in a.pairs:
        pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
        if pp is None or r.verdict == "n/a":
            continue
        which = "median" if r.statistic == "median" else "best"
        for rule, mine, theirs in (("paper", r.verdict, pp["verdict"]),
                                   ("directional", r.directional, paper_directional(r))):
            for w in (which, "all"):
                t = tally.setdefault((rule, w), [0, 0])
                t[0] += mine == theirs
                t[1] += 1
        if r.verdict != pp["verdict"]:
            differ.append(r)
        if opposite_sign(r):
            opposite.append(r)
    counts = {k: (v[0], v[1]) for k, v in tally.items()}
    for rule in ("paper", "directional"):
        for w in ("median", "best", "all"):
            counts.setdefault((rule, w), (0, 0))
    return Agreement(counts, opposite, differ)


def _signed(v: float) -> str:
    return "n/a" if v != v else (("+" if v > 0 else "") + _fmt_v(v))


def agreement_lines(a: Analysis) -> list[str]:
    """The agreement in words: the counts under both rules and every effect of the opposite sign."""
    g = agreement(a)
    out = []
    for rule, name in (("paper", "the paper's rule (p only)"), ("directional", "the directional rule")):
        (mm, mn), (bm, bn), (am, an) = (g.count(rule, w) for w in ("median", "best", "all"))
        out.append(f"verdicts as the paper's under {name}: {mm} of {mn} on the medians, "
                   f"{bm} of {bn} on the 10th/90th percentiles, {am} of {an} in all")
    if g.opposite:
        out.append(f"effects of the sign opposite to the paper's ({len(g.opposite)}):")
        for r in g.opposite:
            m = _measure(r.measure)
            pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
            unit = "" if m.unit == "-" else f" {m.unit}"
            out.append(f"  {r.hypothesis:5s} {r.measure}/{r.statistic} {r.first} - {r.second}: "
                       f"{_signed(r.median_diff * m.scale)} {_fmt_ci(r.ci, m.scale)}{unit}, "
                       f"p {_fmt_p(r.p)}; paper {_signed(float(pp['median_diff']))} "
                       f"[{pp['ci'][0]:g}, {pp['ci'][1]:g}], p {_fmt_paper_p(pp)}")
    else:
        out.append("effects of the sign opposite to the paper's: none")
    return out


def pair_line(r: PairResult) -> str:
    """One test on a line: the difference, its CI and p, both verdicts, the paper's beside."""
    m = _measure(r.measure)
    head = f"{r.hypothesis:5s} {r.measure:19s} {r.first:>9s} - {r.second:<4s}"
    if r.p != r.p:
        return f"{head} n/a"
    unit = "" if m.unit == "-" else f" {m.unit}"
    mine = (f"{_signed(r.median_diff * m.scale):>7s} {_fmt_ci(r.ci, m.scale) + unit:25s} "
            f"{_fmt_p(r.p):8s} {r.verdict:13s}{r.directional:13s}")
    pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
    if pp is None:
        return f"{head} {mine}"
    mark = "  opposite sign" if opposite_sign(r) else ""
    return (f"{head} {mine}| {_signed(float(pp['median_diff']))} "
            f"[{pp['ci'][0]:g}, {pp['ci'][1]:g}] {_fmt_paper_p(pp)} {pp['verdict']}{mark}")


#: the column heads of :func:`pair_line`
PAIR_HEAD = (f"{'hyp':5s} {'measure':19s} {'pair':>16s} {'diff.':>7s} {'[95 % CI]':25s} "
             f"{'p':8s} {'paper rule':13s}{'directional':13s}| the paper's diff., CI, p, verdict")


def _fmt_paper_p(pp: dict[str, Any]) -> str:
    return "< 0.001" if pp["p_below"] else format(float(pp["p"]), "g")


def pair_rows(a: Analysis) -> list[dict[str, Any]]:
    out = []
    for r in a.pairs:
        m = _measure(r.measure)
        out.append({"measure": r.measure, "statistic": r.statistic, "pair": f"{r.first} - {r.second}",
                    "hypothesis": r.hypothesis, "n": r.n, "unit": m.unit,
                    "median_diff": r.median_diff * m.scale, "ci_low": r.ci[0] * m.scale,
                    "ci_high": r.ci[1] * m.scale, "p": r.p, "verdict": r.verdict,
                    "verdict_directional": r.directional, **_paper_pair(r),
                    "paper_verdict_directional": paper_directional(r),
                    "opposite_sign": opposite_sign(r)})
    return out


def _paper_pair(r: PairResult) -> dict[str, Any]:
    pp = _paper().pair(r.measure, r.statistic, r.first, r.second)
    if pp is None:
        return {}
    return {"paper_median_diff": pp["median_diff"], "paper_ci_low": pp["ci"][0],
            "paper_ci_high": pp["ci"][1], "paper_p": pp["p"], "paper_p_below": pp["p_below"],
            "paper_verdict": pp["verdict"], "paper_source": pp["source"]}


_UNSETTLED_TEXT = {"bound": "their lower bounds", "drop": "missing"}


def _paper():
    from dyrac.experiment.domain.paper import PAPER

    return PAPER


def _fmt_ci(ci: tuple[float, float], scale: float) -> str:
    lo = "-inf" if ci[0] != ci[0] else _fmt_v(ci[0] * scale)
    hi = "inf" if ci[1] != ci[1] else _fmt_v(ci[1] * scale)
    return f"[{lo}, {hi}]"


#: where the paper's own figures are degenerate (see the README): (measure, statistic, setting)
PAPER_DEGENERATE = {("travel_time", "p10", "Adaptive*"), ("itae", "p10", "Adaptive*")}


def setting_rows(a: Analysis) -> list[dict[str, Any]]:
    """Per measure, statistic and setting: the simulated (or measured) summary and the paper's."""
    paper = _paper()
    out = []
    for r in a.settings:
        m = _measure(r.measure)
        pv = paper.summary(r.measure, r.statistic, r.setting)
        out.append({"measure": r.measure, "statistic": r.statistic, "setting": r.setting, "n": r.n,
                    "unit": m.unit, "value": r.value * m.scale, "ci_low": r.ci[0] * m.scale,
                    "ci_high": r.ci[1] * m.scale, "paper": pv * m.scale,
                    "ratio_to_paper": r.value / pv if pv else math.nan,
                    "paper_degenerate": (r.measure, r.statistic, r.setting) in PAPER_DEGENERATE,
                    "paper_source": paper.source(r.measure, r.statistic, r.setting)})
    return out


def markdown(a: Analysis, title: str = "Study analysis") -> str:
    """All tables in the paper's form, each figure beside the paper's own, and the verdicts."""
    paper = _paper()
    lines = [f"# {title}", "",
             f"{len(a.participants)} participants. Counted precision trials that never settled: "
             f"{a.counts['unsettled']} (entered as {_UNSETTLED_TEXT[a.options['unsettled']]}); "
             f"dynamic trials without impact: {a.counts['no_impact']}. Wilcoxon signed-rank tests "
             f"(two-sided, exact) on per-participant statistics; median of paired differences with "
             f"a 95 % percentile-bootstrap CI; alpha = {ALPHA:g}. Beside every figure: the paper's "
             f"(from its figure data and tables, experiment/domain/paper_results.toml).", ""]
    lines += ["## Verdict rules", "",
              f"The paper's rule (its lines 962-963): \"{PAPER_RULE}\" It looks at p only; B1 and "
              "B2 are read the same way (a significant Low - High difference supports them). The "
              "directional rule also asks a difference that is expected to be of the expected sign. "
              "Each cell: the verdict under the paper's rule, the directional rule's in brackets "
              "where it differs, and the paper's own.", ""]
    lines += [f"  - {t.strip()}" if t.startswith("  ") else f"- {t}" for t in agreement_lines(a)] + [""]
    lines += ["## Hypotheses", "", "| Hypothesis | | " +
              " | ".join(f"{_measure(m).label} {s}" for m, s in _stat_columns()) + " |",
              "|---|---|" + "---|" * len(_stat_columns())]
    v = a.verdicts()
    vd = a.verdicts("directional")
    for h, text in HYPOTHESES.items():
        cols = []
        for mname, s in _stat_columns():
            mine = v.get(h, {}).get(f"{mname}/{s}", "")
            pp = None
            for first, second, hp, hd in PAIRS:
                if h == (hp if _measure(mname).task == "precision" else hd):
                    pp = paper.pair(mname, s, first, second)
            dmine = vd.get(h, {}).get(f"{mname}/{s}", "")
            if dmine != mine:
                mine = f"{mine} [directional: {dmine}]"
            cols.append(f"{mine} (paper: {pp['verdict']})" if pp and mine else mine)
        lines.append(f"| {h} | {text} | " + " | ".join(cols) + " |")
    lines.append("")
    for m in MEASURES:
        lines += [f"## {m.label} ({m.unit}): per setting", "",
                  "Median over participants of the per-participant median and "
                  f"{m.best_q:.0f}th percentile, 95 % CI; the paper's value beside.", "",
                  f"| Setting | median | 95 % CI | paper | {m.best_name} | 95 % CI | paper |",
                  "|---|---|---|---|---|---|---|"]
        for st in SETTINGS:
            med = a.setting(m.name, "median", st)
            best = a.setting(m.name, m.best_name, st)
            if med is None and best is None:
                continue
            cols = [st]
            for stat, r in (("median", med), (m.best_name, best)):
                pv = paper.summary(m.name, stat, st) * m.scale
                mark = " (degenerate)" if (m.name, stat, st) in PAPER_DEGENERATE else ""
                if r is None:
                    cols += ["", "", f"{_fmt_v(pv)}{mark}"]
                else:
                    cols += [_fmt_v(r.value * m.scale), _fmt_ci(r.ci, m.scale), f"{_fmt_v(pv)}{mark}"]
            lines.append("| " + " | ".join(cols) + " |")
        lines += ["", f"Paper: {paper.source(m.name, 'median', 'High').split(',')[0]} and "
                      f"{paper.source(m.name, m.best_name, 'High').split(',')[0]}.", ""]
    for m in MEASURES:
        for stat in ("median", m.best_name):
            what = "median" if stat == "median" else f"{m.best_q:.0f}th percentile"
            better = "negative" if m.lower_is_better else "positive"
            lines += [f"## {m.label}: per-participant {what}", "",
                      f"Median difference ({m.unit}) and 95 % CI; a {better} difference means "
                      f"the first setting performed better. The paper's own in the last columns.", "",
                      "Hyp.: the verdict under the paper's rule; directional: under the "
                      "directional rule; sign: whether the difference has the paper's sign.", "",
                      f"| Impedance setting pair | Median diff. ({m.unit}) | 95 % CI ({m.unit}) "
                      "| p | n | Hyp. | directional | paper diff. | paper CI | paper p | paper verdict "
                      "| sign |",
                      "|---|---|---|---|---|---|---|---|---|---|---|---|"]
            src = ""
            for pr in a.pairs:
                if pr.measure != m.name or pr.statistic != stat:
                    continue
                ci = f"[{_fmt_v(pr.ci[0] * m.scale)}, {_fmt_v(pr.ci[1] * m.scale)}]"
                mark = {"supported": "supported", "contradicted": "contradicted"}.get(pr.verdict, "n/a")
                pp = paper.pair(m.name, stat, pr.first, pr.second)
                if pp:
                    opp = opposite_sign(pr)
                    pcols = (f"{pp['median_diff']:g} | [{pp['ci'][0]:g}, {pp['ci'][1]:g}] | "
                             f"{_fmt_paper_p(pp)} | {pp['verdict']} | "
                             f"{'opposite' if opp else ('n/a' if opp is None else 'same')}")
                    src = pp["source"].split(",")[0]
                else:
                    pcols = " | | | | "
                lines.append(f"| {pr.first} - {pr.second} | {_fmt_v(pr.median_diff * m.scale)} | {ci} | "
                             f"{_fmt_p(pr.p)} | {pr.n} | {pr.hypothesis} {mark} | {pr.directional} | {pcols} |")
            lines += ["", f"Paper: {src}." if src else "", ""]
    lines += ["## Per-participant statistics", "",
              "Medians per setting (participant rows); units as in the tables above.", ""]
    for m in MEASURES:
        lines += [f"### {m.label} ({m.unit})", "",
                  "| Participant | " + " | ".join(f"{s} median | {s} {m.best_name}" for s in SETTINGS) + " |",
                  "|---|" + "---|---|" * len(SETTINGS)]
        for p in a.participants:
            cols = []
            for s in SETTINGS:
                c = a.cells.get((m.name, s, p))
                cols += [_fmt_v(c.median * m.scale), _fmt_v(c.best * m.scale)] if c else ["", ""]
            lines.append(f"| {p} | " + " | ".join(cols) + " |")
        lines.append("")
    return "\n".join(lines)


def _stat_columns() -> list[tuple[str, str]]:
    return [(m.name, s) for m in MEASURES for s in ("median", m.best_name)]


def participant_rows(a: Analysis) -> list[dict[str, Any]]:
    out = []
    order = sorted(a.cells.items(), key=lambda kv: (kv[0][0], kv[0][2], SETTINGS.index(kv[0][1])))
    for (mname, s, p), c in order:
        m = _measure(mname)
        out.append({"participant": p, "measure": mname, "setting": s, "n": c.n, "unit": m.unit,
                    "median": c.median * m.scale, "median_ci_low": c.median_ci[0] * m.scale,
                    "median_ci_high": c.median_ci[1] * m.scale, m.best_name: c.best * m.scale,
                    "best_ci_low": c.best_ci[0] * m.scale, "best_ci_high": c.best_ci[1] * m.scale,
                    "unsettled": c.unsettled})
    return out


def write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    import csv

    rows = list(rows)
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


COLORS = {"High": "#0072BD", "Low": "#D95319", "Adaptive": "#EDB120", "Adaptive*": "#7E2F8E"}


def plot(a: Analysis, out_dir: Path) -> list[Path]:
    """One PNG per measure and statistic, like the paper's per-participant figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    paths = []
    offsets = dict(zip(SETTINGS, (-0.27, -0.09, 0.09, 0.27)))
    for m in MEASURES:
        for stat in ("median", m.best_name):
            key = "median" if stat == "median" else "best"
            fig, ax = plt.subplots(figsize=(9, 4.2), dpi=110)
            any_data = False
            for s in SETTINGS:
                xs, ys, lo, hi = [], [], [], []
                for p in a.participants:
                    c = a.cells.get((m.name, s, p))
                    if c is None:
                        continue
                    v = getattr(c, key) * m.scale
                    ci = (c.median_ci if key == "median" else c.best_ci)
                    xs.append(p + offsets[s])
                    ys.append(v)
                    # an open side (NaN: not bounded at this n) is drawn down to 0 / not drawn
                    lo.append(v if ci[0] != ci[0] else max(0.0, v - ci[0] * m.scale))
                    hi.append(0.0 if ci[1] != ci[1] else max(0.0, ci[1] * m.scale - v))
                if xs:
                    any_data = True
                    what = "median" if key == "median" else m.best_name
                    ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", ms=4, capsize=2, lw=0.8,
                                color=COLORS[s], label=f"{s} {what}")
            if m.goal is not None:
                ax.axhline(m.goal * m.scale, ls="--", lw=0.8, color="k")
            ax.set_xlabel("Participant (-)")
            ax.set_ylabel(f"{m.label} ({m.unit})")
            what = "median" if key == "median" else f"{m.best_q:.0f}th percentile"
            ax.set_title(f"{m.label}, per-participant {what} with 95 % CI "
                         f"({'lower' if m.lower_is_better else 'higher'} is better)", fontsize=10)
            ax.set_xlim(0, (max(a.participants) if a.participants else 1) + 1)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_ylim(bottom=0)
            ax.grid(axis="y", lw=0.4, alpha=0.6)
            if any_data:
                ax.legend(fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.16),
                          frameon=False)
            fig.tight_layout()
            path = out_dir / f"{m.name}_{stat}.png"
            fig.savefig(path)
            plt.close(fig)
            paths.append(path)
    return paths


def write_report(a: Analysis, out_dir: str | Path, plots: bool = True,
                 rows: list[dict[str, Any]] | None = None,
                 traces_dir: Path | None = None) -> list[Path]:
    """tables.md, tables.csv, settings.csv, participants.csv and the PNG plots in ``out_dir``
    (with ``rows`` and the study's ``traces_dir``: also the velocity around every impact)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    md = out / "tables.md"
    md.write_text(markdown(a) + "\n")
    written.append(md)
    write_csv(out / "tables.csv", pair_rows(a))
    written.append(out / "tables.csv")
    write_csv(out / "participants.csv", participant_rows(a))
    written.append(out / "participants.csv")
    write_csv(out / "settings.csv", setting_rows(a))
    written.append(out / "settings.csv")
    if plots:
        written += plot(a, out)
        if rows is not None and traces_dir is not None and traces_dir.is_dir():
            written += impact_plots(rows, traces_dir, out)
    return written


IMPACT_WINDOW = (-0.35, 0.03)  #: s around the impact, for :func:`impact_plots`


def impact_traces(rows: list[dict[str, Any]], traces_dir: Path, phase: str, condition: str,
                  window: tuple[float, float] = IMPACT_WINDOW) -> list[dict[str, np.ndarray]]:
    """Handle and tool velocity around the impact of every impacting trial of a condition.

    :param traces_dir: the study's ``traces/`` folder (one file per block,
        :func:`dyrac.experiment.domain.store.load_trace`); blocks without a trace file are skipped.
    :return: per trial: ``t`` (s from the impact), ``handle_vel``, ``tool_vel`` (rad/s) and
        the trial's ``participant``.
    """
    from dyrac.experiment.domain.store import load_trace, trial_trace

    out: list[dict[str, np.ndarray]] = []
    cache: dict[Path, dict[str, np.ndarray] | None] = {}
    for r in rows:
        if r["phase"] != phase or r["condition"] != condition or not r.get("impacted"):
            continue
        ti = r.get("impact_time")
        if ti is None:
            continue
        path = traces_dir / f"P{r['participant']:02d}" / f"{phase}_b{r['block']}_{condition}.npz"
        if path not in cache:
            cache[path] = load_trace(path) if path.is_file() else None
        block = cache[path]
        if block is None or r["trial"] not in set(block["trial"].tolist()):
            continue
        tr = trial_trace(block, r["trial"])
        t = tr["t"] - float(ti)
        sel = (t >= window[0]) & (t <= window[1])
        out.append({"t": t[sel], "handle_vel": tr["handle_vel"][sel], "tool_vel": tr["tool_vel"][sel],
                    "participant": np.array(r["participant"])})
    return out


def impact_plots(rows: list[dict[str, Any]], traces_dir: Path, out_dir: Path) -> list[Path]:
    """One PNG per dynamic setting: handle and tool velocity around the impact, every trial."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for s in SETTINGS:
        phase, cond = SETTING_SOURCE[("dynamic", s)]
        trials = impact_traces(rows, traces_dir, phase, cond)
        if not trials:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=110, sharey=True)
        for ax, col, name in ((axes[0], "handle_vel", "Handle"), (axes[1], "tool_vel", "Tool")):
            for tr in trials:
                ax.plot(tr["t"] * 1000.0, tr[col], lw=0.4, alpha=0.35, color=COLORS[s])
            ax.axvline(0.0, ls="--", lw=0.8, color="k")
            ax.set_xlabel("Time from impact (ms)")
            ax.set_title(f"{name} velocity, {s} ({phase} {cond}, {len(trials)} trials)", fontsize=10)
            ax.grid(lw=0.4, alpha=0.6)
        axes[0].set_ylabel("Velocity (rad/s)")
        fig.tight_layout()
        path = out_dir / f"impact_{s.replace('*', '_star').lower()}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths
