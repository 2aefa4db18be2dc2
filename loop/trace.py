"""The per-cycle trace: what the loop saw on the bus and what it commanded.

One row per cycle, SI units. Rows go into preallocated numpy chunks (a
write is one row assignment; nothing grows per cycle), so a long run costs
8 bytes per column per cycle and no Python objects.

Columns (also the CSV header, in this order):

==================  =========  =====================================================
t                   s          bench time of the cycle's SYNC (cycle * period)
cycle               -          cycle number
handle_pos          rad        handle position (HANDLE_STATE.Pos)
handle_vel          rad/s      handle velocity (HANDLE_STATE.Vel)
handle_torque_cmd   N m        handle torque commanded (HANDLE_CMD.TorqueCmd)
handle_torque       N m        handle torque applied by the device (HANDLE_STATE.Torque)
joint_pos_set       rad        joint motor set point (JOINT_CMD.PosSet)
joint_pos           rad        joint motor actual position (JOINT_STATE.MotorPos)
tool_pos            rad        end-effector position (JOINT_STATE.ToolPos)
tool_vel            rad/s      end-effector velocity (JOINT_STATE.ToolVel)
k_set               N m/rad    stiffness set point (STIFF_CMD.KSet)
k                   N m/rad    actual stiffness (STIFF_STATE.K)
b_set               N m s/rad  damping set point (STIFF_CMD.BSet)
b                   N m s/rad  actual damping (STIFF_STATE.B)
spring_torque       N m        elastic element torque (JOINT_STATE.SpringTorque)
handle_speed_f      rad/s      filtered handle speed the impedance law used
missing             -          cyclic inputs that did not arrive this cycle
==================  =========  =====================================================

Beside a CSV trace, ``NAME.schema.json`` (:func:`schema_path`) holds the same table
as a Frictionless Table Schema: each column's type, unit and meaning
(:func:`table_schema`), so a reader of the file needs nothing else.

Values are as decoded from the frames, i.e. quantised at the DBC's scale;
commands are the values handed to the encoder (before its saturation at the
DBC range).
"""

from __future__ import annotations

import itertools
import os
from typing import Any
from pathlib import Path

import numpy as np

from dyrac.hal import files

from .listener import LoopListener
from .row import COLUMNS, CycleRow

__all__ = ["CHUNK", "COLUMNS", "COLUMN_INFO", "CycleRow", "INTEGER_COLUMNS", "Trace", "TraceSummary",
           "TraceWriter", "columns_of", "read_csv", "schema_path", "table_schema", "write_schema"]


INTEGER_COLUMNS = ("cycle", "missing")  #: written as integers in CSV

#: each column's unit and meaning (the table above, as data: the CSV's schema file holds it)
COLUMN_INFO: dict[str, tuple[str, str]] = {
    "t": ("s", "bench time of the cycle's SYNC (cycle * period)"),
    "cycle": ("1", "cycle number"),
    "handle_pos": ("rad", "handle position (HANDLE_STATE.Pos)"),
    "handle_vel": ("rad/s", "handle velocity (HANDLE_STATE.Vel)"),
    "handle_torque_cmd": ("N m", "handle torque commanded (HANDLE_CMD.TorqueCmd)"),
    "handle_torque": ("N m", "handle torque applied by the device (HANDLE_STATE.Torque)"),
    "joint_pos_set": ("rad", "joint motor set point (JOINT_CMD.PosSet)"),
    "joint_pos": ("rad", "joint motor actual position (JOINT_STATE.MotorPos)"),
    "tool_pos": ("rad", "end-effector position (JOINT_STATE.ToolPos)"),
    "tool_vel": ("rad/s", "end-effector velocity (JOINT_STATE.ToolVel)"),
    "k_set": ("N m/rad", "stiffness set point (STIFF_CMD.KSet)"),
    "k": ("N m/rad", "actual stiffness (STIFF_STATE.K)"),
    "b_set": ("N m s/rad", "damping set point (STIFF_CMD.BSet)"),
    "b": ("N m s/rad", "actual damping (STIFF_STATE.B)"),
    "spring_torque": ("N m", "elastic element torque (JOINT_STATE.SpringTorque)"),
    "handle_speed_f": ("rad/s", "filtered handle speed the impedance law used"),
    "missing": ("1", "cyclic inputs that did not arrive this cycle"),
}
assert tuple(COLUMN_INFO) == COLUMNS

#: the ``$schema`` of :func:`table_schema`: a Frictionless Table Schema
TABLE_SCHEMA_URL = "https://specs.frictionlessdata.io/schemas/table-schema.json"


