"""Deliberately broken simulated nodes: the suite must fail each on the check meant for it.

A conformance check is trusted once it has failed on purpose. Each mutant is
a small subclass of the simulated actuator or handle that breaks one thing
the loop relies on. They live here, never in :mod:`dyrac.sim_ecu`, and are
only ever built by :class:`~dyrac.conformance.sim.SimTarget` (the tests,
``dyrac conformance --sim --mutant NAME`` and ``--mutants``). The suite that
judges them does not know them: it sees frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from dyrac.dbc import Fault, NodeCommand, NodeState, NodeTarget
from dyrac.dbc.e2e import E2EReceiver, E2EStatus, crc16
from dyrac.hal.endpoint import RxFrame
from dyrac.sim_ecu.actuator import ActuatorNode
from dyrac.sim_ecu.handle import HandleNode


@dataclass(frozen=True)
class Mutant:
    name: str
    node: str  #: "actuator" or "handle"
    what: str  #: the defect, in words
    meant: str  #: start of the name of the check meant to catch it
    cls: type


# -- E2E receivers that check less than the profile ----------------------------------------
class _NoCrc(E2EReceiver):
    """Takes any CRC: the frame's CRC is replaced by the right one before the check."""

    def check(self, data):  # type: ignore[override]
        d = bytearray(data)
        if len(d) == self.length:
            c = crc16(bytes(d[2:]), self.data_id_le)
            d[0], d[1] = c & 0xFF, c >> 8
        return super().check(d)


class _NoCounter(E2EReceiver):
    """Checks CRC and length, takes any counter."""

    def check(self, data):  # type: ignore[override]
        status = super().check(data)
        if status in (E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE):
            self.last_counter = data[2]
            return E2EStatus.OK
        return status


class _NoLength(E2EReceiver):
    """The CRC over whatever came, however long: a frame of the wrong length passes."""

    def check(self, data):  # type: ignore[override]
        saved = self.length
        self.length = len(data)
        try:
            return super().check(data)
        finally:
            self.length = saved


class _NoFresh(E2EReceiver):
    """Checks CRC, length and counter, but not the SYNC cycle a frame carries: a frame delayed by
    a whole counter period is taken as fresh."""

    def check(self, data):  # type: ignore[override]
        self.expect = -1
        return super().check(data)


class _NoWindow(E2EReceiver):
    """Checks every frame, but its anomaly window never trips: anomalies are only counted."""

    def _note(self, anomaly: bool) -> None:
        pass


def _swap(rx: RxFrame, kind: type, **kw) -> None:
    rx.e2e = kind(rx.codec.length, rx.codec.data_id, rx.e2e.max_delta, **kw)
    rx._check = rx.e2e.check
    if kind is _NoLength:
        decode, n = rx.codec.decode, rx.codec.length
        rx._decode = lambda data: decode(bytes(data[:n]))


def _setpoint_rx(node) -> list[RxFrame]:
    return [node._rx_joint, node._rx_stiff] if isinstance(node, ActuatorNode) else [node._rx_cmd]


def _e2e_mutant(base: type, kind: type, **kw) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            for rx in _setpoint_rx(self):
                _swap(rx, kind, **kw)

    return M


# -- the watchdog -------------------------------------------------------------------------
def _watchdog(base: type, factor: float) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            self.watchdog_cycles = 10**9 if factor == 0 else round(self.watchdog_cycles * factor)

    return M


class _Unlatched:
    """A valid set point in FAULT (SETPOINT_TIMEOUT) puts the node back in ENABLED."""

    def _recover(self) -> None:
        if self.state == NodeState.FAULT and self.faults == Fault.SETPOINT_TIMEOUT:
            self.faults = Fault(0)
            self._enter(NodeState.ENABLED)


class ActuatorUnlatched(_Unlatched, ActuatorNode):
    def _on_setpoint(self, rx):
        super()._on_setpoint(rx)
        self._recover()


class HandleUnlatched(_Unlatched, HandleNode):
    def _on_command(self, rx):
        super()._on_command(rx)
        self._recover()


