"""The study protocol as configuration, and each participant's plan of blocks.

``experiment/domain/study_protocol.toml`` holds the paper's protocol: the conditions
(PR, PC, PA: precision with high, low, adaptive impedance; DR, DC, DA:
dynamic with low, high, adaptive; FH, FL, FA: free familiarization), the
four phases and their orders, the target positions and the tasks' timing.
:func:`load_study_protocol` reads it, lays an optional user file over it and
checks it (one-line :class:`~dyrac.harness.config.ConfigError`).

Phases (the paper's "Experiment Procedure"):

==================  =====================================================================
familiarization     FH, FL, FA, 2 min each, no objective
training            6 blocks x 20 trials, order: row (p - 1) % 6 of the Latin square
reference           6 blocks x 20 trials, PR PC PA DR DC DA (groups 3, 4: PA <-> DA)
task_switch         20 blocks x 2 trials: ten PA and ten DA in a per-group random order
==================  =====================================================================

Groups. The paper had 24 participants in four groups of six, a 6 x 6 Latin
square (rows A-F) for the training phase and a reference order that groups
3 and 4 ran with PA and DA swapped. It does not say how the six rows met the
four groups; here participant p is in group ((p - 1) // 6) % 4 + 1 and takes
row (p - 1) % 6, so every group runs every row once.

Task switch. The paper's figure shows a PA and a DA block "10 x in
randomized order"; we read that as ten blocks of each (20 blocks), which
gives ten counted precision values and twenty dynamic values per
participant, as one reference block does (``task_switch.orders`` sets it).

Precision trials count for the measures when they are the second of a pair
(even trials, 1-based) and lie ``precision.step`` (0.3 rad) from the
previous target; :func:`load_study_protocol` checks that every even trial does.
The first trial of a block starts from the zero position (the participant
brings the handle there before each block).
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dyrac.harness.config import ConfigError, read_toml
from dyrac.loop.impedance import MODES as IMPEDANCE_MODES

STUDY_PROTOCOL_PATH = Path(__file__).with_name("study_protocol.toml")
PHASES = ("familiarization", "training", "reference", "task_switch")
TASKS = ("precision", "dynamic", "free")
MODES = IMPEDANCE_MODES  # the loop's list (dyrac.loop.impedance)


@dataclass(frozen=True)
class BlockSpec:
    """One block of a participant's plan."""

    phase: str
    block: int  #: 1-based within the phase
    condition: str
    task: str  #: precision, dynamic or free
    mode: str  #: H, L or A
    targets: tuple[float, ...] = ()  #: rad, one per trial
    counted: tuple[bool, ...] = ()  #: per trial: counts for the precision measures
    duration: float = 0.0  #: s, free blocks only

    @property
    def key(self) -> str:
        """A name unique within a participant: ``reference_b3_PA``."""
        return f"{self.phase}_b{self.block}_{self.condition}"

    @property
    def trials(self) -> int:
        return len(self.targets)