def table_schema() -> dict[str, Any]:
    """The trace CSV's columns as a Frictionless Table Schema, each field with its ``unit``.

    ``unit`` is the SI unit as the README writes it (``N m s/rad``; ``1`` for counts).
    """
    return {"$schema": TABLE_SCHEMA_URL, "title": "dyrac-bench trace", "primaryKey": "cycle",
            "fields": [{"name": c, "type": "integer" if c in INTEGER_COLUMNS else "number",
                        "unit": COLUMN_INFO[c][0], "description": COLUMN_INFO[c][1],
                        "constraints": {"required": True}} for c in COLUMNS]}


def schema_path(csv_path: str | Path) -> Path:
    """Where a trace's schema lives: beside it, ``run.csv`` -> ``run.schema.json``."""
    p = Path(csv_path)
    stem = p.stem if p.suffix.lower() == ".csv" else p.name
    return p.with_name(f"{stem}.schema.json")


def write_schema(csv_path: str | Path) -> Path:
    """Write the schema beside the trace ``csv_path``, whole (a temporary file, then a rename)."""
    import json

    dest = schema_path(csv_path)
    files.write_atomic(dest, (json.dumps(table_schema(), indent=2) + "\n").encode())
    return dest
_INDEX = {c: i for i, c in enumerate(COLUMNS)}
CHUNK = 1 << 14


class Trace(LoopListener):
    """Every row of a run in memory, as float64 (for runs of bounded length: a block, a sweep).

    Give it to the loop as a listener; a long run that only needs a file
    streams its rows with :class:`TraceWriter` instead.
    """

    def __init__(self, columns: tuple[str, ...] = COLUMNS) -> None:
        self.columns = columns
        self._chunks: list[np.ndarray] = []
        self._cur = np.empty((0, len(columns)))
        self._i = 0
        self.rows = 0

    @classmethod
    def from_array(cls, rows: np.ndarray, columns: tuple[str, ...] = COLUMNS) -> "Trace":
        """A trace holding ``rows`` (rows, columns), as if they had been appended one by one."""
        if rows.ndim != 2 or rows.shape[1] != len(columns):
            raise ValueError(f"need a (rows, {len(columns)}) array, got shape {rows.shape}")
        t = cls(columns)
        if len(rows):
            t._chunks = [np.array(rows, dtype=float)]
            t._cur = t._chunks[0]
            t._i = t.rows = len(rows)
        return t

    def append(self, row: tuple[float, ...]) -> None:
        if self._i == len(self._cur):
            self._cur = np.empty((CHUNK, len(self.columns)))
            self._chunks.append(self._cur)
            self._i = 0
        self._cur[self._i] = row
        self._i += 1
        self.rows += 1

    on_cycle = append

    def array(self) -> np.ndarray:
        """All rows as one (rows, columns) array."""
        if not self._chunks:
            return np.empty((0, len(self.columns)))
        full = self._chunks[:-1] + [self._chunks[-1][: self._i]]
        return np.concatenate(full)

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, _INDEX[name]]

    def as_dict(self) -> dict[str, np.ndarray]:
        a = self.array()
        return {c: a[:, i] for i, c in enumerate(self.columns)}

    def to_csv(self, path: str | Path) -> None:
        a = self.array()
        fmt = ["%.10g"] * len(self.columns)
        for i, c in enumerate(self.columns):
            if c in INTEGER_COLUMNS:
                fmt[i] = "%d"
        np.savetxt(path, a, delimiter=",", header=",".join(self.columns), comments="", fmt=fmt)
        if self.columns == COLUMNS:
            write_schema(path)


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trace CSV back into columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name]) for name in data.dtype.names or ()}


def columns_of(rows: list[CycleRow]) -> CycleRow:
    """Rows as columns: a :class:`CycleRow` whose fields are float64 arrays (one per column)."""
    n = len(rows)
    # fromiter over the flattened values: several times faster than np.array(rows)
    flat = np.fromiter(itertools.chain.from_iterable(rows), float, count=n * len(COLUMNS))
    return CycleRow._make(flat.reshape(n, len(COLUMNS)).T)


def _row_format(columns: tuple[str, ...]) -> str:
    return ",".join("%d" if c in INTEGER_COLUMNS else "%.10g" for c in columns) + "\n"


