"""The study directory: trials.csv, the state of the run, the traces.

Layout of ``DIR`` (``dyrac experiment --out DIR``)::

    DIR/study.json          what was asked (seed, phases, trials per block, source,
                            protocol and bench configuration); a resumed run must match
    DIR/trials.csv          one row per trial (:data:`TRIAL_COLUMNS`), appended and
                            flushed as trials end
    DIR/blocks.csv          one row per finished block: the run's state
    DIR/participants.csv    the synthetic participants' parameters (simulation)
    DIR/traces/P01/<phase>_b<block>_<condition>.npz
                            one file per block with trials: every loop cycle of the
                            block (float32 columns :data:`TRACE_COLUMNS`, the cycle's
                            bench time is t0 + i * period) and each trial's
                            trial/target/t_start/t_end, so each trial's trace is the
                            rows from its t_start to its t_end (see :func:`trial_trace`)

Resuming. A block is done when its row is in ``blocks.csv`` (written after its
trials and its trace). On restart with the same ``DIR``, rows of
``trials.csv`` whose block is not done are dropped (a simulated block cut
short is run again from its start; lockstep makes it come out the same) and
finished blocks are skipped. On the bench a block cut short keeps its trials
and goes on from the next trial.

Disk: a trace file holds 9 float32 columns per cycle (36 kB per second of
bench time before compression, about 16 kB after). Familiarization blocks
have no trials and are not traced; a participant's training, reference and
task-switch blocks (570 s of bench time) take about 9 MB, the simulated
24-participant study about 220 MB.
"""

from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dyrac.loop.trace import Trace

from .task import TrialRecord

TRIAL_COLUMNS = ("participant", "group", "phase", "block", "condition", "task", "mode", "trial",
                 "target", "counted", "t_start", "t_end", "dead_time", "travel_time", "itae",
                 "settled", "travel_time_bound", "itae_bound", "max_output_velocity",
                 "max_handle_velocity", "gain", "impacted", "impact_time", "note")
BLOCK_COLUMNS = ("participant", "group", "phase", "block", "condition", "trials", "sim_time_s",
                 "wall_time_s", "source")
TRACE_COLUMNS = ("handle_pos", "handle_vel", "handle_torque_cmd", "joint_pos_set", "tool_pos",
                 "tool_vel", "k", "b", "spring_torque")


class StudyMismatch(ValueError):
    """The directory holds a study run with other settings."""


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def trial_row(participant: int, group: int, rec: TrialRecord) -> dict[str, str]:
    d = asdict(rec)
    d["participant"], d["group"] = participant, group
    return {c: _fmt(d[c]) for c in TRIAL_COLUMNS}