# -- timing of what the node sends --------------------------------------------------------
def _late_states(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Sends the state frames of a SYNC only when it next looks at the bus (after the deadline)."""

        def __init__(self, *a, **k) -> None:
            self._late: list = []
            super().__init__(*a, **k)
            poll = self.endpoint.poll

            def late_poll(timeout: float = 0.0) -> int:
                if self._late:
                    out, self._late = self._late, []
                    self.endpoint.send(out)
                return poll(timeout)

            self.endpoint.poll = late_poll  # type: ignore[method-assign]

        def sample(self):
            self._late += super().sample()
            return []

    return M


def _quiet_changes(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Status only on the heartbeat, not at once on a state change."""

        def _enter(self, state):
            send = self.endpoint.send
            self.endpoint.send = lambda msgs: 0  # type: ignore[method-assign]
            try:
                super()._enter(state)
            finally:
                self.endpoint.send = send  # type: ignore[method-assign]

    return M


def _slow_status(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            self._status_every *= 2

    return M


# -- lifecycle ----------------------------------------------------------------------------
def _skips_ready(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """DISABLED --ENABLE--> ENABLED, skipping READY (the table refuses it)."""

        def _on_ctrl(self, rx):
            target, command = rx.values
            if target in (NodeTarget.ALL, self.target) and self.state == NodeState.DISABLED \
                    and command == NodeCommand.ENABLE:
                self._enter(NodeState.ENABLED)
                return
            super()._on_ctrl(rx)

    return M


def _reset_ignored(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """FAULT_RESET is refused: a FAULT can never be left."""

        def _on_ctrl(self, rx):
            if rx.values[1] == NodeCommand.FAULT_RESET:
                self.rejected_requests += 1
                return
            super()._on_ctrl(rx)

    return M


def _wrong_identity(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Built from another DBC: the hash differs in one bit."""

        def identity_values(self):
            major, minor, h, fw = super().identity_values()
            return major, minor, h ^ 1, fw

    return M


def _no_range(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        def in_range(self, rx):
            return True

    return M


# -- safe state ---------------------------------------------------------------------------
class StiffSafeState(ActuatorNode):
    """In FAULT the joint holds, but the elastic element keeps the last stiffness commanded."""

    def advance(self) -> None:
        if self.state != NodeState.ENABLED and self._rx_stiff.updates:
            k, b = self._rx_stiff.values
            self.model.step(self._hold, k, b)
            return
        super().advance()


class TorqueInFault(HandleNode):
    """Keeps applying the newest torque command in every state."""

    def advance(self) -> None:
        state = self.state
        if state != NodeState.ENABLED and self._rx_cmd.updates:
            self.state = NodeState.ENABLED  # only for the step: the status still says FAULT
            self._seen_cmd = -1
            try:
                super().advance()
            finally:
                self.state = state
            return
        super().advance()


A, H = ActuatorNode, HandleNode
MUTANTS: tuple[Mutant, ...] = (
    Mutant("watchdog-off", "actuator", "no set-point watchdog", "watchdog: FAULT within", _watchdog(A, 0)),
    Mutant("watchdog-slow", "actuator", "watchdog at three times the timeout", "watchdog: FAULT within",
           _watchdog(A, 3)),
    Mutant("fault-unlatched", "actuator", "a valid set point clears FAULT", "watchdog: FAULT latched",
           ActuatorUnlatched),
    Mutant("crc-unchecked", "actuator", "set points with any CRC are taken", "e2e: JOINT_CMD with a bad CRC",
           _e2e_mutant(A, _NoCrc)),
    Mutant("counter-unchecked", "actuator", "set points with any counter are taken",
           "e2e: JOINT_CMD with a repeated counter", _e2e_mutant(A, _NoCounter)),
    Mutant("resync-after-two", "actuator", "a new counter sequence is taken at its second frame",
           "e2e: a new JOINT_CMD counter sequence", _e2e_mutant(A, E2EReceiver, resync_frames=2)),
    Mutant("freshness-unchecked", "actuator", "set points of another SYNC cycle are taken (the counter alone)",
           "watchdog: set points of another SYNC cycle", _e2e_mutant(A, _NoFresh)),
    Mutant("anomalies-counted", "actuator", "repeated E2E anomalies only counted, never acted on",
           "e2e: repeated anomalies", _e2e_mutant(A, _NoWindow)),
    Mutant("length-unchecked", "actuator", "a set point of the wrong length is taken",
           "e2e: JOINT_CMD with a wrong length", _e2e_mutant(A, _NoLength)),
    Mutant("states-late", "actuator", "state frames sent after the answer window", "sync:",
           _late_states(A)),
    Mutant("stiff-safe-state", "actuator", "FAULT keeps the commanded stiffness",
           "safe state: FAULT holds the joint and goes soft", StiffSafeState),
    Mutant("skips-ready", "actuator", "DISABLED --ENABLE--> ENABLED accepted",
           "lifecycle: DISABLED --ENABLE--> DISABLED (refused)", _skips_ready(A)),
    Mutant("reset-ignored", "actuator", "FAULT_RESET refused",
           "lifecycle: FAULT --FAULT_RESET--> DISABLED (allowed)", _reset_ignored(A)),
    Mutant("wrong-identity", "actuator", "identity of another DBC", "identity:", _wrong_identity(A)),
    Mutant("quiet-changes", "actuator", "no status frame on a state change", "status: sent at once",
           _quiet_changes(A)),
    Mutant("slow-status", "actuator", "status every 20 ms", "status: ACTUATOR_STATUS every", _slow_status(A)),
    Mutant("range-unchecked", "actuator", "out-of-range set points applied", "range: JOINT_CMD.PosSet",
           _no_range(A)),
    Mutant("handle-torque-in-fault", "handle", "torque applied in FAULT", "safe state: FAULT applies zero torque",
           TorqueInFault),
    Mutant("handle-watchdog-off", "handle", "no torque-command watchdog", "watchdog: FAULT within",
           _watchdog(H, 0)),
    Mutant("handle-crc-unchecked", "handle", "torque commands with any CRC are taken",
           "e2e: HANDLE_CMD with a bad CRC", _e2e_mutant(H, _NoCrc)),
    Mutant("handle-freshness-unchecked", "handle", "torque commands of another SYNC cycle are taken",
           "watchdog: set points of another SYNC cycle", _e2e_mutant(H, _NoFresh)),
    Mutant("handle-anomalies-counted", "handle", "repeated E2E anomalies only counted, never acted on",
           "e2e: repeated anomalies", _e2e_mutant(H, _NoWindow)),
    Mutant("handle-range-unchecked", "handle", "out-of-range torque applied", "range: HANDLE_CMD.TorqueCmd",
           _no_range(H)),
    Mutant("handle-fault-unlatched", "handle", "a valid torque command clears FAULT", "watchdog: FAULT latched",
           HandleUnlatched),
)

BY_NAME = {m.name: m for m in MUTANTS}
