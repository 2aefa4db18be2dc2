"""The paper's analysis of a study: per-participant statistics, Wilcoxon tests, hypotheses.

Input: ``trials.csv`` of a study (:mod:`dyrac.experiment.store`), simulated or run
on the bench. The paper's "Statistical Evaluation", step by step:

1. **Settings.** Precision: High = PR, Low = PC, Adaptive = PA of the
   reference phase, Adaptive* = PA of the task-switch phase. Dynamic: High =
   DC, Low = DR, Adaptive = DA, Adaptive* = DA of the task-switch phase. The
   training phase is not analysed (as in the paper).
2. **Values.** Precision: travel time and ITAE of the counted trials (the
   second of each pair, 0.3 rad from the previous target; 10 per block).
   A counted trial that never settled has no travel time; by default
   (``unsettled="bound"``) it enters with the lower bound it proves
   (:mod:`dyrac.experiment.measures`), which ranks it among the slowest without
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
   interval of that statistic (the error bars of the figures) is the
   distribution-free order-statistic interval (binomial ranks).
4. **Pairs.** Low-High (B1, B2), Adaptive-High (H1.1, H1.3), Adaptive-Low
   (H1.2, H1.4), Adaptive*-High (H2.1, H2.3), Adaptive*-Low (H2.2, H2.4),
   over the participants that have both settings: Wilcoxon's signed-rank
   test (two-sided, :func:`scipy.stats.wilcoxon`, exact for small samples
   without ties) of the paired per-participant statistics; the effect size
   is the median of the paired differences (first minus second), its 95 %
   confidence interval a percentile bootstrap over participants (10 000
   resamples, seeded: the same data give the same interval).
5. **Verdicts** at alpha = 0.05. B1, B2, H1.2, H1.3, H2.2, H2.3 (a
   difference is expected) are supported when p < 0.05 and the median
   difference points the expected way (B1: Low - High shows High better;
   the others: the first setting better); H1.1,
   H1.4, H2.1, H2.4 (no difference expected) are supported when p >= 0.05.
"""

from __future__ import annotations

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


def quantile_ci(x: np.ndarray, q: float, conf: float = 0.95) -> tuple[float, float]:
    """Distribution-free CI of the q-quantile (q in 0..1) from order statistics."""
    s = np.sort(np.asarray(x, dtype=float))
    n = len(s)
    if n == 0:
        return math.nan, math.nan
    a = (1.0 - conf) / 2.0
    lo = int(stats.binom.ppf(a, n, q))  # 0-based index of the lower order statistic
    hi = int(stats.binom.ppf(1.0 - a, n, q))
    return float(s[max(0, min(n - 1, lo - 1 if lo > 0 else 0))]), float(s[max(0, min(n - 1, hi))])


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
    verdict: str  #: supported, contradicted, n/a

    @property
    def significant(self) -> bool:
        return self.p < ALPHA


@dataclass
class Analysis:
    participants: list[int]
    cells: dict[tuple[str, str, int], Cell]  #: (measure, setting, participant)
    pairs: list[PairResult]
    counts: dict[str, int] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)

    def pair(self, measure: str, statistic: str, first: str, second: str) -> PairResult:
        for r in self.pairs:
            if (r.measure, r.statistic, r.first, r.second) == (measure, statistic, first, second):
                return r
        raise KeyError((measure, statistic, first, second))

    def verdicts(self) -> dict[str, dict[str, str]]:
        """hypothesis -> {measure/statistic: verdict}."""
        out: dict[str, dict[str, str]] = {}
        for r in self.pairs:
            out.setdefault(r.hypothesis, {})[f"{r.measure}/{r.statistic}"] = r.verdict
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
    if len(d) == 0:
        return math.nan, math.nan
    idx = rng.integers(0, len(d), size=(n, len(d)))
    meds = np.median(d[idx], axis=1)
    a = (1.0 - conf) / 2.0
    return float(np.quantile(meds, a)), float(np.quantile(meds, 1.0 - a))


def wilcoxon_p(d: np.ndarray) -> float:
    if len(d) == 0 or np.all(d == 0):
        return math.nan if len(d) == 0 else 1.0
    with np.errstate(all="ignore"):
        return float(stats.wilcoxon(d, alternative="two-sided").pvalue)


