"""Law design at scale: a sweep over impedance laws x synthetic participants x both tasks.

A **point** is one law with its parameters and one stiffness-motor
bandwidth: the paper's exponential law (``a``, ``v_min``, ``v_max``,
``k_min``), the ``peak_hold`` law (the same and ``hold_decay``), or the
fixed H and L, each at ``stiffness_cutoff_hz``. :func:`grid_points` builds
the grid (every combination of the values given, per law; H, L and the
paper's law are always in it, at every bandwidth of the grid), or
:func:`search_points` a random search within ranges.

A **unit** is one point, one synthetic participant and one task: the
participant's reference-phase block of that task (PA or DA, its targets and
its trials' scatter: every point sees the same participants and the same
trials), the first ``trials`` trials, with the point's law in place of the
block's mode. By default the participants of a sweep do not learn (no
learner, see :mod:`dyrac.experiment.participants.learning`): every law meets the same
strikes and reaches, so differences between points are the laws' own. With
``training`` each unit's participant first runs the task's training-phase
block of the adaptive condition (all its trials, the study's targets) with
the point's law, learning from the displayed score as in a study, and then
the reference block with what it learned (still learning, as in a study):
what learning participants make of each law, H and L included. Units run on
the batch simulator (:mod:`dyrac.experiment.simulation.batch`),
a chunk of units per task of the engine: local worker processes, or a Dask
cluster (:mod:`dyrac.experiment.runs.cluster`).

The sweep folder (``dyrac sweep --out DIR``)::

    DIR/sweep.json   what was asked (points, participants, trials, seed, protocol and
                     configuration); a resumed sweep must match it
    DIR/units.csv    one row per finished unit, appended and flushed as chunks end;
                     ``halted``: the loop's halt reason for a unit whose run halted
                     (motion beyond the safety envelope), its measures left empty
    DIR/points.csv   one row per point: its law and parameters and the medians over
                     participants of the per-participant medians (travel time, ITAE,
                     output velocity, gain) of the units that did not halt, each
                     with its 95 % bootstrap CI over participants and the paired
                     difference from H at the point's bandwidth (median over
                     participants, exact Wilcoxon p), the Pareto flag (never for a
                     point with a halted unit), the number of units that halted,
                     the marker (paper, H, L)
    DIR/pareto.png   precision against dynamic performance, the Pareto front drawn,
                     the paper's law and H and L marked

Resuming: the same command with the same ``DIR`` runs only the units not in
``units.csv`` (a line an interruption cut short is dropped); units are pure
functions of their inputs, so the result is that of an uninterrupted sweep.
One writer at a time (a lock on ``DIR/sweep.lock``).

Per-participant medians: counted precision trials (the second of each pair,
as the study counts them); a trial that never settled counts with the lower
bound it proves (``travel_time_bound``, ``itae_bound``), which favours no
law; dynamic trials without an impact are left out.
"""

from __future__ import annotations

import copy
import csv
import itertools
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from dyrac.hal.files import atomic_path
from dyrac.harness.config import ConfigError, check_config

from dyrac.experiment.domain.store import ResultsFolder, _append_lines, _csv_text, _drop_cut_line, _fsync_dir
from dyrac.experiment.domain.study_protocol import StudyProtocol
from dyrac.experiment.participants.synthetic import POPULATION, Participant
from dyrac.experiment.simulation.batch import BlockJob, run_blocks

#: sweep keys: where each lives in the configuration and which laws it applies to
KEYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "a": ("impedance.a", ("exponential", "peak_hold")),
    "v_min": ("impedance.v_min", ("exponential", "peak_hold")),
    "v_max": ("impedance.v_max", ("exponential", "peak_hold")),
    "k_min": ("impedance.k_min", ("exponential", "peak_hold")),
    "hold_decay": ("impedance.hold_decay", ("peak_hold",)),
    "stiffness_cutoff_hz": ("actuator.stiffness_cutoff_hz", ("H", "L", "exponential", "peak_hold")),
}
SWEEP_LAWS = ("exponential", "peak_hold")
TASKS = ("precision", "dynamic")
CONDITION = {"precision": "PA", "dynamic": "DA"}
UNIT_COLUMNS = ("point", "participant", "task", "trials", "travel_time", "itae", "output_velocity",
                "gain", "sim_time_s", "halted")
