"""What a DBC must mean before the bench uses it, beyond parsing: checked at load.

A DBC that parses can still describe a bench that cannot work or is unsafe:
two messages on one id (one is taken for the other), two messages with one
E2E data id (a frame of one passes the other's check), a stiffness signal in
``rad`` or with a scale too coarse to carry a set point, a bit rate of 1, a
bus loaded beyond its budget, a set point sent less often than the loop
runs, a version the identity frame cannot carry. Each is refused by
:func:`check_semantics` in one line (:class:`~dyrac.dbc.codec.DbcError`)
naming the message, the signal and the figure.
"""

from __future__ import annotations

import math
import re
from typing import Any

from .codec import DbcError

#: (message, signal) -> the unit the code computes in (DBC spelling)
UNITS: dict[tuple[str, str], str] = {
    ("ENV_CFG", "WallPos"): "rad",
    ("JOINT_CMD", "PosSet"): "rad",
    ("STIFF_CMD", "KSet"): "N.m/rad",
    ("STIFF_CMD", "BSet"): "N.m.s/rad",
    ("HANDLE_CMD", "TorqueCmd"): "N.m",
    ("JOINT_STATE", "MotorPos"): "rad",
    ("JOINT_STATE", "ToolPos"): "rad",
    ("JOINT_STATE", "ToolVel"): "rad/s",
    ("JOINT_STATE", "SpringTorque"): "N.m",
    ("STIFF_STATE", "K"): "N.m/rad",
    ("STIFF_STATE", "B"): "N.m.s/rad",
    ("HANDLE_STATE", "Pos"): "rad",
    ("HANDLE_STATE", "Vel"): "rad/s",
    ("HANDLE_STATE", "Torque"): "N.m",
}
#: a physical signal carries at least this many steps across its range (a coarser scale cannot
#: carry the set points and measurements the loop works with: 1/1000 of a joint's range is
#: 6.4 mrad, of the stiffness range 0.15 N m/rad)
MIN_STEPS = 1000
#: enumerations and counters: integers, scale 1 and offset 0 (the code compares raw values)
INTEGER_SIGNALS = {("SYNC", "Cycle"), ("NODE_CTRL", "Target"), ("NODE_CTRL", "Command"),
                   ("ENV_CFG", "WallEnable")} | {(m, s) for m in ("MASTER_STATUS", "ACTUATOR_STATUS",
                                                                  "HANDLE_STATUS")
                                                 for s in ("State", "Faults")} | {
    (m, s) for m in ("ACTUATOR_IDENTITY", "HANDLE_IDENTITY")
    for s in ("ProtocolMajor", "ProtocolMinor", "DbcHash", "FirmwareVersion")}
#: nominal (arbitration) bit rates a CAN controller runs (ISO 11898-1: at most 1 Mbit/s)
NOMINAL_BITRATE = (10_000, 1_000_000)
#: CAN FD data-phase bit rates (at least the nominal rate; transceivers end near 8 Mbit/s,
#: the DBC attribute's own bound is 16 Mbit/s)
DATA_BITRATE_MAX = 16_000_000
#: the worst-case bus load a DBC may plan for: the same figure as ``dyrac busload``'s default
#: limit (room for error frames, retransmissions and a second look at the bus)
LOAD_BUDGET = 0.5
#: the messages the loop exchanges every cycle: their cycle time is the SYNC's
PER_CYCLE = ("JOINT_CMD", "STIFF_CMD", "HANDLE_CMD", "JOINT_STATE", "STIFF_STATE", "HANDLE_STATE")
#: heartbeats: at least one per this many SYNC cycles (a node's loss is seen within it)
STATUS = ("MASTER_STATUS", "ACTUATOR_STATUS", "HANDLE_STATUS")
STATUS_MAX_CYCLES = 100


def _version(text: str | None) -> tuple[int, int] | None:
    m = re.search(r"(\d+)\.(\d+)", text or "")
    if m is None or len(m.group(1)) > 6 or len(m.group(2)) > 6:
        return None
    return int(m.group(1)), int(m.group(2))