def _verdict(hyp: str, p: float, diff: float, lower_is_better: bool) -> str:
    if p != p:
        return "n/a"
    if hyp in EXPECT_DIFFERENCE:
        first_better = diff < 0 if lower_is_better else diff > 0
        expected = first_better == EXPECT_DIFFERENCE[hyp] and diff != 0
        return "supported" if (p < ALPHA and expected) else "contradicted"
    return "supported" if p >= ALPHA else "contradicted"


def analyze(rows: list[dict[str, Any]], unsettled: str = "bound", seed: int = 0) -> Analysis:
    """The paper's analysis of ``rows`` (:func:`dyrac.experiment.store.read_trials`)."""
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
                                        _verdict(hyp, p_val, diff, m.lower_is_better)))
    return Analysis(participants, cells, pairs, counts, {"unsettled": unsettled, "seed": seed})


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


def pair_rows(a: Analysis) -> list[dict[str, Any]]:
    out = []
    for r in a.pairs:
        m = _measure(r.measure)
        out.append({"measure": r.measure, "statistic": r.statistic, "pair": f"{r.first} - {r.second}",
                    "hypothesis": r.hypothesis, "n": r.n, "unit": m.unit,
                    "median_diff": r.median_diff * m.scale, "ci_low": r.ci[0] * m.scale,
                    "ci_high": r.ci[1] * m.scale, "p": r.p, "verdict": r.verdict})
    return out


_UNSETTLED_TEXT = {"bound": "their lower bounds", "drop": "missing"}


def markdown(a: Analysis, title: str = "Study analysis") -> str:
    """All tables in the paper's form, and the hypotheses' verdicts."""
    lines = [f"# {title}", "",
             f"{len(a.participants)} participants. Counted precision trials that never settled: "
             f"{a.counts['unsettled']} (entered as {_UNSETTLED_TEXT[a.options['unsettled']]}); "
             f"dynamic trials without impact: {a.counts['no_impact']}. Wilcoxon signed-rank tests "
             f"(two-sided) on per-participant statistics; median of paired differences with a "
             f"95 % bootstrap CI; alpha = {ALPHA:g}.", ""]
    lines += ["## Hypotheses", "", "| Hypothesis | | " +
              " | ".join(f"{_measure(m).label} {s}" for m, s in _stat_columns()) + " |",
              "|---|---|" + "---|" * len(_stat_columns())]
    v = a.verdicts()
    for h, text in HYPOTHESES.items():
        cols = [v.get(h, {}).get(f"{m}/{s}", "") for m, s in _stat_columns()]
        lines.append(f"| {h} | {text} | " + " | ".join(cols) + " |")
    lines.append("")
    for m in MEASURES:
        for stat in ("median", m.best_name):
            what = "median" if stat == "median" else f"{m.best_q:.0f}th percentile"
            better = "negative" if m.lower_is_better else "positive"
            lines += [f"## {m.label}: per-participant {what}", "",
                      f"Median difference ({m.unit}) and 95 % CI; a {better} difference means "
                      f"the first setting performed better.", "",
                      f"| Impedance setting pair | Median diff. ({m.unit}) | 95 % CI ({m.unit}) "
                      "| p | n | Hyp. |",
                      "|---|---|---|---|---|---|"]
            for r in a.pairs:
                if r.measure != m.name or r.statistic != stat:
                    continue
                ci = f"[{_fmt_v(r.ci[0] * m.scale)}, {_fmt_v(r.ci[1] * m.scale)}]"
                mark = {"supported": "supported", "contradicted": "contradicted"}.get(r.verdict, "n/a")
                lines.append(f"| {r.first} - {r.second} | {_fmt_v(r.median_diff * m.scale)} | {ci} | "
                             f"{_fmt_p(r.p)} | {r.n} | {r.hypothesis} {mark} |")
            lines.append("")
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
                    lo.append(max(0.0, v - ci[0] * m.scale))
                    hi.append(max(0.0, ci[1] * m.scale - v))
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


def write_report(a: Analysis, out_dir: str | Path, plots: bool = True) -> list[Path]:
    """tables.md, tables.csv, participants.csv and the PNG plots in ``out_dir``."""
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
    if plots:
        written += plot(a, out)
    return written
