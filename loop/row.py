"""The per-cycle record: one :class:`CycleRow` per cycle, its fields the trace's columns."""

from __future__ import annotations

from typing import NamedTuple


class CycleRow(NamedTuple):
    """One cycle's record; its fields are the trace's columns, in this order."""

    t: float  #: s
    cycle: int
    handle_pos: float  #: rad
    handle_vel: float  #: rad/s
    handle_torque_cmd: float  #: N m
    handle_torque: float  #: N m
    joint_pos_set: float  #: rad
    joint_pos: float  #: rad
    tool_pos: float  #: rad
    tool_vel: float  #: rad/s
    k_set: float  #: N m/rad
    k: float  #: N m/rad
    b_set: float  #: N m s/rad
    b: float  #: N m s/rad
    spring_torque: float  #: N m
    handle_speed_f: float  #: rad/s
    missing: int


COLUMNS: tuple[str, ...] = CycleRow._fields  #: the trace's columns (also the CSV header), in order