@dataclass(frozen=True)
class StudyProtocol:
    """The loaded protocol (tables of ``study_protocol.toml``, checked)."""

    raw: dict[str, Any] = field(repr=False)

    def table(self, name: str) -> dict[str, Any]:
        return self.raw[name]

    @property
    def precision(self) -> dict[str, Any]:
        return self.raw["precision"]

    @property
    def dynamic(self) -> dict[str, Any]:
        return self.raw["dynamic"]

    def group_of(self, participant: int) -> int:
        s = self.raw["study"]
        return (participant - 1) // s["group_size"] % s["groups"] + 1

    def latin_row(self, participant: int) -> int:
        """0-based row of the training Latin square."""
        return (participant - 1) % len(self.raw["training"]["latin_square"])

    def condition(self, name: str) -> tuple[str, str]:
        task, mode = self.raw["conditions"][name]
        return task, mode

    def _block(self, phase: str, index: int, cond: str, targets: list[float],
               trials: int | None) -> BlockSpec:
        task, mode = self.condition(cond)
        t = tuple(float(x) for x in targets)
        if trials is not None:
            t = t[:trials]
        counted = tuple(i % 2 == 1 for i in range(len(t))) if task == "precision" else \
            tuple(True for _ in t)
        return BlockSpec(phase, index, cond, task, mode, t, counted)

    def blocks(self, participant: int, phases: tuple[str, ...] = PHASES,
               trials_per_block: int | None = None) -> list[BlockSpec]:
        """The participant's blocks in the order they run, for ``phases``.

        :param trials_per_block: run only the first N trials of every block
            (quick studies; an even N keeps the counted pairs whole).
        """
        if participant < 1:
            raise ConfigError(f"participant numbers start at 1, got {participant}")
        g = self.group_of(participant)
        out: list[BlockSpec] = []
        for phase in PHASES:
            if phase not in phases:
                continue
            if phase == "familiarization":
                f = self.raw["familiarization"]
                for i, cond in enumerate(f["blocks"], 1):
                    task, mode = self.condition(cond)
                    out.append(BlockSpec(phase, i, cond, task, mode, duration=f["duration"]))
            elif phase == "training":
                tr = self.raw["training"]
                row = tr["latin_square"][self.latin_row(participant)]
                for i, cond in enumerate(row, 1):
                    out.append(self._block(phase, i, cond, tr["targets"][:tr["trials"]],
                                           trials_per_block))
            elif phase == "reference":
                rf = self.raw["reference"]
                order = list(rf["order"])
                if g in rf["swap_groups"]:
                    order = [_swap(c) for c in order]
                for i, cond in enumerate(order, 1):
                    out.append(self._block(phase, i, cond, rf["targets"][:rf["trials"]],
                                           trials_per_block))
            else:
                ts = self.raw["task_switch"]
                order = ts["orders"][(g - 1) % len(ts["orders"])]
                used: dict[str, int] = {}
                for i, cond in enumerate(order, 1):
                    k = used.get(cond, 0)
                    used[cond] = k + 1
                    pair = ts["pairs"][k % len(ts["pairs"])]
                    n = ts["trials"] if trials_per_block is None else min(ts["trials"], trials_per_block)
                    out.append(self._block(phase, i, cond, list(pair)[:n], None))
        return out


def _swap(cond: str) -> str:
    return {"PA": "DA", "DA": "PA"}.get(cond, cond)


def _merge(base: dict[str, Any], over: dict[str, Any], where: str) -> None:
    for key, value in over.items():
        name = f"{where}{key}"
        if key not in base:
            raise ConfigError(f"{name}: unknown {'table' if isinstance(value, dict) else 'key'}")
        if isinstance(base[key], dict) and not (where == "" and key == "conditions"):
            if not isinstance(value, dict):
                raise ConfigError(f"{name}: must be a table")
            _merge(base[key], value, name + ".")
        else:
            base[key] = value


