"""Synthetic participants learn from the displayed score, and only from it."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dyrac.experiment.participants.learning import NO_SCORE, Learner, displayed_score
from dyrac.experiment.participants.synthetic import BASE_POPULATION, POPULATION, Participant, population_with

START = {"dynamic": {"backswing": 0.3, "backswing_time": 0.25, "pause": 0.04, "effort": 0.8,
                     "overshoot": 0.3},
         "precision": {"reach_time": 0.45, "tolerance": 0.018}}


def strike_score(plan: dict[str, float]) -> float:
    """A made-up tool whose output velocity is best at a 0.12 s backswing without a pause."""
    return 20.0 * plan["effort"] - 200.0 * (plan["backswing_time"] - 0.12) ** 2 - 300.0 * plan["pause"]


def run_trials(learner: Learner, n: int, condition: str = "DR", phase: str = "training",
               block: int = 1) -> list[SimpleNamespace]:
    records = []
    for trial in range(1, n + 1):
        plan = learner.plan(phase, block, condition, "dynamic", trial)
        rec = SimpleNamespace(phase=phase, block=block, condition=condition, task="dynamic",
                              trial=trial, max_output_velocity=strike_score(plan))
        learner.learn(phase, block, trial, rec)
        records.append(rec)
    return records


def test_a_learner_improves_its_score_and_a_non_learner_does_not():
    fast = Learner(START, learning_rate=0.8, explore=0.15, seed=1, participant=1)
    still = Learner(START, learning_rate=0.0, explore=0.15, seed=1, participant=1)
    start = strike_score(fast.strategy("dynamic", "DR"))
    run_trials(fast, 150)
    run_trials(still, 150)
    assert strike_score(fast.strategy("dynamic", "DR")) > start + 2.0
    assert still.strategy("dynamic", "DR") == pytest.approx(Learner(START, 0.0, 0.15, 1, 1)
                                                           .strategy("dynamic", "DR"))
    learned = fast.strategy("dynamic", "DR")
    assert learned["pause"] < START["dynamic"]["pause"]
    assert abs(learned["backswing_time"] - 0.12) < abs(0.25 - 0.12)
    assert learned["effort"] <= 1.0  # never beyond the participant's fastest swing


def test_a_learner_can_learn_to_overlap_its_sub_movements():
    """A made-up tool that is fastest when the forward swing starts 0.06 s before the backswing
    ended (a reversal without a stop): a learner that starts with a 0.04 s pause goes there."""
    def overlap_score(plan: dict[str, float]) -> float:
        return 20.0 - 2000.0 * (plan["pause"] + 0.06) ** 2

    learner = Learner(START, learning_rate=0.8, explore=0.15, seed=2, participant=1)
    for trial in range(1, 201):
        plan = learner.plan("training", 1, "DR", "dynamic", trial)
        rec = SimpleNamespace(phase="training", block=1, condition="DR", task="dynamic", trial=trial,
                              max_output_velocity=overlap_score(plan))
        learner.learn("training", 1, trial, rec)
    assert learner.strategy("dynamic", "DR")["pause"] == pytest.approx(-0.06, abs=0.025)


def test_replay_of_the_records_rebuilds_the_same_learner():
    online = Learner(START, 0.5, 0.12, seed=3, participant=4)
    recs = run_trials(online, 20, "DR", "training", 1) + run_trials(online, 20, "DC", "training", 2)
    replayed = Learner(START, 0.5, 0.12, seed=3, participant=4)
    replayed.replay(recs)
    for cond in ("DR", "DC"):
        assert replayed.strategy("dynamic", cond) == online.strategy("dynamic", cond)
    assert replayed.history == online.history


def test_a_new_condition_starts_from_the_habit_and_conditions_keep_their_own():
    lr = Learner(START, 0.8, 0.15, seed=2, participant=1)
    run_trials(lr, 40, "DR")
    after_dr = lr.strategy("dynamic", "DR")
    # DC is met for the first time: it starts from what DR taught
    assert lr.strategy("dynamic", "DC") == after_dr
    run_trials(lr, 20, "DC", block=2)
    # the reference phase resumes DR where training left it
    assert lr.strategy("dynamic", "DR") == after_dr


def test_the_score_is_what_the_screen_showed():
    rec = SimpleNamespace(travel_time=0.34249, max_output_velocity=None)
    assert displayed_score("precision", rec) == pytest.approx(-0.342)
    assert displayed_score("precision", SimpleNamespace(travel_time=None)) == NO_SCORE["precision"]
    assert displayed_score("dynamic", SimpleNamespace(max_output_velocity=13.86)) == pytest.approx(13.9)
    assert displayed_score("dynamic", SimpleNamespace(max_output_velocity=math.nan)) == NO_SCORE["dynamic"]
    # the value as trials.csv keeps it (6 significant digits) gives the same score
    v = 0.1234567891
    assert displayed_score("precision", SimpleNamespace(travel_time=v)) == \
        displayed_score("precision", SimpleNamespace(travel_time=float(f"{v:.6g}")))


def test_learning_ability_varies_and_some_barely_learn():
    rates = np.array([Participant.draw(p, 1).learning_rate for p in range(1, 25)])
    assert rates.min() < 0.05 and rates.max() > 0.6  # from barely learning to quick learners
    assert len(set(np.round(rates, 6))) > 20


def test_the_population_is_the_literature_with_the_fitted_means():
    from dyrac.experiment.participants.synthetic import FITTED

    for name, (mean, sd, lo, hi) in POPULATION.items():
        b_mean, b_sd, b_lo, b_hi = BASE_POPULATION[name]
        assert (lo, hi) == (b_lo, b_hi)
        if name not in FITTED:
            assert mean == b_mean
        assert sd == pytest.approx(b_sd * FITTED.get("spread", 1.0))
    over = population_with(BASE_POPULATION, {"reach_time": 5.0}, 2.0)
    assert over["reach_time"][0] == BASE_POPULATION["reach_time"][3]  # kept within its clip range
    assert over["backswing"][1] == pytest.approx(2.0 * BASE_POPULATION["backswing"][1])