class TraceWriter(LoopListener):
    """Streams the rows to a CSV file as the run goes, in whole rows; memory stays bounded.

    The file (header first, same format as :meth:`Trace.to_csv`) is opened
    when the writer is made, so a bad path fails before the run starts. Rows
    wait in a list of at most ``batch`` and go out as one ``write`` of whole
    lines on an unbuffered file: whatever stops the process, the file holds
    whole rows only (the last batch is written by :meth:`close`).

    Formatting a batch is one ``%`` operation over all its values (no
    per-row Python work). In lockstep it runs in the loop's thread every
    ``batch`` cycles; on the real-time clock (``background=True``) a thread
    does it, a slice of rows at a time, so no cycle waits for a whole batch.

    :param path: the CSV file (created or truncated).
    :param batch: rows per write.
    """

    SLICE = 128  #: rows formatted between two chances for the loop to take the interpreter lock

    def __init__(self, path: str | Path, batch: int = 1024, background: bool = False) -> None:
        import threading

        self.path = Path(path)
        self.batch = batch
        self.rows = 0  #: rows written (whole, in the file)
        self._fmt = _row_format(COLUMNS)
        # one writer per trace: the lock is taken before anything is truncated, so a second run
        # naming the same file is refused (files.OutputError) instead of interleaving its rows
        self._fd = files.lock(self.path, "--trace")
        self._pending: list[CycleRow] = []
        self.error: OSError | None = None
        try:
            os.ftruncate(self._fd, 0)
            self._size = files.write_whole(self._fd, (",".join(COLUMNS) + "\n").encode(), 0)
            self.schema = write_schema(self.path)  #: the units and meanings of the columns, beside it
        except BaseException:
            os.close(self._fd)
            raise
        self._closed = False
        self._wake = threading.Event()  # the background writer waits on it
        self._lock = threading.Lock()
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._run, name="dyrac-trace", daemon=True)
            self._thread.start()

    def on_cycle(self, row: CycleRow) -> None:
        pending = self._pending
        pending.append(row)
        if len(pending) >= self.batch:
            if self._thread is not None:
                self._wake.set()
            else:
                self._flush()

    def _flush(self) -> None:
        """Write every row waiting now (rows the loop appends meanwhile wait for the next)."""
        import time

        with self._lock:
            pending = self._pending
            n = len(pending)
            if not n:
                return
            taken = pending[:n]
            del pending[:n]
            fmt = self._fmt
            step = self.SLICE if self._thread is not None else n
            parts = []
            for i in range(0, n, step):
                chunk = taken[i:i + step]
                # one format call over the chunk's values, whole lines only
                parts.append((fmt * len(chunk)) % tuple(itertools.chain.from_iterable(chunk)))
                if self._thread is not None:
                    time.sleep(0)  # let the loop's thread have the interpreter lock
            if self.error is None:
                try:
                    self._size = files.write_whole(self._fd, "".join(parts).encode(), self._size)
                except files.WriteError as exc:  # a full disk: whole rows kept, the run told
                    self.error = exc
                else:
                    self.rows += n

    def _run(self) -> None:
        while not self._closed:
            self._wake.wait(0.5)
            self._wake.clear()
            self._flush()

    def close(self) -> None:
        """Write what is left and close the file (idempotent). Raises the first write error."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._wake.set()
            self._thread.join()
        self._flush()
        os.close(self._fd)
        if self.error is not None:
            raise files.WriteError(self.error.errno, f"{self.path}: writing the trace failed "
                                   f"({self.error.strerror}); it holds its first {self.rows} rows, "
                                   "whole")

    def failed(self) -> str | None:
        """Why writing stopped (a full disk...), or None: the loop's stop check asks every cycle."""
        if self.error is None:
            return None
        return f"writing the trace failed ({self.error.strerror})"

    def __enter__(self) -> "TraceWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TraceSummary(LoopListener):
    """The end values and the peaks of a run, in bounded memory (what the run summary prints).

    Rows wait in a list of at most ``batch`` and are reduced with numpy per batch.
    """

    def __init__(self, batch: int = 1024) -> None:
        self.batch = batch
        self.rows = 0
        self.last: CycleRow | None = None
        self.peaks = {"tracking_error_rad": 0.0, "handle_torque_cmd_nm": 0.0,
                      "tool_vel_rad_s": 0.0, "handle_vel_rad_s": 0.0}
        self._pending: list[CycleRow] = []

    def on_cycle(self, row: CycleRow) -> None:
        pending = self._pending
        pending.append(row)
        if len(pending) >= self.batch:
            self._reduce()

    def _reduce(self) -> None:
        pending = self._pending
        if not pending:
            return
        cols = columns_of(pending)
        self.rows += len(pending)
        self.last = pending[-1]
        pending.clear()
        p = self.peaks
        for key, values in (("tracking_error_rad", cols.handle_pos - cols.tool_pos),
                            ("handle_torque_cmd_nm", cols.handle_torque_cmd),
                            ("tool_vel_rad_s", cols.tool_vel), ("handle_vel_rad_s", cols.handle_vel)):
            p[key] = max(p[key], float(np.max(np.abs(values))))

    def on_end(self, result: object) -> None:
        self._reduce()

    def summary(self) -> dict[str, dict[str, float]]:
        """``final`` and ``peaks`` of the run summary (empty before the first row)."""
        self._reduce()
        if self.last is None:
            return {}
        r = self.last
        return {"final": {"handle_pos": float(r.handle_pos), "tool_pos": float(r.tool_pos),
                          "k": float(r.k), "b": float(r.b)},
                "peaks": dict(self.peaks)}