MEASURES = ("travel_time", "itae", "output_velocity", "gain")
#: each measure's column in points.csv and its scale from the units' SI values
POINT_MEASURES = {"travel_time": ("travel_time_ms", 1e3), "itae": ("itae_mrad_s2", 1e3),
                  "output_velocity": ("output_velocity", 1.0), "gain": ("gain", 1.0)}
#: per measure: the CI over participants and the paired difference from H (points.csv)
STAT_COLUMNS = tuple(f"{col}_{what}" for col, _ in POINT_MEASURES.values()
                     for what in ("lo", "hi", "vs_h", "vs_h_p"))
POINT_COLUMNS = ("point", "marker", "mode", "law", "a", "v_min", "v_max", "k_min", "hold_decay",
                 "stiffness_cutoff_hz", "participants", "travel_time_ms", "itae_mrad_s2",
                 "output_velocity", "gain", *STAT_COLUMNS, "pareto", "halted", "config")
#: the bootstrap resamples of a point's CI, and its generator's seed (the same CI every run)
CI_RESAMPLES, CI_SEED = 2000, 0
#: meta keys a sweep folder written before the key existed holds implicitly
META_DEFAULTS: dict[str, Any] = {"training": False}


class SweepMismatch(ValueError):
    """The folder holds another sweep (one-line message)."""


@dataclass(frozen=True)
class Point:
    """One law at one stiffness-motor bandwidth; ``values`` are the swept keys' values."""

    mode: str  #: H, L or A
    law: str  #: fixed, exponential or peak_hold
    values: tuple[tuple[str, float], ...] = ()

    @property
    def key(self) -> str:
        vals = ",".join(f"{k}={v:g}" for k, v in self.values)
        return f"{self.mode}:{self.law}" + (f":{vals}" if vals else "")

    def config(self, base: dict[str, Any]) -> dict[str, Any]:
        """``base`` with this point's law and values, checked as a configuration file would be."""
        cfg = copy.deepcopy(base)
        cfg["impedance"]["mode"] = self.mode
        if self.law != "fixed":
            cfg["impedance"]["law"] = self.law
        for k, v in self.values:
            table, name = KEYS[k][0].split(".")
            cfg[table][name] = float(v)
        try:
            check_config(cfg)
        except ConfigError as exc:
            raise ConfigError(f"sweep point {self.key}: {exc}") from None
        return cfg

    def row(self, cfg: dict[str, Any]) -> dict[str, Any]:
        """The point's parameters as the configuration gives them (for points.csv)."""
        i = cfg["impedance"]
        adaptive = self.mode == "A"
        return {"mode": self.mode, "law": self.law,
                "a": i["a"] if adaptive else None, "v_min": i["v_min"] if adaptive else None,
                "v_max": i["v_max"] if adaptive else None, "k_min": i["k_min"] if adaptive else None,
                "hold_decay": i["hold_decay"] if self.law == "peak_hold" else None,
                "stiffness_cutoff_hz": cfg["actuator"]["stiffness_cutoff_hz"]}


def parse_values(text: str) -> tuple[str, list[float]]:
    """``KEY=V1,V2,...`` -> (key, values); one-line :class:`ConfigError` on a bad one."""
    key, sep, vals = text.partition("=")
    key = key.strip()
    if not sep or key not in KEYS:
        raise ConfigError(f"--grid {text!r}: expected KEY=V1,V2,... with KEY one of {', '.join(KEYS)}")
    out = []
    for v in vals.split(","):
        try:
            x = float(v)
        except ValueError:
            raise ConfigError(f"--grid {text!r}: {v!r} is not a number") from None
        if not math.isfinite(x):
            raise ConfigError(f"--grid {text!r}: values must be finite, got {v!r}")
        out.append(x)
    if not out:
        raise ConfigError(f"--grid {text!r}: no values")
    return key, sorted(set(out))


