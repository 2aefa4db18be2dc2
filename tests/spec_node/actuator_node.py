#!/usr/bin/env python3
"""A Dyrac actuator node written from the protocol's pages alone.

It implements the ACTUATOR of ``dbc/dyrac.dbc`` as the specification states it
(docs/protocol/requirements.md, the frame reference, the safety envelope), using
python-can for the bus and cantools for the frames, and nothing of the package's
own code: it is the test that a node written from the page passes the conformance
suite, and that a node that deviates from a MUST fails a named check.

    python tests/spec_node/actuator_node.py --interface unixcan --channel bench \
        --relaxed-timing --sync-timeout 5

``--defect NAME`` (repeatable) switches on a deliberate defect, each breaking one
requirement the way a firmware bug would; ``--list-defects`` prints them.

The physics is the model of docs/model.md in a simple form (semi-implicit Euler on
50 us sub-steps): the joint motor a 2nd-order Butterworth at 20 Hz from its set
point; the stiffness motor and the damper positions 2nd-order Butterworths at
10 Hz between end stops, mapped to k = (sqrt(10) + (sqrt(100) - sqrt(10)) s)^2
and b = 0.8 d; the end effector an inertia of 0.0125 kg m^2 on the elastic
element, against the one-sided wall of ENV_CFG.
"""

from __future__ import annotations

import argparse
import collections
import math
import signal
import sys
import time
import tomllib
import zlib
from pathlib import Path

import can
import cantools

HERE = Path(__file__).resolve().parent
DBC_PATH = HERE.parents[1] / "dbc" / "dyrac.dbc"
ENVELOPE_PATH = HERE.parents[1] / "dbc" / "dyrac.envelope.toml"

# Node states (value table NodeState) and requests (NODE_CTRL).
BOOT, DISABLED, READY, ENABLED, FAULT = 0, 1, 2, 3, 4
NONE, CONFIGURE, ENABLE, DISABLE, FAULT_RESET, IDENTIFY = 0, 1, 2, 3, 4, 5
TARGET_ALL, TARGET_ACTUATOR, TARGET_HANDLE = 0, 2, 3

# Fault bits (the DBC's comment, NODE-ST-5).
SETPOINT_TIMEOUT = 1 << 0
E2E_ERROR = 1 << 1
SYNC_LOST = 1 << 2
SETPOINT_LIMIT = 1 << 3

FIRMWARE_VERSION = 7

DEFECTS = {
    "safe-damping-kept": "ACT-SAFE-3: the safe state keeps the last commanded damping",
    "watchdog-stiff-only": "ACT-WD-1: the watchdog is fed by STIFF_CMD alone",
    "freshness-counter-only": "NODE-FRESH-1: set points are judged by their counter alone (SyncCycle unchecked)",
    "status-cycle-12": "NODE-ST-1: the heartbeat goes out every 12 SYNCs instead of 10",
    "env-cfg-enabled-only": "ACT-ENV-1: ENV_CFG is taken only while ENABLED",
    "resync-immediate": "NODE-E2E-5: a counter jump re-bases the sequence at once (the 2nd frame is applied)",
    "delta2-refused": "NODE-E2E-4: a counter step of 2 (one frame lost) is refused as WRONG_SEQUENCE",
    "sync-unchecked": "NODE-E2E-4: SYNC is taken without its CRC or counter checked",
    "ctrl-replay-obeyed": "NODE-E2E-4: NODE_CTRL's counter is not checked (a repeated request is obeyed)",
    "identify-other-target": "NODE-LC-2: an IDENTIFY addressed to the handle is answered",
    "fault-bits-kept": "NODE-LC-4: FAULT_RESET leaves the fault bits set",
    "stale-no-anomaly": "NODE-E2E-6: STALE frames never count as anomalies",
    "stale-ahead-harmless": "NODE-E2E-6: a set point of a cycle not yet begun is taken for late, no anomaly",
    "range-clamped": "NODE-SP-2: out-of-range set points are clamped and applied, no FAULT",
    "hold-last-setpoint": "ACT-SAFE-1: the safe state holds the last joint set point, not MotorPos",
    "ready-setpoint-kept": "NODE-SP-1: set points received in READY are applied from the ENABLE on",
    "fault-bits-swapped": "NODE-ST-5: the watchdog reports E2E_ERROR and the anomaly window SETPOINT_TIMEOUT",
    "identity-dbc-only": "NODE-ID-1: the identity hash is taken over the DBC's lines alone (no ENV lines)",
    "counter-shared": "NODE-E2E-1: one transmit counter shared by every message the node sends",
    "wall-pulls": "ACT-ENV-2: the wall also pulls the tool (two-sided spring)",
    "sequences-kept": "NODE-E2E-9: the counter sequences are kept when SYNC stops (a new master's "
                      "first two SYNCs are refused)",
}

