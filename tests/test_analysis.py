"""The paper's statistics on hand-made studies whose answers are known."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import math

import numpy as np
import pytest
from scipy import stats

from dyrac.experiment.analysis.report import (PAIRS, analyze, markdown, pair_rows, percentile, quantile_ci,
                                 write_report)
from dyrac.experiment.domain.store import TRIAL_COLUMNS, read_trials

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
SETTING_CONDS = {  # (phase, condition) per setting and task
    "precision": {"High": ("reference", "PR"), "Low": ("reference", "PC"),
                  "Adaptive": ("reference", "PA"), "Adaptive*": ("task_switch", "PA")},
    "dynamic": {"High": ("reference", "DC"), "Low": ("reference", "DR"),
                "Adaptive": ("reference", "DA"), "Adaptive*": ("task_switch", "DA")},
}


_MODE = {"PR": "H", "PC": "L", "PA": "A", "DR": "L", "DC": "H", "DA": "A"}  # the conditions' modes


def make_rows(n_participants=12, seed=0, tt=None, vel=None, n_trials=10):
    """Synthetic trial rows: per setting, a travel time (s) and an output velocity (rad/s) level."""
    rng = np.random.default_rng(seed)
    tt = tt or {"High": 0.30, "Low": 0.50, "Adaptive": 0.31, "Adaptive*": 0.30}
    vel = vel or {"High": 12.0, "Low": 15.0, "Adaptive": 12.2, "Adaptive*": 12.0}
    rows = []
    for p in range(1, n_participants + 1):
        skill = rng.normal(1.0, 0.1)
        for setting in ("High", "Low", "Adaptive", "Adaptive*"):
            ph, cond = SETTING_CONDS["precision"][setting]
            for i in range(2 * n_trials):
                counted = i % 2 == 1
                t = tt[setting] * skill * rng.lognormal(0, 0.15)
                rows.append({"participant": p, "group": 1, "phase": ph, "block": 1, "condition": cond,
                             "task": "precision", "mode": _MODE[cond], "trial": i + 1, "target": 0.1,
                             "counted": counted, "dead_time": 0.25, "travel_time": t,
                             "itae": 0.03 * t * t, "settled": True, "travel_time_bound": None,
                             "itae_bound": None, "max_output_velocity": None, "gain": None,
                             "impacted": None, "note": ""})
            ph, cond = SETTING_CONDS["dynamic"][setting]
            for i in range(2 * n_trials):
                v = vel[setting] / skill * rng.lognormal(0, 0.1)
                rows.append({"participant": p, "group": 1, "phase": ph, "block": 1, "condition": cond,
                             "task": "dynamic", "mode": _MODE[cond], "trial": i + 1, "target": 0.1,
                             "counted": True, "dead_time": None, "travel_time": None, "itae": None,
                             "settled": None, "max_output_velocity": v, "gain": v / 11.0,
                             "impacted": True, "note": ""})
    return rows


def test_percentile_is_the_papers():
    x = np.arange(1.0, 11.0)  # 10 values: the 10th percentile is midway between best and second best
    assert percentile(x, 10) == pytest.approx(1.5)
    assert percentile(x, 90) == pytest.approx(9.5)
    y = np.arange(1.0, 21.0)  # 20 values: midway between the second and the third
    assert percentile(y, 10) == pytest.approx(2.5)
    assert percentile(y, 50) == pytest.approx(10.5)


@pytest.mark.parametrize("n,q", [(10, 0.5), (20, 0.5), (24, 0.5), (10, 0.1), (20, 0.9), (24, 0.1)])
def test_quantile_ci_lies_inside_scipys_exact_interval(n, q):
    x = np.random.default_rng(n).lognormal(0.0, 0.4, n)
    lo, hi = quantile_ci(x, q)
    ref = stats.quantile_test(x, q=float(np.median(x)), p=q).confidence_interval(0.95)
    # scipy's exact (conservative) order-statistic interval; NaN where a side is open
    assert (np.isnan(lo) and np.isnan(ref.low)) or ref.low <= lo
    assert (np.isnan(hi) and np.isnan(ref.high)) or hi <= ref.high
    assert not (np.isnan(lo) and np.isnan(hi))
    if not np.isnan(lo) and not np.isnan(hi):
        assert lo <= percentile(x, 100 * q) <= hi
    assert all(np.isnan(quantile_ci(np.array([]), q)))


@pytest.mark.parametrize("dist", ["normal", "lognormal", "uniform"])
def test_quantile_ci_covers_95_percent_at_the_studys_cell_sizes(dist):
    """Per participant 10 (precision) or 20 (dynamic) values, 24 participants per setting."""
    rng = np.random.default_rng(7)
    reps = 4000
    for n, q in ((10, 0.5), (10, 0.1), (20, 0.5), (20, 0.9), (24, 0.5)):
        if dist == "normal":
            x, true = rng.normal(size=(reps, n)), stats.norm.ppf(q)
        elif dist == "lognormal":
            x, true = np.exp(0.5 * rng.normal(size=(reps, n))), math.exp(0.5 * stats.norm.ppf(q))
        else:
            x, true = rng.uniform(size=(reps, n)), q
        hits = 0
        for row in x:
            lo, hi = quantile_ci(row, q)
            hits += (np.isnan(lo) or lo <= true) and (np.isnan(hi) or true <= hi)
        assert abs(hits / reps - 0.95) <= 0.02, (dist, n, q, hits / reps)


@pytest.mark.slow
def test_expected_outcome_gives_the_expected_verdicts():
    a = analyze(make_rows())
    v = a.verdicts()
    # the data say: H better than L in precision, L better than H in dynamics, A like the best
    assert v["B1"]["travel_time/median"] == "supported"
    assert v["B2"]["max_output_velocity/median"] == "supported"
    assert v["H1.1"]["travel_time/median"] == "supported"
    assert v["H1.2"]["travel_time/median"] == "supported"
    assert v["H2.2"]["itae/median"] == "supported"
    # A is like H in dynamics, not better: H1.3 contradicted, H1.4 (no difference from L) too
    assert v["H1.3"]["max_output_velocity/median"] == "contradicted"
    assert v["H1.4"]["gain/median"] == "contradicted"
    b1 = a.pair("travel_time", "median", "Low", "High")
    assert b1.n == 12 and b1.p < 0.001 and 0.15 < b1.median_diff < 0.25
    assert b1.ci[0] < b1.median_diff < b1.ci[1] and b1.ci[0] > 0
    assert len(a.pairs) == len(PAIRS) * 8


@pytest.mark.slow
def test_the_papers_rule_is_blind_to_direction_and_the_directional_rule_is_not():
    # L better than H in precision: significant, but the wrong way round for B1; the paper's
    # rule (p only, its lines 962-963) supports B1, the directional rule does not
    rows = make_rows(tt={"High": 0.5, "Low": 0.3, "Adaptive": 0.3, "Adaptive*": 0.3})
    a = analyze(rows)
    r = a.pair("travel_time", "median", "Low", "High")
    assert r.p < 0.05 and r.median_diff < 0
    assert r.verdict == "supported" and r.directional == "contradicted"
    assert a.verdicts()["B1"]["travel_time/median"] == "supported"
    assert a.verdicts("directional")["B1"]["travel_time/median"] == "contradicted"
    # where a difference is expected to be absent, both rules read p alike
    h11 = a.pair("travel_time", "median", "Adaptive", "High")
    assert h11.verdict == h11.directional


def test_agreement_counts_the_papers_verdicts_and_lists_every_opposite_sign():
    from dyrac.experiment.analysis.report import agreement, agreement_lines, opposite_sign

    # A slower than H in dynamics, significantly: the paper has A - H > 0, p = 0.34
    rows = make_rows(vel={"High": 12.0, "Low": 15.0, "Adaptive": 10.0, "Adaptive*": 12.0})
    a = analyze(rows)
    g = agreement(a)
    h13 = a.pair("max_output_velocity", "median", "Adaptive", "High")
    assert h13.median_diff < 0 and h13.p < 0.05 and any(r is h13 for r in g.opposite)
    # significant and of the wrong sign: the paper's rule supports H1.3, the directional does not
    assert (h13.verdict, h13.directional) == ("supported", "contradicted")
    total = g.count("paper", "all")
    assert total[1] == 40 and g.count("paper", "median")[1] == 20
    assert total[0] == sum(1 for r in a.pairs
                           if r.verdict == _paper_verdict(r)), "the count is of equal verdicts"
    assert {id(r) for r in g.opposite} == {id(r) for r in a.pairs if opposite_sign(r)}
    assert all(r.median_diff * _paper_diff(r) < 0 for r in g.opposite)
    text = "\n".join(agreement_lines(a))
    assert f"{total[0]} of 40 in all" in text
    for r in g.opposite:
        assert f"{r.measure}/{r.statistic} {r.first} - {r.second}" in text


def _paper_verdict(r):
    from dyrac.experiment.domain.paper import PAPER

    return PAPER.pair(r.measure, r.statistic, r.first, r.second)["verdict"]


def _paper_diff(r):
    from dyrac.experiment.domain.paper import PAPER

    return PAPER.pair(r.measure, r.statistic, r.first, r.second)["median_diff"]


def test_the_papers_own_verdicts_follow_its_rule():
    # the shipped paper verdicts are what the rule gives on the paper's own p-values
    from dyrac.experiment.analysis.report import EXPECT_DIFFERENCE, _verdict
    from dyrac.experiment.domain.paper import PAPER

    n = 0
    for m, stats_ in PAPER.raw["pairs"].items():
        for stat, pairs in stats_.items():
            for name, pp in pairs.items():
                assert _verdict(pp["hypothesis"], float(pp["p"])) == pp["verdict"], (m, stat, name)
                n += 1
    assert n == 40 and len(EXPECT_DIFFERENCE) == 6


@pytest.mark.slow
def test_bootstrap_ci_is_seeded():
    rows = make_rows(seed=3)
    a1, a2 = analyze(rows, seed=7), analyze(rows, seed=7)
    assert [r.ci for r in a1.pairs] == [r.ci for r in a2.pairs]


def test_unsettled_trials_enter_with_their_bound_or_drop():
    rows = make_rows(n_participants=6)
    for r in rows:
        if r["participant"] == 1 and r["condition"] == "PC" and r["counted"]:
            r["travel_time"], r["itae"], r["settled"] = None, None, False
            r["travel_time_bound"], r["itae_bound"], r["note"] = 1.4, 0.05, "not settled"
    a = analyze(rows)
    c = a.cells[("travel_time", "Low", 1)]
    assert c.median == pytest.approx(1.4) and c.unsettled == 10 and a.counts["unsettled"] == 10
    d = analyze(rows, unsettled="drop")
    assert ("travel_time", "Low", 1) not in d.cells


def test_missing_settings_are_na():
    rows = [r for r in make_rows(n_participants=5) if r["phase"] != "task_switch"]
    a = analyze(rows)
    r = a.pair("travel_time", "median", "Adaptive*", "High")
    assert r.verdict == "n/a" and r.n == 0
    assert "n/a" in markdown(a)


def write_trials(path, rows):
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, TRIAL_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else (int(v) if isinstance(v, bool) else v))
                        for k, v in r.items()})


@pytest.mark.slow
def test_report_files_and_readback(tmp_path):
    rows = make_rows(n_participants=8)
    write_trials(tmp_path / "trials.csv", rows)
    back = read_trials(tmp_path / "trials.csv")
    assert len(back) == len(rows) and back[1]["counted"] is True and back[0]["gain"] is None
    a = analyze(back)
    files = write_report(a, tmp_path / "analysis")
    names = {p.name for p in files}
    assert {"tables.md", "tables.csv", "participants.csv", "travel_time_median.png",
            "travel_time_p10.png", "itae_median.png", "max_output_velocity_p90.png",
            "gain_median.png"} <= names
    md = (tmp_path / "analysis" / "tables.md").read_text()
    assert "| Low - High |" in md and "B1 supported" in md and "## Hypotheses" in md
    with (tmp_path / "analysis" / "tables.csv").open() as f:
        t = list(csv.DictReader(f))
    assert len(t) == len(pair_rows(a)) == 40
    tt = [r for r in t if r["measure"] == "travel_time" and r["statistic"] == "median"
          and r["pair"] == "Low - High"][0]
    assert tt["unit"] == "ms" and 150 < float(tt["median_diff"]) < 250  # in ms, as in the paper
    png = (tmp_path / "analysis" / "travel_time_median.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


@pytest.mark.slow
def test_analyze_cli(tmp_path):
    write_trials(tmp_path / "trials.csv", make_rows(n_participants=6))
    r = subprocess.run(DYRAC + ["analyze", str(tmp_path), "--json", "--no-plots"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["participants"] == list(range(1, 7)) and "B1" in s["verdicts"]
    assert (tmp_path / "analysis" / "tables.md").exists()
    missing = subprocess.run(DYRAC + ["analyze", str(tmp_path / "nope")], capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 2
    assert missing.stderr.startswith("dyrac analyze: error: ") and len(missing.stderr.splitlines()) == 1
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    bad = subprocess.run(DYRAC + ["analyze", str(tmp_path / "bad.csv")], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "not a trials table" in bad.stderr