def parse_range(text: str) -> tuple[str, float, float]:
    """``KEY=LO:HI`` -> (key, lo, hi)."""
    key, sep, rng = text.partition("=")
    lo_s, sep2, hi_s = rng.partition(":")
    key = key.strip()
    if not sep or not sep2 or key not in KEYS:
        raise ConfigError(f"--range {text!r}: expected KEY=LO:HI with KEY one of {', '.join(KEYS)}")
    try:
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise ConfigError(f"--range {text!r}: LO and HI must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError(f"--range {text!r}: need finite LO < HI")
    return key, lo, hi


def _baselines(cutoffs: list[float] | None) -> list[Point]:
    fc = [(("stiffness_cutoff_hz", c),) for c in cutoffs] if cutoffs else [()]
    out = []
    for vals in fc:
        out += [Point("H", "fixed", vals), Point("L", "fixed", vals), Point("A", "exponential", vals)]
    return out


def grid_points(grid: dict[str, list[float]], laws: Iterable[str] = SWEEP_LAWS) -> list[Point]:
    """Every combination of ``grid``'s values for each law (the keys that apply to it), plus
    H, L and the paper's law at every stiffness-motor bandwidth of the grid."""
    points = _baselines(grid.get("stiffness_cutoff_hz"))
    for law in laws:
        keys = [k for k in grid if law in KEYS[k][1]]
        for combo in itertools.product(*(grid[k] for k in keys)):
            points.append(Point("A", law, tuple(zip(keys, combo))))
    return _unique(points)


def search_points(ranges: dict[str, tuple[float, float]], n: int, seed: int,
                  laws: Iterable[str] = SWEEP_LAWS) -> list[Point]:
    """``n`` points per law drawn uniformly within ``ranges`` (seeded), plus the baselines."""
    rng = np.random.default_rng([seed, 0x5EE9])
    points = _baselines(None)
    for law in laws:
        keys = [k for k in ranges if law in KEYS[k][1]]
        for _ in range(n):
            vals = tuple((k, float(np.round(rng.uniform(*ranges[k]), 4))) for k in keys)
            points.append(Point("A", law, vals))
    return _unique(points)


def _unique(points: list[Point]) -> list[Point]:
    seen: dict[str, Point] = {}
    for p in points:
        seen.setdefault(p.key, p)
    return list(seen.values())


# -- the work ---------------------------------------------------------------------------------
def unit_specs(protocol: StudyProtocol, participant: int, trials: int) -> dict[str, Any]:
    """The participant's reference-phase PA and DA blocks, first ``trials`` trials."""
    out = {}
    for spec in protocol.blocks(participant, ("reference",), trials):
        for task, cond in CONDITION.items():
            if spec.condition == cond:
                out[task] = spec
    return out


def training_spec(protocol: StudyProtocol, participant: int, task: str) -> Any:
    """The participant's training-phase block of the task's adaptive condition (every trial)."""
    for spec in protocol.blocks(participant, ("training",)):
        if spec.condition == CONDITION[task]:
            return spec
    raise ConfigError(f"the study protocol's training phase has no {CONDITION[task]} block")


def run_units(cfgs: dict[str, dict[str, Any]], raw_protocol: dict[str, Any],
              units: list[tuple[str, int, str]], seed: int, trials: int,
              width: int = 64, training: bool = False) -> list[dict[str, Any]]:
    """Run ``units`` (point key, participant, task) on the batch simulator; one row each.

    ``cfgs`` maps point keys to their configurations. A pure function of its
    arguments: any process, any machine, any chunking gives the same rows.
    With ``training`` each unit's participant learns (its own learner, fresh
    per unit): first through the task's training block with the point's law,
    then through the counted block.
    """
    import dataclasses

    protocol = StudyProtocol(raw_protocol)
    base = next(iter(cfgs.values()))
    people = {(key, p, task): Participant.draw(p, seed) for key, p, task in units}
    learners = {u: person.learner(seed) if training else None for u, person in people.items()}
    batch_width = max(1, min(width, len(units)))
    if training:
        warm = [BlockJob(dataclasses.replace(training_spec(protocol, p, task),
                                             mode=cfgs[key]["impedance"]["mode"]),
                         people[(key, p, task)], seed, key=(key, p, task), cfg=cfgs[key],
                         record_trace=False, learner=learners[(key, p, task)])
                for key, p, task in units]
        warm_halted = {r.job.key: f"training: {r.halted}" for r in
                       run_blocks(base, protocol, warm, width=batch_width, record_trace=False) if r.halted}
    else:
        warm_halted = {}
    jobs = []
    for key, p, task in units:
        spec = unit_specs(protocol, p, trials)[task]
        spec = dataclasses.replace(spec, mode=cfgs[key]["impedance"]["mode"])
        jobs.append(BlockJob(spec, people[(key, p, task)], seed, key=(key, p, task), cfg=cfgs[key],
                             record_trace=False, learner=learners[(key, p, task)]))
    runs = run_blocks(base, protocol, jobs, width=batch_width, record_trace=False)
    rows = []
    for r in runs:
        key, p, task = r.job.key
        # a halted unit's trials are no data (its training's halt included): its measures stay
        # empty, its reason is kept
        halted = warm_halted.get(r.job.key) or r.halted
        measures = unit_measures(task, [] if halted else r.records)
        rows.append({"point": key, "participant": p, "task": task, "trials": len(r.records),
                     **measures, "sim_time_s": round(r.sim_time_s, 3), "halted": halted})
    rows.sort(key=lambda d: (d["point"], d["participant"], d["task"]))
    return rows


def _median(xs: list[float]) -> float | None:
    return float(statistics.median(xs)) if xs else None


def unit_measures(task: str, records: list[Any]) -> dict[str, float | None]:
    """Per-participant medians of one unit's trials."""
    if task == "precision":
        c = [r for r in records if r.counted]
        tt = [r.travel_time if r.travel_time is not None else r.travel_time_bound for r in c]
        it = [r.itae if r.itae is not None else r.itae_bound for r in c]
        return {"travel_time": _median([x for x in tt if x is not None]),
                "itae": _median([x for x in it if x is not None]), "output_velocity": None, "gain": None}
    hit = [r for r in records if r.impacted]
    return {"travel_time": None, "itae": None,
            "output_velocity": _median([r.max_output_velocity for r in hit
                                        if r.max_output_velocity is not None]),
            "gain": _median([r.gain for r in hit if r.gain is not None])}


# -- the folder -------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


class SweepDir(ResultsFolder):
    """A sweep folder opened for writing: checked against what is asked, locked, resumable
    (the study's folder rules, :class:`~dyrac.experiment.domain.store.ResultsFolder`)."""

    META = "sweep.json"
    LOCK = "sweep.lock"
    KIND = "sweep"
    WRITER = "another dyrac sweep"
    Mismatch = SweepMismatch
    Locked = SweepMismatch

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.units_path = self.root / "units.csv"
        self.points_path = self.root / "points.csv"
        self.plot_path = self.root / "pareto.png"

    def open(self, meta: dict[str, Any]) -> None:
        self._create()
        try:
            old = self._old_meta()
            if old is None:
                self._write_meta(meta)
            else:
                self._check_meta(old, meta, defaults=META_DEFAULTS)
            _drop_cut_line(self.units_path)  # a kill in the middle of a write: its cut last line
            self._reconcile()
        except BaseException:
            self.close()
            raise

    def _reconcile(self) -> None:
        rows = self.rows()
        with atomic_path(self.units_path) as tmp:
            tmp.write_text(_csv_text([UNIT_COLUMNS, *([_fmt(r[c]) for c in UNIT_COLUMNS] for r in rows)]))
        _fsync_dir(self.root)

    def rows(self) -> list[dict[str, Any]]:
        """Every finished unit; a row that cannot be read is refused (:class:`SweepMismatch`, naming
        its line), never dropped: a kill leaves at most a cut last line, which :meth:`open` removes."""
        if not self.units_path.exists():
            return []
        out = []
        with self.units_path.open(newline="") as f:
            for line, r in enumerate(csv.DictReader(f), start=2):
                try:
                    row = {"point": r["point"], "participant": int(r["participant"]), "task": r["task"],
                           "trials": int(r["trials"]), "sim_time_s": float(r["sim_time_s"]),
                           "halted": r.get("halted") or None}  # a folder from before the column
                    for m in MEASURES:
                        row[m] = float(r[m]) if r[m] else None
                    if row["task"] not in TASKS:
                        raise ValueError(f"unknown task {row['task']!r}")
                except (KeyError, TypeError, ValueError) as exc:
                    raise SweepMismatch(f"{self.units_path}:{line}: not a unit's row ({exc}); move the "
                                        "file away to run the sweep again") from None
                out.append(row)
        return out

    def done(self) -> set[tuple[str, int, str]]:
        return {(r["point"], r["participant"], r["task"]) for r in self.rows()}

    def append(self, rows: list[dict[str, Any]]) -> None:
        """A batch of units' rows in one synced write of whole lines (as the study's trials)."""
        _append_lines(self.units_path, _csv_text([_fmt(r.get(c)) for c in UNIT_COLUMNS] for r in rows))


# -- the table and the plot ---------------------------------------------------------------------
def summarize(points: list[Point], cfgs: dict[str, dict[str, Any]], rows: list[dict[str, Any]],
              paper_cutoff: float) -> list[dict[str, Any]]:
    """One row per point: medians over participants with their CI, the paired difference from H
    at the point's bandwidth, the Pareto flag, the marker."""
    from dyrac.experiment.analysis.report import bootstrap_median_ci, wilcoxon_p

    by: dict[str, dict[str, dict[int, float]]] = {p.key: {m: {} for m in MEASURES} for p in points}
    count: dict[str, set[int]] = {p.key: set() for p in points}
    halted: dict[str, int] = {p.key: 0 for p in points}
    for r in rows:
        if r["point"] not in by:
            continue
        if r.get("halted"):
            halted[r["point"]] += 1
            continue
        count[r["point"]].add(r["participant"])
        for m in MEASURES:
            if r[m] is not None:
                by[r["point"]][m][r["participant"]] = r[m]
    h_at = {cfgs[p.key]["actuator"]["stiffness_cutoff_hz"]: p.key for p in points if p.mode == "H"}
    out = []
    for p in points:
        row: dict[str, Any] = {"point": p.key, **p.row(cfgs[p.key]), "participants": len(count[p.key]),
                               "halted": halted[p.key]}
        h = h_at.get(cfgs[p.key]["actuator"]["stiffness_cutoff_hz"])
        for m, (col, scale) in POINT_MEASURES.items():
            vals = by[p.key][m]
            med = _median(list(vals.values()))
            row[col] = None if med is None else round(med * scale, 4)
            lo = hi = diff = pval = None
            if vals:
                rng = np.random.default_rng(CI_SEED)
                lo, hi = (round(x * scale, 4) for x in
                          bootstrap_median_ci(np.array(list(vals.values())), rng, n=CI_RESAMPLES))
            if h is not None and h != p.key:
                both = sorted(set(vals) & set(by[h][m]))
                if both:
                    d = np.array([vals[i] - by[h][m][i] for i in both])
                    diff, pval = round(float(np.median(d)) * scale, 4), wilcoxon_p(d)
                    pval = None if math.isnan(pval) else round(pval, 4)
            row.update({f"{col}_lo": lo, f"{col}_hi": hi, f"{col}_vs_h": diff, f"{col}_vs_h_p": pval})
        row["marker"] = _marker(p, cfgs[p.key], paper_cutoff)
        out.append(row)
    front = pareto(out)
    for r in out:
        r["pareto"] = r["point"] in front
    return out


def _marker(p: Point, cfg: dict[str, Any], paper_cutoff: float) -> str:
    if cfg["actuator"]["stiffness_cutoff_hz"] != paper_cutoff:
        return ""
    if p.mode in ("H", "L"):
        return p.mode
    if p.law == "exponential" and not [k for k, _ in p.values if k != "stiffness_cutoff_hz"]:
        return "paper"
    return ""


def pareto(rows: list[dict[str, Any]]) -> set[str]:
    """Points no other point beats on travel time (lower) and output velocity (higher) at once;
    a point with a unit that halted is no candidate."""
    ok = [r for r in rows if r["travel_time_ms"] is not None and r["output_velocity"] is not None
          and not r.get("halted")]
    front = set()
    for r in ok:
        dominated = any(o is not r and o["travel_time_ms"] <= r["travel_time_ms"]
                        and o["output_velocity"] >= r["output_velocity"]
                        and (o["travel_time_ms"] < r["travel_time_ms"]
                             or o["output_velocity"] > r["output_velocity"]) for o in ok)
        if not dominated:
            front.add(r["point"])
    return front


def write_law_config(path: Path, point: Point, cfg: dict[str, Any]) -> None:
    """The point as a configuration file: ``dyrac run --config FILE`` runs its law on the bench.

    It holds the law ([impedance]: mode, law and every parameter the law reads) and the
    simulated stiffness motor's bandwidth ([actuator], used by the simulator only: on the
    bench the motor is the real one).
    """
    i = cfg["impedance"]
    keys = ["mode", "law", "k_high", "b_high", "k_low", "b_low", "k_max", "k_min", "d_max", "d_min",
            "a", "inertia", "v_min", "v_max", "b_max", "hold_decay"]
    lines = [f"# sweep point {point.key}", "[impedance]"]
    for k in keys:
        v = i[k]
        lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {float(v)!r}")
    lines += ["", "[actuator]  # the simulator's stiffness motor; the bench has its own",
              f"stiffness_cutoff_hz = {float(cfg['actuator']['stiffness_cutoff_hz'])!r}", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)


def write_points(path: Path, table: list[dict[str, Any]]) -> None:
    """``points.csv``, whole (through the output door's temporary file and rename)."""
    with atomic_path(path) as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, POINT_COLUMNS)
            w.writeheader()
            for r in table:
                w.writerow({c: _fmt(r.get(c)) for c in POINT_COLUMNS})