def _num(name: str, v: Any, lo: float, hi: float, lo_in: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{name}: must be a number, got {v!r}")
    if v < lo or (v == lo and not lo_in) or v > hi:
        raise ConfigError(f"{name}: must be {'>=' if lo_in else '>'} {lo:g} and <= {hi:g}, got {v:g}")
    return float(v)


def _int(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{name}: must be an integer from {lo} to {hi}, got {v!r}")
    return v


def _targets(name: str, v: Any) -> list[float]:
    if not isinstance(v, list) or not v:
        raise ConfigError(f"{name}: must be a non-empty list of positions (rad)")
    return [_num(f"{name}[{i}]", x, -math.pi, math.pi) for i, x in enumerate(v)]


def _check_pairs(name: str, targets: list[float], step: float, start: float = 0.0) -> None:
    prev = start
    for i, x in enumerate(targets):
        if i % 2 == 1 and abs(abs(x - prev) - step) > 1e-3:
            raise ConfigError(f"{name}[{i}]: a counted (even) trial must lie {step:g} rad from "
                              f"the previous target, {x:g} is {abs(x - prev):.4g} from {prev:g}")
        prev = x


_CONDITION_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}")


def _validate(p: dict[str, Any]) -> None:
    s = p["study"]
    _int("study.participants", s["participants"], 1, 10000)
    _int("study.groups", s["groups"], 1, 100)
    _int("study.group_size", s["group_size"], 1, 1000)
    conds = p["conditions"]
    if not isinstance(conds, dict):
        raise ConfigError("conditions: must be a table")
    for name, v in conds.items():
        if not _CONDITION_NAME.fullmatch(name):
            # a condition's name becomes part of file names (traces, recordings): one plain word
            raise ConfigError(f"conditions: {name!r} is not a condition name (1 to 16 letters, "
                              "digits or '_', starting with a letter)")
        if not (isinstance(v, list) and len(v) == 2 and v[0] in TASKS and v[1] in MODES):
            raise ConfigError(f"conditions.{name}: must be [task, mode] with task in "
                              f"{', '.join(TASKS)} and mode in {', '.join(MODES)}, got {v!r}")

    def cond_list(name: str, v: Any, task: str | None = None) -> None:
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{name}: must be a non-empty list of conditions")
        for c in v:
            if c not in conds:
                raise ConfigError(f"{name}: unknown condition {c!r}")
            if task == "free" and conds[c][0] != "free":
                raise ConfigError(f"{name}: {c} is not a familiarization condition")
            if task == "task" and conds[c][0] == "free":
                raise ConfigError(f"{name}: {c} is a familiarization condition")

    f = p["familiarization"]
    cond_list("familiarization.blocks", f["blocks"], "free")
    _num("familiarization.duration", f["duration"], 0, 3600, lo_in=False)
    step = _num("precision.step", p["precision"]["step"], 0, 2, lo_in=False)
    tr = p["training"]
    _int("training.trials", tr["trials"], 1, 1000)
    if not isinstance(tr["latin_square"], list) or not tr["latin_square"]:
        raise ConfigError("training.latin_square: must be a list of condition rows")
    for i, row in enumerate(tr["latin_square"]):
        cond_list(f"training.latin_square[{i}]", row, "task")
    t = _targets("training.targets", tr["targets"])
    if len(t) < tr["trials"]:
        raise ConfigError(f"training.targets: {len(t)} positions for {tr['trials']} trials")
    _check_pairs("training.targets", t, step)
    rf = p["reference"]
    _int("reference.trials", rf["trials"], 1, 1000)
    cond_list("reference.order", rf["order"], "task")
    if not isinstance(rf["swap_groups"], list) or any(
            isinstance(g, bool) or not isinstance(g, int) for g in rf["swap_groups"]):
        raise ConfigError("reference.swap_groups: must be a list of group numbers")
    t = _targets("reference.targets", rf["targets"])
    if len(t) < rf["trials"]:
        raise ConfigError(f"reference.targets: {len(t)} positions for {rf['trials']} trials")
    _check_pairs("reference.targets", t, step)
    ts = p["task_switch"]
    _int("task_switch.trials", ts["trials"], 1, 2)
    if not isinstance(ts["orders"], list) or not ts["orders"]:
        raise ConfigError("task_switch.orders: must be a list of per-group condition lists")
    for i, row in enumerate(ts["orders"]):
        cond_list(f"task_switch.orders[{i}]", row, "task")
    if not isinstance(ts["pairs"], list) or not ts["pairs"]:
        raise ConfigError("task_switch.pairs: must be a list of [first, second] positions")
    for i, pair in enumerate(ts["pairs"]):
        pr = _targets(f"task_switch.pairs[{i}]", pair)
        if len(pr) != 2:
            raise ConfigError(f"task_switch.pairs[{i}]: must be two positions")
        _check_pairs(f"task_switch.pairs[{i}]", pr, step)
    pc = p["precision"]
    _num("precision.jump_interval", pc["jump_interval"], 0, 60, lo_in=False)
    _num("precision.lead_in", pc["lead_in"], 0, 60)
    _num("precision.move_threshold", pc["move_threshold"], 0, 1, lo_in=False)
    _num("precision.band", pc["band"], 0, 1, lo_in=False)
    _num("precision.hold", pc["hold"], 0, 60, lo_in=False)
    if pc["hold"] >= pc["jump_interval"]:
        raise ConfigError("precision.hold: must be shorter than precision.jump_interval")
    _num("precision.goal_travel_time", pc["goal_travel_time"], 0, 60, lo_in=False)
    d = p["dynamic"]
    _num("dynamic.start_offset", d["start_offset"], 0, 2, lo_in=False)
    _num("dynamic.start_tolerance", d["start_tolerance"], 0, 1, lo_in=False)
    if d["start_tolerance"] >= d["start_offset"]:
        raise ConfigError("dynamic.start_tolerance: must be smaller than dynamic.start_offset "
                          "(the tool must be below the wall when it appears)")
    for key, hi in (("start_dwell", 60), ("approach_timeout", 600), ("strike_timeout", 600),
                    ("after_impact", 60), ("lead_in", 60)):
        _num(f"dynamic.{key}", d[key], 0, hi, lo_in=key in ("after_impact", "lead_in"))
    _num("dynamic.goal_velocity", d["goal_velocity"], 0, 1000, lo_in=False)


def load_study_protocol(path: str | Path | None = None) -> StudyProtocol:
    """The shipped protocol, with the TOML file ``path`` laid over it, checked."""
    raw = read_toml(STUDY_PROTOCOL_PATH, "protocol")
    if path is not None:
        _merge(raw, read_toml(path, "protocol"), "")
    _validate(raw)
    return StudyProtocol(copy.deepcopy(raw))