def check_semantics(protocol: Any, budget: bool = True) -> None:
    """Refuse (:class:`DbcError`) a DBC whose meaning the bench cannot run on.

    :param budget: also hold the worst-case bus load to :data:`LOAD_BUDGET`
        (``dyrac busload`` reports a load over it instead of refusing it).
    """
    name = protocol.path.name
    db = protocol.database
    seen: dict[int, str] = {}
    for m in db.messages:
        other = seen.get(m.frame_id)
        if other is not None:
            raise DbcError(f"{name}: messages {other} and {m.name} share the frame id 0x{m.frame_id:03X}")
        seen[m.frame_id] = m.name
    ids: dict[int, str] = {}
    for c in protocol.messages:
        other = ids.get(c.data_id)
        if other is not None:
            raise DbcError(f"{name}: messages {other} and {c.name} share the E2E data id {c.data_id} "
                           "(a frame of one would pass the other's check)")
        ids[c.data_id] = c.name
    by_name = {m.name: m for m in db.messages}
    for (msg, sig), unit in UNITS.items():
        s = by_name[msg].get_signal_by_name(sig)
        if (s.unit or "") != unit:
            raise DbcError(f"{name}: {msg}.{sig} must be in {unit!r} (the unit the code computes in), "
                           f"not {s.unit or 'no unit'!r}")
        if not (s.scale and math.isfinite(s.scale) and s.scale > 0):
            raise DbcError(f"{name}: {msg}.{sig} needs a positive scale, got {s.scale!r}")
        lo, hi = s.minimum, s.maximum
        if lo is None or hi is None or not hi > lo:
            raise DbcError(f"{name}: {msg}.{sig} needs a range [min|max] with max > min")
        steps = (hi - lo) / s.scale
        if steps < MIN_STEPS:
            raise DbcError(f"{name}: {msg}.{sig}: a scale of {s.scale:g} {unit} gives {steps:.0f} steps "
                           f"over [{lo:g}, {hi:g}]; the bench needs at least {MIN_STEPS}")
    for msg, sig in sorted(INTEGER_SIGNALS):
        s = by_name[msg].get_signal_by_name(sig)
        if s.scale != 1 or s.offset != 0:
            raise DbcError(f"{name}: {msg}.{sig} is an integer the code compares raw: scale 1, "
                           f"offset 0 (got {s.scale:g}, {s.offset:g})")
    t = protocol.timing
    if not NOMINAL_BITRATE[0] <= t.bitrate <= NOMINAL_BITRATE[1]:
        raise DbcError(f"{name}: Baudrate {t.bitrate} bit/s is not a CAN bit rate "
                       f"({NOMINAL_BITRATE[0]:,} to {NOMINAL_BITRATE[1]:,} bit/s)")
    if t.fd and not t.bitrate <= t.data_bitrate <= DATA_BITRATE_MAX:
        raise DbcError(f"{name}: BaudrateCANFD {t.data_bitrate} bit/s must be from the nominal "
                       f"{t.bitrate:,} to {DATA_BITRATE_MAX:,} bit/s")
    sync = protocol.SYNC.cycle_time_s
    if not sync:
        raise DbcError(f"{name}: SYNC needs a GenMsgCycleTime (the loop's period)")
    for msg in PER_CYCLE:
        c = getattr(protocol, msg)
        if c.cycle_time_s != sync:
            got = "none" if not c.cycle_time_s else f"{c.cycle_time_s * 1e3:g} ms"
            raise DbcError(f"{name}: {msg} is exchanged every cycle: its GenMsgCycleTime must be "
                           f"SYNC's {sync * 1e3:g} ms, not {got} (the nodes' watchdogs count cycles)")
    for msg in STATUS:
        c = getattr(protocol, msg)
        if not c.cycle_time_s or c.cycle_time_s > STATUS_MAX_CYCLES * sync:
            got = "none" if not c.cycle_time_s else f"{c.cycle_time_s * 1e3:g} ms"
            raise DbcError(f"{name}: {msg} is a heartbeat: its GenMsgCycleTime must be at most "
                           f"{STATUS_MAX_CYCLES} cycles ({STATUS_MAX_CYCLES * sync * 1e3:g} ms), not {got}")
    version = _version(db.version)
    if version is None:
        shown = (db.version or "")[:40]
        raise DbcError(f"{name}: VERSION {shown!r} has no MAJOR.MINOR of at most 6 digits each (the "
                       "identity frame carries them)")
    for msg in ("ACTUATOR_IDENTITY", "HANDLE_IDENTITY"):
        for part, value in zip(("ProtocolMajor", "ProtocolMinor"), version):
            s = by_name[msg].get_signal_by_name(part)
            top = (1 << (s.length - (1 if s.is_signed else 0))) - 1
            if s.maximum is not None:
                top = min(top, int(s.maximum))
            if value > top:
                raise DbcError(f"{name}: VERSION {version[0]}.{version[1]}: {msg}.{part} carries at most "
                               f"{top}, not {value}")
    if budget:
        from .busload import bus_load

        load = bus_load(protocol)
        if load.total > LOAD_BUDGET:
            raise DbcError(f"{name}: worst-case bus load {load.total * 100:.1f}% exceeds the budget of "
                           f"{LOAD_BUDGET * 100:g}% (dyrac busload --dbc {protocol.path} shows each message)")
        if load.unbounded:
            raise DbcError(f"{name}: {', '.join(load.unbounded)} without a cycle or delay time: "
                           "the bus load has no bound")


__all__ = ["LOAD_BUDGET", "MIN_STEPS", "UNITS", "check_semantics"]