class StudyDir:
    """A study directory, opened for writing (created, or resumed)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.trials_path = self.root / "trials.csv"
        self.blocks_path = self.root / "blocks.csv"
        self.meta_path = self.root / "study.json"
        self.traces = self.root / "traces"

    # -- the settings ------------------------------------------------------------------
    def open(self, meta: dict[str, Any], keep_partial: bool = False) -> None:
        """Create the directory, or check that it holds the same study.

        :param keep_partial: keep the trials of blocks that did not finish
            (the bench: a person's trials are not thrown away).
        """
        self.root.mkdir(parents=True, exist_ok=True)
        if self.meta_path.exists():
            try:
                old = json.loads(self.meta_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise StudyMismatch(f"{self.meta_path}: unreadable ({exc})") from None
            for key, value in meta.items():
                if key == "participants":
                    continue
                if old.get(key) != value:
                    what = key if key not in ("protocol", "config") else f"{key} (file contents)"
                    raise StudyMismatch(f"{self.root} holds a study with another {what}: "
                                        f"{_short(old.get(key))} instead of {_short(value)}; "
                                        "use the same options or another --out")
            meta = {**old, "participants": sorted(set(old.get("participants", []))
                                                  | set(meta.get("participants", [])))}
        tmp = self.meta_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
        os.replace(tmp, self.meta_path)
        self._reconcile(keep_partial)

    def _reconcile(self, keep_partial: bool) -> None:
        """Drop trial rows of blocks that did not finish (simulation), keep the header."""
        done = self.done_blocks()
        keep: list[dict[str, str]] = []
        dropped = 0
        if self.trials_path.exists():
            with self.trials_path.open(newline="") as f:
                for row in csv.DictReader(f):
                    if keep_partial or self._block_key(row) in done:
                        keep.append(row)
                    else:
                        dropped += 1
        if dropped or not self.trials_path.exists():
            tmp = self.trials_path.with_suffix(".tmp")
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, TRIAL_COLUMNS, extrasaction="ignore")
                w.writeheader()
                w.writerows(keep)
            os.replace(tmp, self.trials_path)
        # rewrite the state without a line an interruption cut short
        good: list[dict[str, str]] = []
        if self.blocks_path.exists():
            with self.blocks_path.open(newline="") as f:
                for row in csv.DictReader(f):
                    try:
                        self._block_key(row)
                        float(row["wall_time_s"])
                    except (KeyError, TypeError, ValueError):
                        continue
                    if row.get("source"):
                        good.append(row)
        tmp = self.blocks_path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, BLOCK_COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(good)
        os.replace(tmp, self.blocks_path)

    @staticmethod
    def _block_key(row: dict[str, str]) -> tuple[int, str, int]:
        return int(row["participant"]), row["phase"], int(row["block"])

    # -- state -------------------------------------------------------------------------
    def done_blocks(self) -> set[tuple[int, str, int]]:
        if not self.blocks_path.exists():
            return set()
        out = set()
        with self.blocks_path.open(newline="") as f:
            for row in csv.DictReader(f):
                try:
                    out.add(self._block_key(row))
                except (KeyError, TypeError, ValueError):
                    continue  # a line cut short by an interruption
        return out

    def trials_of(self, participant: int, phase: str, block: int) -> list[int]:
        """Trial numbers already written for a block (the bench resumes after the last)."""
        if not self.trials_path.exists():
            return []
        out = []
        with self.trials_path.open(newline="") as f:
            for row in csv.DictReader(f):
                if (row["participant"], row["phase"], row["block"]) == (str(participant), phase, str(block)):
                    out.append(int(row["trial"]))
        return out

    # -- writing -----------------------------------------------------------------------
    def append_trials(self, participant: int, group: int, records: Iterable[TrialRecord]) -> None:
        with self.trials_path.open("a", newline="") as f:
            w = csv.DictWriter(f, TRIAL_COLUMNS)
            for rec in records:
                w.writerow(trial_row(participant, group, rec))
            f.flush()
            os.fsync(f.fileno())

    def block_done(self, participant: int, group: int, phase: str, block: int, condition: str,
                   trials: int, sim_time: float, wall_time: float, source: str) -> None:
        with self.blocks_path.open("a", newline="") as f:
            csv.writer(f).writerow([participant, group, phase, block, condition, trials,
                                    f"{sim_time:.3f}", f"{wall_time:.3f}", source])
            f.flush()
            os.fsync(f.fileno())

    def write_participants(self, rows: list[dict[str, Any]]) -> None:
        path = self.root / "participants.csv"
        old: dict[str, dict[str, Any]] = {}
        if path.exists():
            with path.open(newline="") as f:
                old = {r["number"]: r for r in csv.DictReader(f)}
        for r in rows:
            old[str(r["number"])] = {k: _fmt(v) for k, v in r.items()}
        if not old:
            return
        cols = list(next(iter(old.values())).keys())
        tmp = path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, cols)
            w.writeheader()
            for key in sorted(old, key=int):
                w.writerow(old[key])
        os.replace(tmp, path)

    def trace_path(self, participant: int, block_key: str) -> Path:
        return self.traces / f"P{participant:02d}" / f"{block_key}.npz"


def save_trace(path: Path, trace: Trace, records: list[TrialRecord], period: float) -> None:
    """One block's trace (see the module's layout), written atomically."""
    cols = trace.as_dict()
    data = {c: cols[c].astype(np.float32) for c in TRACE_COLUMNS}
    data["t0"] = np.array(cols["t"][0] if len(cols["t"]) else 0.0)
    data["period"] = np.array(period)
    data["trial"] = np.array([r.trial for r in records], dtype=np.int16)
    data["target"] = np.array([r.target for r in records])
    data["t_start"] = np.array([r.t_start for r in records])
    data["t_end"] = np.array([r.t_end for r in records])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, path)


def load_trace(path: str | Path) -> dict[str, np.ndarray]:
    """A block trace back: its columns, ``t`` rebuilt, and the per-trial arrays."""
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    n = len(d[TRACE_COLUMNS[0]])
    d["t"] = float(d["t0"]) + np.arange(n) * float(d["period"])
    return d


def trial_trace(block: dict[str, np.ndarray], trial: int) -> dict[str, np.ndarray]:
    """The rows of ``trial`` (1-based) in a loaded block trace, t from the trial's start."""
    i = int(np.nonzero(block["trial"] == trial)[0][0])
    t0, t1 = float(block["t_start"][i]), float(block["t_end"][i])
    t = block["t"]
    sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    out = {c: block[c][sel] for c in TRACE_COLUMNS}
    out["t"] = t[sel] - t0
    return out


def _short(v: Any) -> str:
    s = json.dumps(v, sort_keys=True) if not isinstance(v, str) else v
    return s if len(s) <= 40 else s[:37] + "..."


def read_trials(path: str | Path) -> list[dict[str, Any]]:
    """``trials.csv`` back, with numbers as numbers and empty cells as None."""
    ints = {"participant", "group", "block", "trial"}
    bools = {"counted", "settled", "impacted"}
    text = {"phase", "condition", "task", "mode", "note"}
    out = []
    with Path(path).open(newline="") as f:
        r = csv.DictReader(f)
        missing = [c for c in ("participant", "phase", "condition", "trial") if c not in (r.fieldnames or ())]
        if missing:
            raise ValueError(f"{path}: not a trials table (no {', '.join(missing)} column)")
        for row in r:
            d: dict[str, Any] = {}
            for k, v in row.items():
                if k in text:
                    d[k] = v
                elif v == "" or v is None:
                    d[k] = None
                elif k in ints:
                    d[k] = int(v)
                elif k in bools:
                    d[k] = v == "1"
                else:
                    d[k] = float(v)
            out.append(d)
    return out


__all__ = ["BLOCK_COLUMNS", "StudyDir", "StudyMismatch", "TRACE_COLUMNS", "TRIAL_COLUMNS",
           "load_trace", "read_trials", "save_trace", "trial_row", "trial_trace"]
