"""The study directory: trials.csv, the state of the run, the traces.

Layout of ``DIR`` (``dyrac experiment --out DIR``)::

    DIR/study.json          what was asked (seed, phases, trials per block, source,
                            protocol and bench configuration); a resumed run must match
    DIR/trials.csv          one row per trial (:data:`TRIAL_COLUMNS`), appended and
                            flushed as trials end
    DIR/blocks.csv          one row per finished block: the run's state; ``halted`` holds
                            the loop's halt reason for a block whose run halted (its
                            trials are not in trials.csv, its participant's later
                            blocks are not run)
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

Crash safety. One run writes a study directory at a time: :meth:`StudyDir.open`
takes an exclusive lock (``flock``) on ``DIR/study.lock`` and a second run
on the same directory is refused (:class:`StudyLocked`). Every row is written
whole by one ``write`` of complete lines and synced before the next file is
touched, in this order: a block's trials, its trace (written to a temporary
file and renamed), then its ``blocks.csv`` row; ``study.json`` and
``participants.csv`` are replaced atomically. A kill at any moment can
therefore leave at most one cut line at the end of ``trials.csv`` or
``blocks.csv``: :meth:`StudyDir.open` cuts it off (never merging it with the
next row) before anything is appended.

The crash tests stop a run between these writes (and in the middle of a
trial row) by wrapping them from outside the package (``tests/store_kill.py``):
the store itself has no test hook.

Disk: a trace file holds 9 float32 columns per cycle (36 kB per second of
bench time before compression, about 16 kB after). Familiarization blocks
have no trials and are not traced; a participant's training, reference and
task-switch blocks (570 s of bench time) take about 9 MB, the simulated
24-participant study about 220 MB.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterable, Iterator, Self

import numpy as np

from dyrac.hal.files import atomic_path
from dyrac.loop.trace import Trace

from .task import TrialRecord

TRIAL_COLUMNS = ("participant", "group", "phase", "block", "condition", "task", "mode", "trial",
                 "target", "counted", "t_start", "t_end", "dead_time", "travel_time", "itae",
                 "settled", "travel_time_bound", "itae_bound", "max_output_velocity",
                 "max_handle_velocity", "gain", "impacted", "impact_time", "note")
BLOCK_COLUMNS = ("participant", "group", "phase", "block", "condition", "trials", "sim_time_s",
                 "wall_time_s", "source", "halted")
TRACE_COLUMNS = ("handle_pos", "handle_vel", "handle_torque_cmd", "joint_pos_set", "tool_pos",
                 "tool_vel", "k", "b", "spring_torque")


class StudyMismatch(ValueError):
    """The directory holds a study run with other settings."""


class StudyLocked(StudyMismatch):
    """Another run is writing the directory."""


class TrialsError(ValueError):
    """A trials table that cannot be analyzed (message: ``FILE:LINE: what``)."""


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _append_lines(path: Path, text: str) -> None:
    """Append whole lines with one write, synced (a kill leaves all or a cut last line)."""
    data = text.encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
    finally:
        os.close(fd)


def _drop_cut_line(path: Path) -> bool:
    """Cut off a last line without its newline (an interrupted write); True if one was."""
    if not path.exists():
        return False
    size = path.stat().st_size
    if size == 0:
        return False
    with path.open("rb+") as f:
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return False
        # find the last newline
        pos = size
        chunk = 4096
        keep = 0
        while pos > 0:
            start = max(0, pos - chunk)
            f.seek(start)
            buf = f.read(pos - start)
            i = buf.rfind(b"\n")
            if i >= 0:
                keep = start + i + 1
                break
            pos = start
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())
    return True


def _csv_text(rows: Iterable[Iterable[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def _write_table(path: Path, columns: tuple[str, ...], rows: Iterable[dict[str, str]]) -> None:
    """A whole CSV table, atomically (temporary file, synced, renamed)."""
    with atomic_path(path) as tmp:
        with tmp.open("x", newline="") as f:
            w = csv.DictWriter(f, columns, extrasaction="ignore", lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
    _fsync_dir(path.parent)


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


class ResultsFolder:
    """What every results folder of a run shares (a study's, a sweep's): one writer at a time
    (an exclusive lock on a file in the folder, refused in one line), a settings file the folder
    is checked against before anything is written (a resumed run must ask for the same), written
    synced and renamed into place, and rows appended in one synced write of whole lines per
    batch (:func:`_append_lines`) with a cut last line removed on opening (:func:`_drop_cut_line`).

    A subclass names its files and its refusals: ``META`` (the settings file), ``LOCK`` (the
    lock file), ``KIND`` (what the refusals call it), ``Mismatch`` and ``Locked`` (their
    exception classes).
    """

    META = "results.json"
    LOCK = "results.lock"
    KIND = "results"
    WRITER = "another run"
    Mismatch: type[ValueError] = StudyMismatch
    Locked: type[ValueError] = StudyLocked

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.meta_path = self.root / self.META
        self.lock_path = self.root / self.LOCK
        self._lock_fd: int | None = None

    def lock(self) -> None:
        """Take the folder's exclusive lock, or refuse in one line."""
        if self._lock_fd is not None:
            return
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise self.Locked(f"{self.root}: {self.WRITER} is writing this {self.KIND} "
                              f"(it holds {self.lock_path.name}); wait for it or use another --out") from None
        self._lock_fd = fd

    def close(self) -> None:
        """Release the lock (also released when the process ends, however it ends)."""
        if self._lock_fd is not None:
            fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _create(self) -> None:
        """The folder exists and is ours (locked; an ``open`` that then fails releases it)."""
        if self.root.exists() and not self.root.is_dir():
            raise self.Mismatch(f"{self.root}: exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self.lock()

    def _old_meta(self) -> dict[str, Any] | None:
        """The settings the folder already holds, None for a new folder."""
        if not self.meta_path.exists():
            return None
        try:
            old = json.loads(self.meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise self.Mismatch(f"{self.meta_path}: unreadable ({exc})") from None
        if not isinstance(old, dict):
            raise self.Mismatch(f"{self.meta_path}: not a {self.KIND}'s settings")
        return old

    def _check_meta(self, old: dict[str, Any], meta: dict[str, Any], skip: tuple[str, ...] = (),
                    defaults: dict[str, Any] | None = None) -> None:
        """Every setting asked for is the one the folder holds (``defaults``: what a folder
        written before a key existed holds implicitly), or one line naming the first that is not."""
        for key, value in meta.items():
            if key in skip:
                continue
            held = old.get(key, (defaults or {}).get(key))
            if held != value:
                what = key if key not in ("protocol", "config") else f"{key} (file contents)"
                raise self.Mismatch(f"{self.root} holds a {self.KIND} with another {what}: "
                                    f"{_short(held)} instead of {_short(value)}; "
                                    "use the same options or another --out")

    def _write_meta(self, meta: dict[str, Any]) -> None:
        """The settings file, synced and renamed into place, and the folder synced."""
        tmp = self.meta_path.with_name(self.meta_path.name + ".tmp")
        with tmp.open("w") as f:
            f.write(json.dumps(meta, indent=1, sort_keys=True))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.meta_path)
        _fsync_dir(self.root)


class StudyDir(ResultsFolder):
    """A study directory, opened for writing (created, or resumed)."""

    META = "study.json"
    LOCK = "study.lock"
    KIND = "study"
    WRITER = "another dyrac experiment"

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.trials_path = self.root / "trials.csv"
        self.blocks_path = self.root / "blocks.csv"
        self.traces = self.root / "traces"
        #: cut last lines dropped by :meth:`open` (file names)
        self.cut_lines: list[str] = []

    # -- the settings ------------------------------------------------------------------
    def open(self, meta: dict[str, Any], keep_partial: bool = False) -> None:
        """Create the directory, or check that it holds the same study.

        :param keep_partial: keep the trials of blocks that did not finish
            (the bench: a person's trials are not thrown away).
        """
        self._create()
        try:
            self._open_study(meta, keep_partial)
        except BaseException:
            self.close()
            raise

    def _open_study(self, meta: dict[str, Any], keep_partial: bool) -> None:
        # temporary files of a run that was killed (ours to remove: we hold the lock)
        for tmp in [*self.root.glob("*.tmp"), *self.root.glob(".*.tmp.*"), *self.traces.glob("P*/*.tmp.npz"),
                    *self.traces.glob("P*/.*.tmp.npz")]:
            tmp.unlink(missing_ok=True)
        old = self._old_meta()
        if old is not None:
            self._check_meta(old, meta, skip=("participants",))
            meta = {**old, "participants": sorted(set(old.get("participants", []))
                                                  | set(meta.get("participants", [])))}
        self._write_meta(meta)
        self._reconcile(keep_partial)

    def _reconcile(self, keep_partial: bool) -> None:
        """Cut lines off; drop trial rows of blocks that did not finish (simulation)."""
        self.cut_lines = [p.name for p in (self.trials_path, self.blocks_path) if _drop_cut_line(p)]
        good: list[dict[str, str]] = []
        blocks_changed = bool(self.cut_lines) or not self.blocks_path.exists()
        if self.blocks_path.exists():
            with self.blocks_path.open(newline="") as f:
                r = csv.DictReader(f)
                if tuple(r.fieldnames or ()) != BLOCK_COLUMNS:
                    blocks_changed = True
                for row in r:
                    try:
                        self._block_key(row)
                        float(row["wall_time_s"])
                        if row.get(None) or not row.get("source"):
                            raise ValueError
                    except (KeyError, TypeError, ValueError):
                        blocks_changed = True
                        continue
                    good.append(row)
        done = {self._block_key(r) for r in good}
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
            _write_table(self.trials_path, TRIAL_COLUMNS, keep)
        if blocks_changed:
            _write_table(self.blocks_path, BLOCK_COLUMNS, good)

    @staticmethod
    def _block_key(row: dict[str, str]) -> tuple[int, str, int]:
        return int(row["participant"]), row["phase"], int(row["block"])

    # -- state -------------------------------------------------------------------------
    def _block_rows(self) -> Iterator[tuple[tuple[int, str, int], dict[str, str]]]:
        """(key, row) of every row of ``blocks.csv`` whose key reads."""
        if not self.blocks_path.exists():
            return
        with self.blocks_path.open(newline="") as f:
            for row in csv.DictReader(f):
                try:
                    key = self._block_key(row)
                except (KeyError, TypeError, ValueError):
                    continue  # a line cut short by an interruption
                yield key, row

    def done_blocks(self) -> set[tuple[int, str, int]]:
        return {key for key, _ in self._block_rows()}

    def halted_blocks(self) -> dict[tuple[int, str, int], str]:
        """The blocks whose run halted, with the reason (a participant has at most one: its
        later blocks are not run)."""
        return {key: row["halted"] for key, row in self._block_rows() if row.get("halted")}

    def blocks_since(self, before: set[tuple[int, str, int]]) -> tuple[int, int, float]:
        """(blocks, trials, bench time in s) of the whole block rows on disk not in ``before``."""
        blocks, trials, sim = 0, 0, 0.0
        for key, row in self._block_rows():
            try:
                n, t = int(row["trials"]), float(row["sim_time_s"])
            except (KeyError, TypeError, ValueError):
                continue  # a line cut short by an interruption
            if key not in before:
                blocks, trials, sim = blocks + 1, trials + n, sim + t
        return blocks, trials, sim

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
        """Trial rows, in one synced write (a kill leaves all of them or a cut last line)."""
        rows = [trial_row(participant, group, rec) for rec in records]
        if not rows:
            return
        _append_lines(self.trials_path, _csv_text([r[c] for c in TRIAL_COLUMNS] for r in rows))

    def block_done(self, participant: int, group: int, phase: str, block: int, condition: str,
                   trials: int, sim_time: float, wall_time: float, source: str,
                   halted: str | None = None) -> None:
        """A block's row; call it only once the block's trials and trace are on disk.

        :param halted: the loop's halt reason for a block whose run halted (none of its
            trials written).
        """
        _append_lines(self.blocks_path, _csv_text([[participant, group, phase, block, condition, trials,
                                                    f"{sim_time:.3f}", f"{wall_time:.3f}", source,
                                                    halted or ""]]))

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
        cols = tuple(next(iter(old.values())).keys())
        _write_table(path, cols, (old[key] for key in sorted(old, key=int)))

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
    with atomic_path(path) as tmp:  # a signal waits until the file is whole (or gone)
        np.savez_compressed(tmp, allow_pickle=False, **data)
    _fsync_dir(path.parent)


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


#: trials.csv columns that must be numbers >= 0 when given (seconds, rad s)
_NONNEGATIVE = ("t_start", "t_end", "dead_time", "travel_time", "itae", "travel_time_bound",
                "itae_bound", "impact_time")
_INTS = ("participant", "group", "block", "trial")
_BOOLS = ("counted", "settled", "impacted")
_TEXT = ("phase", "condition", "task", "mode", "note")
_REQUIRED = ("participant", "group", "phase", "block", "condition", "task", "mode", "trial")


def read_trials(path: str | Path,
                conditions: dict[str, tuple[str, str]] | None = None) -> list[dict[str, Any]]:
    """``trials.csv`` back, checked, with numbers as numbers and empty cells as None.

    Refused with :class:`TrialsError` (``FILE:LINE: what``): a missing or
    repeated column, a row with too many or too few cells, a cell that is not
    of its column's type (integers >= 1, 0/1 flags, finite numbers; times and
    ITAE >= 0; t_end >= t_start), an unknown phase, task, mode or condition
    (``conditions``: name -> (task, mode), default the shipped protocol's; a
    row's task and mode must be its condition's), and the same trial twice.
    A UTF-8 byte-order mark (spreadsheet programs write one) is accepted.
    """
    from dyrac.loop.impedance import MODES

    from .study_protocol import PHASES, TASKS

    if conditions is None:
        conditions = shipped_conditions()
    p = Path(path)
    out = []
    seen: dict[tuple[int, str, int, str, int], int] = {}

    def bad(line: int, what: str) -> TrialsError:
        return TrialsError(f"{p}:{line}: {what}")

    try:
        f = p.open(newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise TrialsError(f"{p}: cannot read: {exc.strerror}") from None
    with f:
        r = csv.reader(f)
        try:
            header = next(r, None)
            if header is None:
                raise bad(1, "empty file (no header)")
            dup = sorted({c for c in header if header.count(c) > 1})
            if dup:
                raise bad(1, f"column {dup[0]!r} appears twice")
            missing = [c for c in _REQUIRED if c not in header]
            if missing:
                raise bad(1, f"not a trials table (no {', '.join(missing)} column)")
            for cells in r:
                line = r.line_num
                if not cells:
                    continue
                if len(cells) != len(header):
                    raise bad(line, f"{len(cells)} cells, the header has {len(header)}")
                d: dict[str, Any] = {}
                for k, v in zip(header, cells):
                    d[k] = _cell(k, v, lambda what: bad(line, what))  # noqa: B023 (called at once)
                for k in ("phase", "task", "mode"):
                    allowed = {"phase": PHASES, "task": TASKS, "mode": MODES}[k]
                    if d[k] not in allowed:
                        raise bad(line, f"{k}: unknown {d[k]!r} (one of {', '.join(allowed)})")
                cond = conditions.get(d["condition"])
                if cond is None:
                    raise bad(line, f"condition: unknown {d['condition']!r} "
                                    f"(one of {', '.join(conditions)})")
                if (d["task"], d["mode"]) != tuple(cond):
                    raise bad(line, f"condition {d['condition']} is {cond[0]} with {cond[1]}, "
                                    f"not {d['task']} with {d['mode']}")
                t0, t1 = d.get("t_start"), d.get("t_end")
                if t0 is not None and t1 is not None and t1 < t0:
                    raise bad(line, f"t_end: {t1:g} is before t_start {t0:g}")
                key = (d["participant"], d["phase"], d["block"], d["condition"], d["trial"])
                if key in seen:
                    raise bad(line, f"participant {key[0]} {key[1]} block {key[2]} {key[3]} trial "
                                    f"{key[4]} is already on line {seen[key]}")
                seen[key] = line
                out.append(d)
        except csv.Error as exc:
            raise bad(r.line_num, f"not CSV: {exc}") from None
        except UnicodeDecodeError:
            raise TrialsError(f"{p}: not UTF-8 text") from None
    return out


def _cell(k: str, v: str, bad: Any) -> Any:
    if k in _TEXT:
        if k != "note" and v == "":
            raise bad(f"{k}: empty")
        return v
    if v == "":
        if k in _REQUIRED:
            raise bad(f"{k}: empty")
        return None
    if k in _INTS:
        try:
            n = int(v)
        except ValueError:
            raise bad(f"{k}: {v!r} is not an integer") from None
        if n < 1:
            raise bad(f"{k}: must be >= 1, got {n}")
        return n
    if k in _BOOLS:
        if v not in ("0", "1"):
            raise bad(f"{k}: {v!r} is not 0 or 1")
        return v == "1"
    try:
        x = float(v)
    except ValueError:
        raise bad(f"{k}: {v!r} is not a number") from None
    if not math.isfinite(x):
        raise bad(f"{k}: must be finite (leave the cell empty for no value), got {v!r}")
    if k in _NONNEGATIVE and x < 0:
        raise bad(f"{k}: must be >= 0, got {x:g}")
    return x


def shipped_conditions() -> dict[str, tuple[str, str]]:
    """The shipped protocol's conditions: name -> (task, mode)."""
    from .study_protocol import load_study_protocol

    raw = load_study_protocol(None).raw["conditions"]
    return {k: (v[0], v[1]) for k, v in raw.items()}


def study_conditions(folder: str | Path) -> dict[str, tuple[str, str]] | None:
    """The conditions of the study in ``folder`` (its study.json), or None."""
    meta = Path(folder) / "study.json"
    try:
        raw = json.loads(meta.read_text())["protocol"]["conditions"]
        return {k: (v[0], v[1]) for k, v in raw.items()}
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None


__all__ = ["BLOCK_COLUMNS", "StudyDir", "StudyLocked", "StudyMismatch", "TrialsError", "TRACE_COLUMNS", "TRIAL_COLUMNS",
           "load_trace", "read_trials", "save_trace", "shipped_conditions", "study_conditions", "trial_row", "trial_trace"]
