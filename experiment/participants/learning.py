"""How a synthetic participant learns from the score shown after every trial.

The paper's participants saw one number after each trial: the travel time
(precision) or the maximum output velocity (dynamic), with the goal (< 300 ms,
> 10 rad/s). They were told nothing about resonance and adapted on their own.
:class:`Learner` models that adaptation as **reward-based learning with motor
exploration**, the model of Therrien, Wolpert and Bastian (2016, Brain
139:101, "Effective reinforcement learning following cerebellar damage
requires a balance between exploration and motor noise"; after Izawa and
Shadmehr 2011, PLoS Comput Biol 7:e1002012, and Dhawale, Smith and Olveczky
2017, Annu Rev Neurosci 40:479, on variability as exploration):

* the participant has a **strategy** per condition, a vector of what a person
  can choose about a movement (strike: backswing size and duration, pause at
  the reversal, negative for a forward swing that starts before the backswing
  ended, so that the hand reverses without a stop (overlapping sub-movements,
  Flash and Henis 1991), forward effort, aim through the target; precision: the
  primary reach's duration and how close the cursor must look before a
  correction is skipped);
* each trial it executes the strategy plus **exploration** (a deliberate
  variation it knows, s.d. ``explore`` in log units per dimension) on top of
  the motor noise it does not know (the ``*_jitter`` of
  :mod:`dyrac.experiment.participants.synthetic`);
* after the trial it reads the **displayed score** (as rounded on the screen:
  travel time to the ms, output velocity to 0.1 rad/s; "not settled" or "no
  impact" count as worse than any score) and compares it with its running
  expectation for the condition (exponential average, rate
  :data:`EXPECTATION_RATE`). If the score beats the expectation, the strategy
  moves by ``learning_rate`` times the exploration that produced it; the
  expectation then moves toward the score. Nothing else is known to it: not
  the tool's stiffness, not the velocity of its own hand.

``learning_rate`` varies between participants and reaches zero: some barely
learn (the paper's participants with gains below 1 with L). ``explore`` is
the size of the deliberate variation.

Transfer. A condition met for the first time starts from the strategy the
participant last used for the same task (what it learned with one tool it
tries first with the next); afterwards every condition keeps its own strategy
and expectation, so the reference phase resumes what training taught, and
the task switch resumes the adaptive conditions' strategies. Familiarization
shows no score (the paper gave no objective there), so nothing is learned
from it.

Determinism. The exploration of trial (phase, block, trial) is drawn from its
own generator seeded by ``(seed, participant, phase, block, trial)``, apart
from the trial's motor noise, and the update reads only the trial's record.
The learner at the start of any block is therefore a pure function of the
participant's earlier trial records: :meth:`Learner.replay` rebuilds it from
``trials.csv`` when a study resumes, and gives the same learner as running
the blocks in one go.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from dyrac.experiment.domain.study_protocol import PHASES

#: rate of the running expectation of the score (per trial)
EXPECTATION_RATE = 0.3
#: score of a trial without one (precision: "not settled", seconds; dynamic: "no impact", rad/s)
NO_SCORE = {"precision": -2.0, "dynamic": 0.0}

#: strategy dimensions, per task: name -> (kind, low, high). "log": the strategy holds log(value)
#: and exploration scales it; "lin": it holds the value (s) and exploration adds explore * scale.
#: The pause reaches below 0: the learner may overlap the forward swing with the backswing (the
#: operator bounds the overlap at OVERLAP_MAX of the backswing's duration)
STRIKE = {"backswing": ("log", 0.08, 0.7), "backswing_time": ("log", 0.07, 0.5),
          "pause": ("lin", -0.15, 0.15), "effort": ("log", 0.4, 1.0), "overshoot": ("log", 0.03, 0.9)}
REACH = {"reach_time": ("log", 0.18, 1.0), "tolerance": ("log", 0.005, 0.028)}
DIMS = {"dynamic": STRIKE, "precision": REACH}
PAUSE_SCALE = 0.05  #: s: one unit of exploration of the pause


@dataclass
class _State:
    theta: np.ndarray  #: the strategy in its own units (log or s)
    expectation: float | None = None


class Learner:
    """One participant's strategies and expectations, trial after trial.

    :param start: the participant's untrained strategy per task, in physical units
        (``{"dynamic": {"backswing": ..., ...}, "precision": {...}}``).
    :param learning_rate: fraction of a rewarded exploration kept (0: never learns).
    :param explore: s.d. of the deliberate variation (log units; the pause in units of
        :data:`PAUSE_SCALE`).
    :param seed: the study's seed; ``participant``: the participant's number.
    """

    def __init__(self, start: Mapping[str, Mapping[str, float]], learning_rate: float,
                 explore: float, seed: int, participant: int) -> None:
        self.learning_rate = learning_rate
        self.explore = explore
        self.seed = seed
        self.participant = participant
        self._habit = {task: self._encode(task, start[task]) for task in DIMS}
        self._cond: dict[str, _State] = {}
        self._pending: dict[tuple[str, int, int], tuple[str, str, np.ndarray]] = {}
        self.history: list[tuple[str, int, str, int, float]] = []  #: (phase, block, cond, trial, score)

    # -- units ------------------------------------------------------------------------
    @staticmethod
    def _encode(task: str, values: Mapping[str, float]) -> np.ndarray:
        out = []
        for name, (kind, lo, hi) in DIMS[task].items():
            v = min(hi, max(lo, float(values[name])))
            out.append(math.log(v) if kind == "log" else v)
        return np.array(out)

    @staticmethod
    def _decode(task: str, theta: np.ndarray) -> dict[str, float]:
        out = {}
        for (name, (kind, lo, hi)), x in zip(DIMS[task].items(), theta):
            v = math.exp(x) if kind == "log" else x
            out[name] = min(hi, max(lo, v))
        return out

    @staticmethod
    def _clip(task: str, theta: np.ndarray) -> np.ndarray:
        out = theta.copy()
        for i, (kind, lo, hi) in enumerate(DIMS[task].values()):
            a, b = (math.log(lo), math.log(hi)) if kind == "log" else (lo, hi)
            out[i] = min(b, max(a, out[i]))
        return out

    def _state(self, task: str, condition: str) -> _State:
        st = self._cond.get(condition)
        if st is None:
            st = self._cond[condition] = _State(self._habit[task].copy())
        return st

    def strategy(self, task: str, condition: str) -> dict[str, float]:
        """The condition's current strategy (no exploration), physical units."""
        return self._decode(task, self._state(task, condition).theta)

    # -- a trial ----------------------------------------------------------------------
    def plan(self, phase: str, block: int, condition: str, task: str, trial: int) -> dict[str, float]:
        """What the participant does in this trial: the strategy plus this trial's exploration."""
        st = self._state(task, condition)
        rng = np.random.default_rng([self.seed, self.participant, PHASES.index(phase), block, trial,
                                     0x1EA2])
        scale = np.array([1.0 if kind == "log" else PAUSE_SCALE for kind, _, _ in DIMS[task].values()])
        eps = rng.normal(0.0, self.explore, len(scale)) * scale
        tried = self._clip(task, st.theta + eps)
        self._pending[(phase, block, trial)] = (condition, task, tried - st.theta)
        return self._decode(task, tried)

    def learn(self, phase: str, block: int, trial: int, record: Any) -> None:
        """The trial's result as the screen showed it: update strategy and expectation."""
        key = (phase, block, trial)
        if key not in self._pending:
            return
        condition, task, eps = self._pending.pop(key)
        r = displayed_score(task, record)
        st = self._cond[condition]
        if st.expectation is not None and r > st.expectation:
            st.theta = self._clip(task, st.theta + self.learning_rate * eps)
        st.expectation = r if st.expectation is None else (
            st.expectation + EXPECTATION_RATE * (r - st.expectation))
        self._habit[task] = st.theta.copy()
        self.history.append((phase, block, condition, trial, r))

    def replay(self, records: Iterable[Any]) -> None:
        """Learn from earlier trials' records (in the order they ran) without simulating them."""
        for rec in records:
            if rec.task not in DIMS:
                continue
            self.plan(rec.phase, int(rec.block), rec.condition, rec.task, int(rec.trial))
            self.learn(rec.phase, int(rec.block), int(rec.trial), rec)


def displayed_score(task: str, record: Any) -> float:
    """The score as the participant read it (higher is better): -travel time in s rounded to the
    ms, or the output velocity rounded to 0.1 rad/s; a trial without one scores :data:`NO_SCORE`."""
    if task == "precision":
        tt = _num(getattr(record, "travel_time", None))
        return NO_SCORE[task] if tt is None else -round(tt * 1000.0) / 1000.0
    v = _num(getattr(record, "max_output_velocity", None))
    return NO_SCORE[task] if v is None else round(v * 10.0) / 10.0


def _num(v: Any) -> float | None:
    """The value as ``trials.csv`` keeps it (6 significant digits): a resumed study reads the
    same score as the uninterrupted run saw."""
    if v is None or v == "":
        return None
    f = float(v)
    return None if math.isnan(f) else float(f"{f:.6g}")