def plot_pareto(path: Path, table: list[dict[str, Any]], title: str) -> None:
    """Two panels: travel time vs output velocity, ITAE vs gain; the front and the markers."""
    import matplotlib.pyplot as plt

    fig = pareto_figure(table, title)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def pareto_figure(table: list[dict[str, Any]], title: str) -> Any:
    """The figure of :func:`plot_pareto` (a matplotlib ``Figure``), every label inside it.

    The points sit inside margins of their axes, and each marker's label is put on
    the side of its point that faces the axes' middle, so a marker at an extreme
    (H and L are) keeps its label on the figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    panels = (("travel_time_ms", "output_velocity", "travel time (ms), lower is more precise",
               "max output velocity (rad/s), higher is more dynamic"),
              ("itae_mrad_s2", "gain", "ITAE (mrad s^2), lower is more precise",
               "gain (output / handle velocity)"))
    colours = {"exponential": "tab:blue", "peak_hold": "tab:orange", "fixed": "tab:gray"}
    for ax, (xk, yk, xl, yl) in zip(axes, panels):
        for law, c in colours.items():
            pts = [r for r in table if r["law"] == law and r[xk] is not None and r[yk] is not None]
            if pts:
                ax.scatter([r[xk] for r in pts], [r[yk] for r in pts], s=22, c=c, alpha=0.75,
                           label={"fixed": "H / L"}.get(law, f"A, {law}"))
        front = sorted((r for r in table if r["pareto"] and r[xk] is not None and r[yk] is not None),
                       key=lambda r: r["travel_time_ms"])
        if xk == "travel_time_ms" and front:
            ax.plot([r[xk] for r in front], [r[yk] for r in front], "k--", lw=1, label="Pareto front")
        marked = [r for r in table if r["marker"] and r[xk] is not None and r[yk] is not None]
        for r in marked:
            ax.scatter([r[xk]], [r[yk]], s=140, facecolors="none", edgecolors="red", linewidths=1.5)
        ax.margins(x=0.08, y=0.1)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        for r in marked:  # the label on the side facing the middle of the axes
            right = r[xk] > 0.5 * (x0 + x1)
            top = r[yk] > 0.5 * (y0 + y1)
            ax.annotate({"paper": "paper's A"}.get(r["marker"], r["marker"]), (r[xk], r[yk]),
                        textcoords="offset points", xytext=(-8 if right else 8, -8 if top else 8),
                        ha="right" if right else "left", va="top" if top else "bottom", color="red")
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


# -- the sweep --------------------------------------------------------------------------------
@dataclass
class SweepOptions:
    participants: tuple[int, ...] = tuple(range(1, 25))
    trials: int = 10
    seed: int = 1
    jobs: int = 2  #: local worker processes
    width: int = 64  #: lanes per batch
    chunk: int = 32  #: units per task of the engine
    cluster: str | None = None  #: Dask scheduler address (None: local processes)
    training: bool = False  #: each unit's participant learns: a training block with the law first


@dataclass
class SweepSummary:
    points: int = 0
    units_run: int = 0
    units_skipped: int = 0
    #: every unit of the sweep (this run's and earlier runs') whose run halted:
    #: (point, participant, task, the halt reason)
    halted: list[tuple[str, int, str, str]] = field(default_factory=list)
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    table: list[dict[str, Any]] = field(default_factory=list)


def sweep_meta(points: list[Point], cfgs: dict[str, dict[str, Any]], protocol: StudyProtocol,
               opts: SweepOptions) -> dict[str, Any]:
    from dyrac.harness.parts import protocol_from

    base = cfgs[points[0].key] if points else None
    return {"version": 1, "points": [p.key for p in points], "participants": list(opts.participants),
            # keyed on the DBC's content (its identity), not on its path
            "dbc_identity": str(protocol_from(base).identity) if base is not None else None,
            "trials": opts.trials, "seed": opts.seed, "training": opts.training, "protocol": protocol.raw,
            "config": cfgs[points[0].key] if points else {},
            "population": {k: list(v) for k, v in POPULATION.items()}}


def run_sweep(out: str | Path, base_cfg: dict[str, Any], protocol: StudyProtocol, points: list[Point],
              opts: SweepOptions, progress: Callable[[int, int], None] | None = None) -> SweepSummary:
    """Run (or resume) the sweep in ``out``; write units.csv, points.csv and pareto.png."""
    if opts.trials < 2:
        raise ConfigError("a sweep needs at least 2 trials per block (a counted precision pair)")
    from dyrac.harness.parts import check_against_dbc, protocol_from

    cfgs = {p.key: p.config(base_cfg) for p in points}
    dbc = protocol_from(base_cfg)
    for c in cfgs.values():
        check_against_dbc(c, dbc)
    store = SweepDir(out)
    store.open(sweep_meta(points, cfgs, protocol, opts))
    try:
        done = store.done()
        units = [(p.key, n, task) for p in points for n in opts.participants for task in TASKS]
        todo = [u for u in units if u not in done]
        summary = SweepSummary(points=len(points), units_skipped=len(units) - len(todo))
        # group units of a participant and task together: neighbours in a batch share nothing,
        # but chunks of similar lengths keep the slots full
        todo.sort(key=lambda u: (u[2], u[1], u[0]))
        chunks = [todo[i:i + opts.chunk] for i in range(0, len(todo), opts.chunk)]
        t0 = time.perf_counter()
        n_done = 0

        def take(rows: list[dict[str, Any]]) -> None:
            nonlocal n_done
            store.append(rows)
            n_done += len(rows)
            summary.units_run += len(rows)
            summary.sim_time_s += sum(r["sim_time_s"] for r in rows)
            if progress is not None:
                progress(n_done, len(todo))

        if chunks:
            from .cluster import map_chunks

            args = [(({k: cfgs[k] for k in {u[0] for u in c}}), protocol.raw, c, opts.seed, opts.trials,
                     opts.width, opts.training) for c in chunks]
            map_chunks(run_units, args, jobs=opts.jobs, cluster=opts.cluster, on_result=take)
        summary.wall_time_s = time.perf_counter() - t0
        rows = store.rows()
        summary.halted = sorted((r["point"], r["participant"], r["task"], r["halted"]) for r in rows
                                if r["halted"])
        table = summarize(points, cfgs, rows, base_cfg["actuator"]["stiffness_cutoff_hz"])
        for i, (p, row) in enumerate(zip(points, table), 1):
            row["config"] = f"laws/p{i:03d}.toml"
            write_law_config(store.root / row["config"], p, cfgs[p.key])
        write_points(store.points_path, table)
        plot_pareto(store.plot_path, table,
                    f"{len(points)} laws x {len(opts.participants)} synthetic participants x 2 tasks, "
                    f"{opts.trials} trials per block (seed {opts.seed}); medians of per-participant medians")
        summary.table = table
        return summary
    finally:
        store.close()
