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

Values are as decoded from the frames, i.e. quantised at the DBC's scale;
commands are the values handed to the encoder (before its saturation at the
DBC range).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLUMNS = ("t", "cycle", "handle_pos", "handle_vel", "handle_torque_cmd", "handle_torque",
           "joint_pos_set", "joint_pos", "tool_pos", "tool_vel", "k_set", "k", "b_set", "b",
           "spring_torque", "handle_speed_f", "missing")
CHUNK = 1 << 14


class Trace:
    """Append-only table of float64 rows with :data:`COLUMNS`."""

    def __init__(self, columns: tuple[str, ...] = COLUMNS) -> None:
        self.columns = columns
        self._chunks: list[np.ndarray] = []
        self._cur = np.empty((0, len(columns)))
        self._i = 0
        self.rows = 0

    def append(self, row: tuple[float, ...]) -> None:
        if self._i == len(self._cur):
            self._cur = np.empty((CHUNK, len(self.columns)))
            self._chunks.append(self._cur)
            self._i = 0
        self._cur[self._i] = row
        self._i += 1
        self.rows += 1

    def array(self) -> np.ndarray:
        """All rows as one (rows, columns) array."""
        if not self._chunks:
            return np.empty((0, len(self.columns)))
        full = self._chunks[:-1] + [self._chunks[-1][: self._i]]
        return np.concatenate(full)

    def rows_since(self, start: int) -> np.ndarray:
        """Rows ``start`` to ``rows - 1`` as a new (n, columns) array.

        Safe from another thread while the loop appends (the telemetry
        consumer reads this way): only rows already written are copied,
        since ``rows`` is counted after the row is in place.
        """
        end = self.rows
        if start >= end:
            return np.empty((0, len(self.columns)))
        chunks = self._chunks
        parts = []
        i = start
        while i < end:
            c, off = divmod(i, CHUNK)
            n = min(end - i, CHUNK - off)
            parts.append(chunks[c][off:off + n])
            i += n
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]

    def as_dict(self) -> dict[str, np.ndarray]:
        a = self.array()
        return {c: a[:, i] for i, c in enumerate(self.columns)}

    def to_csv(self, path: str | Path) -> None:
        a = self.array()
        fmt = ["%.10g"] * len(self.columns)
        for i, c in enumerate(self.columns):
            if c in ("cycle", "missing"):
                fmt[i] = "%d"
        np.savetxt(path, a, delimiter=",", header=",".join(self.columns), comments="", fmt=fmt)


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trace CSV back into columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.asarray(data[name]) for name in data.dtype.names}