# --------------------------------------------------------------------------- E2E


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR."""
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def e2e_crc(data: bytes, data_id: int) -> int:
    """The Profile 5 CRC of a frame: over bytes 2..end, then the data id low byte first."""
    return crc16(bytes(data[2:]) + bytes((data_id & 0xFF, data_id >> 8)))


OK, OK_SOME_LOST, REPEATED, WRONG_SEQUENCE, ERROR, STALE = (
    "OK", "OK_SOME_LOST", "REPEATED", "WRONG_SEQUENCE", "ERROR", "STALE")
APPLIED = (OK, OK_SOME_LOST)


class Receiver:
    """E2E Profile 5 receive state of one message (NODE-E2E-2..6, NODE-FRESH-1)."""

    def __init__(self, name: str, length: int, data_id: int, sync_bound: bool,
                 stale_limit: int, defects: set[str]) -> None:
        self.name = name
        self.length = length
        self.data_id = data_id
        self.sync_bound = sync_bound
        self.stale_limit = stale_limit
        self.defects = defects
        self.last: int | None = None      # counter of the last accepted frame
        self.run_last: int | None = None  # candidate run of a new sequence
        self.run_len = 0
        self.window: collections.deque[bool] = collections.deque(maxlen=8)
        self.counts: collections.Counter[str] = collections.Counter()

    def reset_window(self) -> None:
        self.window.clear()

    def forget(self) -> None:
        """NODE-E2E-9: forget the sequence, as a boot does (the next frame starts a new one)."""
        self.last = None
        self.run_last = None
        self.run_len = 0
        self.window.clear()

    @property
    def tripped(self) -> bool:
        return sum(self.window) >= 3

    def check(self, data: bytes, expected_cycle: int | None,
              check_crc: bool = True, check_counter: bool = True) -> str:
        status = self._check(data, expected_cycle, check_crc, check_counter)
        self.counts[status] += 1
        return status

    def _check(self, data: bytes, expected_cycle: int | None,
               check_crc: bool, check_counter: bool) -> str:
        if len(data) != self.length:
            self.window.append(True)
            return ERROR
        if check_crc and (data[0] | data[1] << 8) != e2e_crc(data, self.data_id):
            self.window.append(True)
            return ERROR
        if self.sync_bound and "freshness-counter-only" not in self.defects:
            sync_cycle = data[3] | data[4] << 8
            if expected_cycle is None:
                self.window.append(False)
                return STALE
            late = (expected_cycle - sync_cycle) & 0xFFFF
            if late != 0:
                if "stale-ahead-harmless" in self.defects:  # the first reading: distance either way
                    far = min(late, 0x10000 - late) > self.stale_limit
                else:  # NODE-E2E-6: only a frame 1..limit cycles behind is merely late
                    far = late > self.stale_limit
                far = far and "stale-no-anomaly" not in self.defects
                self.window.append(far)
                return STALE
        counter = data[2]
        if self.last is None or not check_counter:
            self.last = counter
            self.run_len = 0
            self.window.append(False)
            return OK
        d = (counter - self.last) & 0xFF
        if d == 1 or (d == 2 and "delta2-refused" not in self.defects):
            self.last = counter
            self.run_len = 0
            self.window.append(False)
            return OK if d == 1 else OK_SOME_LOST
        if d == 0:
            self.window.append(False)
            return REPEATED
        # WRONG_SEQUENCE: the candidate run of a new sequence (NODE-E2E-5).
        if "resync-immediate" in self.defects:
            self.last = counter
            self.window.append(True)
            return WRONG_SEQUENCE
        if self.run_len and counter == (self.run_last + 1) & 0xFF:  # type: ignore[operator]
            self.run_len += 1
        else:
            self.run_len = 1
        self.run_last = counter
        if self.run_len >= 3:
            self.last = counter
            self.run_len = 0
            self.window.append(False)
            return OK_SOME_LOST
        self.window.append(True)
        return WRONG_SEQUENCE


# ---------------------------------------------------------------------- identity


def _num(value: float | int) -> str:
    return repr(float(value))


def canonical_text(db: cantools.database.Database, envelope_text: str,
                   with_envelope: bool = True) -> str:
    """The canonical text of the protocol identity (frame reference, 'Protocol identity')."""
    attrs = db.dbc.attributes
    definitions = db.dbc.attribute_definitions

    def db_attr(name: str):
        if name in attrs:
            return attrs[name].value
        return definitions[name].default_value

    def msg_attr(message, name: str):
        mattrs = message.dbc.attributes if message.dbc else {}
        if name in mattrs:
            return mattrs[name].value
        return definitions[name].default_value

    fd = 1 if db_attr("BusType") == "CAN FD" else 0
    lines = [f"BUS {fd} {int(db_attr('Baudrate'))} {int(db_attr('BaudrateCANFD'))}"]
    for message in sorted(db.messages, key=lambda m: m.frame_id):
        frame_format = msg_attr(message, "VFrameFormat")
        if isinstance(frame_format, int):
            frame_format = definitions["VFrameFormat"].choices[frame_format]
        is_fd = 1 if frame_format in ("StandardCAN_FD", "ExtendedCAN_FD") else 0
        brs = msg_attr(message, "CANFD_BRS")
        if isinstance(brs, int) and not isinstance(brs, bool):
            brs = definitions["CANFD_BRS"].choices[brs]
        cycle = msg_attr(message, "GenMsgCycleTime")
        cycle_text = str(int(cycle)) if cycle else "-"
        lines.append(f"BO {message.frame_id} {message.name} {message.length} {is_fd} "
                     f"{int(brs)} {int(msg_attr(message, 'E2EDataID'))} {cycle_text}")
        for sig in sorted(message.signals, key=lambda s: s.start):
            order = "LE" if sig.byte_order == "little_endian" else "BE"
            sign = "s" if sig.is_signed else "u"
            lo = "-" if sig.minimum is None else _num(sig.minimum)
            hi = "-" if sig.maximum is None else _num(sig.maximum)
            lines.append(f"SG {sig.name} {sig.start} {sig.length} {order} {sign} "
                         f"{_num(sig.scale)} {_num(sig.offset)} {lo} {hi}")
    if with_envelope:
        for table, keys in tomllib.loads(envelope_text).items():
            for key, value in keys.items():
                text = str(value) if isinstance(value, int) else _num(value)
                lines.append(f"ENV {table}.{key} {text}")
    return "\n".join(lines)


def protocol_version(db: cantools.database.Database) -> tuple[int, int]:
    import re
    match = re.search(r"(\d+)\.(\d+)", db.version or "")
    if not match:
        raise SystemExit("the DBC's VERSION carries no N.M")
    return int(match.group(1)), int(match.group(2))


# ------------------------------------------------------------------------ physics


class Butterworth2:
    """Set -> actual of a 2nd-order Butterworth low-pass, with optional end stops."""

    def __init__(self, cutoff_hz: float, x0: float, lo: float | None = None,
                 hi: float | None = None) -> None:
        self.w = 2.0 * math.pi * cutoff_hz
        self.x = x0
        self.v = 0.0
        self.lo, self.hi = lo, hi

    def step(self, target: float, dt: float) -> None:
        a = self.w * self.w * (target - self.x) - math.sqrt(2.0) * self.w * self.v
        self.v += a * dt
        self.x += self.v * dt
        if self.lo is not None and self.x < self.lo:
            self.x, self.v = self.lo, 0.0
        if self.hi is not None and self.x > self.hi:
            self.x, self.v = self.hi, 0.0


class Dyrac:
    """Joint motor, stiffness mechanism and end effector (docs/model.md)."""

    INERTIA = 0.0125
    K_WALL, B_WALL = 10000.0, 20.0
    SUBSTEPS = 20

    def __init__(self, k_min: float, k_max: float, b_max: float, k0: float, b0: float,
                 defects: set[str]) -> None:
        self.k_min, self.k_max, self.b_max = k_min, k_max, b_max
        self.defects = defects
        self.motor = Butterworth2(20.0, 0.0)
        self.stiff = Butterworth2(10.0, self.s_of(k0), 0.0, 1.0)
        self.damp = Butterworth2(10.0, self.d_of(b0), 0.0, 1.0)
        self.x = 0.0
        self.v = 0.0
        self.wall_on = False
        self.wall_pos = 0.0

    def k_of(self, s: float) -> float:
        r0, r1 = math.sqrt(self.k_min), math.sqrt(self.k_max)
        return (r0 + (r1 - r0) * s) ** 2

    def s_of(self, k: float) -> float:
        r0, r1 = math.sqrt(self.k_min), math.sqrt(self.k_max)
        return min(1.0, max(0.0, (math.sqrt(max(k, 0.0)) - r0) / (r1 - r0)))

    def b_of(self, d: float) -> float:
        return self.b_max * d

    def d_of(self, b: float) -> float:
        return min(1.0, max(0.0, b / self.b_max))

    @property
    def k(self) -> float:
        return self.k_of(self.stiff.x)

    @property
    def b(self) -> float:
        return self.b_of(self.damp.x)

    def spring_torque(self) -> float:
        return self.k * (self.motor.x - self.x) + self.b * (self.motor.v - self.v)

    def step(self, period: float, joint_set: float, k_set: float, b_set: float) -> None:
        dt = period / self.SUBSTEPS
        s_set, d_set = self.s_of(k_set), self.d_of(b_set)
        for _ in range(self.SUBSTEPS):
            self.motor.step(joint_set, dt)
            self.stiff.step(s_set, dt)
            self.damp.step(d_set, dt)
            tau = self.spring_torque()
            if self.wall_on:
                if "wall-pulls" in self.defects:
                    tau -= self.K_WALL * (self.x - self.wall_pos) + self.B_WALL * self.v
                elif self.x > self.wall_pos:
                    wall = -(self.K_WALL * (self.x - self.wall_pos) + self.B_WALL * self.v)
                    if wall < 0.0:
                        tau += wall
            self.v += tau / self.INERTIA * dt
            self.x += self.v * dt


# --------------------------------------------------------------------------- node


class ActuatorNode:
    def __init__(self, bus: can.BusABC, db: cantools.database.Database, envelope: dict,
                 identity: tuple[int, int, int], defects: set[str], sync_timeout: float,
                 watchdog_timeout: float, verbose: bool = False) -> None:
        self.bus = bus
        self.db = db
        self.defects = defects
        self.verbose = verbose
        self.identity = identity
        self.sync_timeout = sync_timeout
        sync_msg = db.get_message_by_name("SYNC")
        self.period = (sync_msg.cycle_time or 1) / 1000.0
        self.wd_periods = max(1, math.ceil(watchdog_timeout / self.period - 1e-9))
        status_msg = db.get_message_by_name("ACTUATOR_STATUS")
        self.status_periods = max(1, round((status_msg.cycle_time or 10) / 1000.0 / self.period))
        if "status-cycle-12" in defects:
            self.status_periods = 12
        self.idle_beat = (status_msg.cycle_time or 10) / 1000.0
        stale_limit = max(10, self.wd_periods)
        self.safe_k = envelope["actuator"]["soft_stiffness"]
        self.safe_b = envelope["actuator"]["soft_damping"]
        self.model = Dyrac(envelope["actuator"]["soft_stiffness"],
                           envelope["actuator"]["stiffness_max"],
                           envelope["actuator"]["damping_max"],
                           self.safe_k, self.safe_b, defects)

        def data_id(message) -> int:
            return int(message.dbc.attributes["E2EDataID"].value)

        self.tx = {}
        for name in ("JOINT_STATE", "STIFF_STATE", "ACTUATOR_STATUS", "ACTUATOR_IDENTITY"):
            message = db.get_message_by_name(name)
            self.tx[name] = (message, data_id(message))
        self.tx_counters = collections.Counter()
        self.rx = {}
        self.rx_msg = {}
        for name in ("SYNC", "NODE_CTRL", "ENV_CFG", "JOINT_CMD", "STIFF_CMD"):
            message = db.get_message_by_name(name)
            sync_bound = any(s.name == "SyncCycle" for s in message.signals)
            self.rx[message.frame_id] = Receiver(name, message.length, data_id(message),
                                                 sync_bound, stale_limit, defects)
            self.rx_msg[message.frame_id] = message
        self.ids = {m.name: m.frame_id for m in db.messages}

        self.state = BOOT
        self.faults = 0
        self.sync_cycle: int | None = None       # full Cycle of the last valid SYNC
        self.last_sync_wall = time.monotonic()
        self.idle = False
        self.next_idle_beat = 0.0
        # Set points (the newest valid ones) and what the watchdog saw.
        self.hold = 0.0
        self.joint_set: float | None = None
        self.k_set: float | None = None
        self.b_set: float | None = None
        self.last_b_commanded: float | None = None
        self.last_joint_commanded: float | None = None
        self.wd_joint = 0
        self.wd_stiff = 0
        self.ready_joint: float | None = None
        self.ready_stiff: tuple[float, float] | None = None
        self.pending_env: tuple[bool, float] | None = None

    # -- sending -------------------------------------------------------------

    def _send(self, name: str, values: dict) -> None:
        message, did = self.tx[name]
        key = "all" if "counter-shared" in self.defects else name
        counter = self.tx_counters[key] & 0xFF
        self.tx_counters[key] += 1
        full = {"CRC": 0, "Counter": counter}
        for sig in message.signals:
            if sig.name in values:
                value = values[sig.name]
                if sig.minimum is not None:
                    value = max(sig.minimum, value)
                if sig.maximum is not None:
                    value = min(sig.maximum, value)
                full[sig.name] = value
        data = bytearray(message.encode(full, scaling=True, strict=False))
        crc = e2e_crc(data, did)
        data[0], data[1] = crc & 0xFF, crc >> 8
        self.bus.send(can.Message(arbitration_id=message.frame_id, data=bytes(data),
                                  is_extended_id=False, is_fd=True, bitrate_switch=True))

    def send_status(self) -> None:
        self._send("ACTUATOR_STATUS", {"State": self.state, "Faults": self.faults})

    def send_identity(self) -> None:
        major, minor, dbc_hash = self.identity
        self._send("ACTUATOR_IDENTITY", {"ProtocolMajor": major, "ProtocolMinor": minor,
                                         "DbcHash": dbc_hash,
                                         "FirmwareVersion": FIRMWARE_VERSION})

    def send_states(self, cycle: int) -> None:
        m = self.model
        sc = cycle & 0xFFFF
        self._send("JOINT_STATE", {"SyncCycle": sc, "MotorPos": m.motor.x, "ToolPos": m.x,
                                   "ToolVel": m.v, "SpringTorque": m.spring_torque()})
        self._send("STIFF_STATE", {"SyncCycle": sc, "K": m.k, "B": m.b})

    # -- lifecycle -----------------------------------------------------------

    def boot(self) -> None:
        self.send_identity()                # NODE-ID-2: before the first status frame
        self.set_state(DISABLED)            # NODE-LC-5, with its status (NODE-ST-3)

    def set_state(self, new: int) -> None:
        if new == self.state:
            return
        if self.state == ENABLED:
            # ACT-SAFE-1: hold the motor where it is now.
            if "hold-last-setpoint" in self.defects and self.last_joint_commanded is not None:
                self.hold = self.last_joint_commanded
            else:
                self.hold = self.model.motor.x
        if new == ENABLED:
            for rx in self.rx.values():
                rx.reset_window()
            start = self.sync_cycle or 0
            self.wd_joint = self.wd_stiff = start
            self.joint_set = None
            self.k_set = self.b_set = None
            if "ready-setpoint-kept" in self.defects:
                if self.ready_joint is not None:
                    self.joint_set = self.ready_joint
                if self.ready_stiff is not None:
                    self.k_set, self.b_set = self.ready_stiff
        if new != FAULT and "fault-bits-kept" not in self.defects:
            self.faults = 0
        self.state = new
        self.ready_joint = self.ready_stiff = None
        if self.verbose:
            print(f"state {new} faults {self.faults:#x}", file=sys.stderr)
        self.send_status()

    def fault(self, bit: int) -> None:
        if "fault-bits-swapped" in self.defects:
            bit = {SETPOINT_TIMEOUT: E2E_ERROR, E2E_ERROR: SETPOINT_TIMEOUT}.get(bit, bit)
        if self.state == ENABLED:
            self.faults |= bit
            self.set_state(FAULT)
        elif self.state == FAULT:
            self.faults |= bit

    def on_ctrl(self, values: dict) -> None:
        target, command = int(values["Target"]), int(values["Command"])
        ours = (TARGET_ALL, TARGET_ACTUATOR)
        if "identify-other-target" in self.defects:
            ours = (TARGET_ALL, TARGET_ACTUATOR, TARGET_HANDLE) if command == IDENTIFY else ours
        if target not in ours or command > IDENTIFY:
            return
        if command == IDENTIFY:
            self.send_identity()
            return
        transitions = {(DISABLED, CONFIGURE): READY, (READY, ENABLE): ENABLED,
                       (READY, DISABLE): DISABLED, (ENABLED, DISABLE): DISABLED,
                       (FAULT, FAULT_RESET): DISABLED}
        new = transitions.get((self.state, command))
        if new is not None:
            self.set_state(new)

    # -- receiving -----------------------------------------------------------

    def on_frame(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        rx = self.rx.get(msg.arbitration_id)
        if rx is None:
            return                           # not ours (MASTER_STATUS: NODE-MST-1)
        data = bytes(msg.data)
        name = rx.name
        if name == "SYNC":
            unchecked = "sync-unchecked" in self.defects
            status = rx.check(data, None, check_crc=not unchecked, check_counter=not unchecked)
        elif name == "NODE_CTRL":
            status = rx.check(data, None,
                              check_counter="ctrl-replay-obeyed" not in self.defects)
        else:
            status = rx.check(data, self.sync_cycle)
        if self.state == ENABLED and rx.tripped:
            self.fault(E2E_ERROR)           # NODE-E2E-6
        if status not in APPLIED:
            if self.verbose:
                print(f"{name} {status}", file=sys.stderr)
            return
        values = self.rx_msg[msg.arbitration_id].decode(data, decode_choices=False)
        if name == "SYNC":
            if self.verbose:
                print(f"SYNC {status} cycle {int(values['Cycle'])} ctr {data[2]}", file=sys.stderr)
            self.on_sync(int(values["Cycle"]), now)
        elif name == "NODE_CTRL":
            self.on_ctrl(values)
        elif name == "ENV_CFG":
            self.on_env(values)
        elif name == "JOINT_CMD":
            self.on_joint(values)
        elif name == "STIFF_CMD":
            self.on_stiff(values)

    def _in_range(self, message_name: str, signal_name: str, value: float) -> bool:
        sig = self.db.get_message_by_name(message_name).get_signal_by_name(signal_name)
        slack = sig.scale / 2.0
        return sig.minimum - slack <= value <= sig.maximum + slack

    def _clamp(self, message_name: str, signal_name: str, value: float) -> float:
        sig = self.db.get_message_by_name(message_name).get_signal_by_name(signal_name)
        return min(sig.maximum, max(sig.minimum, value))

    def on_joint(self, values: dict) -> None:
        pos = float(values["PosSet"])
        if self.state != ENABLED:
            if self.state == READY and self._in_range("JOINT_CMD", "PosSet", pos):
                self.ready_joint = pos
            return
        if not self._in_range("JOINT_CMD", "PosSet", pos):
            if "range-clamped" not in self.defects:
                self.fault(SETPOINT_LIMIT)  # NODE-SP-2
                return
            pos = self._clamp("JOINT_CMD", "PosSet", pos)
        self.joint_set = pos
        self.last_joint_commanded = pos
        self.wd_joint = self.sync_cycle or 0

    def on_stiff(self, values: dict) -> None:
        k, b = float(values["KSet"]), float(values["BSet"])
        ok = self._in_range("STIFF_CMD", "KSet", k) and self._in_range("STIFF_CMD", "BSet", b)
        if self.state != ENABLED:
            if self.state == READY and ok:
                self.ready_stiff = (k, b)
            return
        if not ok:
            if "range-clamped" not in self.defects:
                self.fault(SETPOINT_LIMIT)
                return
            k, b = self._clamp("STIFF_CMD", "KSet", k), self._clamp("STIFF_CMD", "BSet", b)
        self.k_set, self.b_set = k, b
        self.last_b_commanded = b
        self.wd_stiff = self.sync_cycle or 0

    def on_env(self, values: dict) -> None:
        if "env-cfg-enabled-only" in self.defects and self.state != ENABLED:
            return
        pos, enable = float(values["WallPos"]), int(values["WallEnable"])
        if not self._in_range("ENV_CFG", "WallPos", pos) or enable not in (0, 1):
            return                           # ACT-ENV-1: ignored, no fault
        self.pending_env = (enable == 1, pos)

    def on_sync(self, cycle: int, now: float) -> None:
        self.sync_cycle = cycle
        self.last_sync_wall = now
        self.idle = False
        if self.state == ENABLED:
            if "watchdog-stiff-only" in self.defects:
                fed = self.wd_stiff
            else:
                a, b = (cycle - self.wd_joint) & 0xFFFFFFFF, (cycle - self.wd_stiff) & 0xFFFFFFFF
                fed = self.wd_joint if a >= b else self.wd_stiff
            if (cycle - fed) & 0xFFFFFFFF >= self.wd_periods:
                self.fault(SETPOINT_TIMEOUT)      # NODE-WD-1, ACT-WD-1
        self.send_states(cycle)                   # NODE-SYNC-1
        if cycle % self.status_periods == 0:
            self.send_status()                    # NODE-ST-1/2, after the states
        if self.pending_env is not None:
            self.model.wall_on, self.model.wall_pos = self.pending_env
            self.pending_env = None
        self.model.step(self.period, *self.outputs())

    def outputs(self) -> tuple[float, float, float]:
        """Joint set point, stiffness and damping the node drives now."""
        enabled = self.state == ENABLED
        joint = self.joint_set if enabled and self.joint_set is not None else self.hold
        if enabled and self.k_set is not None:
            k, b = self.k_set, self.b_set
        else:
            k, b = self.safe_k, self.safe_b
            if "safe-damping-kept" in self.defects and self.last_b_commanded is not None:
                b = self.last_b_commanded
        return joint, k, b  # type: ignore[return-value]

    # -- own clock -----------------------------------------------------------

    def on_time(self, now: float) -> None:
        if now - self.last_sync_wall < self.sync_timeout:
            return
        if self.state == ENABLED:
            self.fault(SYNC_LOST)                 # NODE-SYNC-3
        if not self.idle:                         # NODE-ST-4: idle heartbeat
            self.idle = True
            self.next_idle_beat = self.last_sync_wall + self.sync_timeout
            if "sequences-kept" not in self.defects:
                for rx in self.rx.values():       # NODE-E2E-9: the master is gone
                    rx.forget()
        if now >= self.next_idle_beat:
            self.send_status()
            while self.next_idle_beat <= now:
                self.next_idle_beat += self.idle_beat

    def next_deadline(self) -> float:
        if self.idle:
            return self.next_idle_beat
        return self.last_sync_wall + self.sync_timeout


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-i", "--interface", default="unixcan")
    parser.add_argument("-c", "--channel", default="bench")
    parser.add_argument("--dbc", type=Path, default=DBC_PATH)
    parser.add_argument("--envelope", type=Path, default=ENVELOPE_PATH)
    parser.add_argument("--sync-timeout", type=float, default=None,
                        help="SYNC supervision and idle heartbeat, s (default: the envelope's "
                             "timing.watchdog_timeout)")
    parser.add_argument("--relaxed-timing", action="store_true",
                        help="allow --sync-timeout up to the envelope's override figure "
                             "(a bus without hardware only)")
    parser.add_argument("--defect", action="append", default=[], choices=sorted(DEFECTS))
    parser.add_argument("--list-defects", action="store_true")
    parser.add_argument("--duration", type=float, default=None)
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)
    if args.list_defects:
        for name, what in DEFECTS.items():
            print(f"{name:24} {what}")
        return 0

    db = cantools.database.load_file(str(args.dbc))
    envelope_text = args.envelope.read_text()
    envelope = tomllib.loads(envelope_text)
    watchdog = envelope["timing"]["watchdog_timeout"]
    limit = envelope["override"]["watchdog_timeout"] if args.relaxed_timing else watchdog
    sync_timeout = watchdog if args.sync_timeout is None else args.sync_timeout
    if not 0 < sync_timeout <= limit:
        parser.error(f"--sync-timeout {sync_timeout}: must be above 0 and at most {limit} s")
    if args.relaxed_timing and args.interface not in ("unixcan", "virtual", "socketcan"):
        parser.error("--relaxed-timing only on a bus without hardware")
    defects = set(args.defect)
    text = canonical_text(db, envelope_text, with_envelope="identity-dbc-only" not in defects)
    major, minor = protocol_version(db)
    identity = (major, minor, zlib.crc32(text.encode()) & 0xFFFFFFFF)

    bus = can.Bus(interface=args.interface, channel=args.channel, fd=True)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = ActuatorNode(bus, db, envelope, identity, defects, sync_timeout, watchdog,
                        args.verbose)
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        node.boot()
        print(f"actuator node on {args.interface} {args.channel}: identity {major}.{minor} "
              f"#{identity[2]:08x}, defects: {', '.join(sorted(defects)) or 'none'}", flush=True)
        while not stop:
            now = time.monotonic()
            if end is not None and now >= end:
                break
            timeout = min(0.2, max(0.0, node.next_deadline() - now))
            msg = bus.recv(timeout=timeout)
            now = time.monotonic()
            if msg is not None:
                node.on_frame(msg, now)
            node.on_time(now)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
