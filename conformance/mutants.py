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


class _NoLoss(E2EReceiver):
    """Takes a counter step of 1 only: a step of 2 (one frame lost) is WRONG_SEQUENCE."""

    def __init__(self, length: int, data_id: int, max_delta: int = 2, **kw) -> None:
        super().__init__(length, data_id, 1, **kw)


class _StaleHarmless(E2EReceiver):
    """Refuses a frame of another SYNC cycle, but never counts it as an anomaly."""

    def check(self, data):  # type: ignore[override]
        window, tripped = self.window, self.tripped
        status = super().check(data)
        if status == E2EStatus.STALE:
            self.window = (window << 1) & ((1 << 8) - 1)
            self.tripped = tripped
        return status


class _AheadHarmless(E2EReceiver):
    """Refuses a frame of a cycle not yet begun, but counts it as no anomaly (it measures how
    far a frame is from the cycle expected in either direction)."""

    def check(self, data):  # type: ignore[override]
        window, tripped = self.window, self.tripped
        status = super().check(data)
        if status == E2EStatus.STALE and 0 < ((data[3] | (data[4] << 8)) - self.expect) & 0xFFFF <= self.late_cycles:
            self.window = (window << 1) & ((1 << 8) - 1)
            self.tripped = tripped
        return status


class _LateKeepsSequence(E2EReceiver):
    """Refuses a frame of another SYNC cycle without ever moving the sequence to its counter, even
    when it is only late (NODE-FRESH-3's SHOULD not followed)."""

    def check(self, data):  # type: ignore[override]
        last, run = self.last_counter, self._candidate_run
        status = super().check(data)
        if status == E2EStatus.STALE:
            self.last_counter, self._candidate_run = last, run
        return status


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


class HoldsLastSetpoint(ActuatorNode):
    """Leaving ENABLED, the joint holds the last position set point, not where the motor is."""

    def on_state_change(self, old, new):
        super().on_state_change(old, new)
        if old == NodeState.ENABLED and self._rx_joint.updates and self.in_range(self._rx_joint):
            self._hold = self._rx_joint.values[0]


class DampedSafeState(ActuatorNode):
    """In FAULT the joint holds and the stiffness goes soft, but the damping stays as commanded."""

    def advance(self) -> None:
        if self.state != NodeState.ENABLED and self._rx_stiff.updates:
            _, b = self._rx_stiff.values
            self.model.step(self._hold, self.config.safe_stiffness, b)
            return
        super().advance()


class _JointFeeds(ActuatorNode):
    """The watchdog is fed by JOINT_CMD alone (STIFF_CMD may stop without a FAULT)."""

    def _on_setpoint(self, rx):
        super()._on_setpoint(rx)
        if rx is self._rx_joint and self.state == NodeState.ENABLED and self.in_range(rx):
            self.setpoint_received(self.cycle)


class _EitherFeeds(ActuatorNode):
    """The watchdog is fed by the newer of the two set points (either message alone keeps it quiet)."""

    def _on_setpoint(self, rx):
        super()._on_setpoint(rx)
        if self.state == NodeState.ENABLED and self.in_range(rx):
            self.setpoint_received(max(self._joint_cycle, self._stiff_cycle))


def _watchdog_signed(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """The watchdog's gap as a signed difference: a SYNC whose Cycle went backwards hides it."""

        def watchdog_gap(self, cycle: int) -> int:
            return cycle - self._last_setpoint_cycle

    return M


def _armed_late(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """The watchdog starts with the first set point after ENABLE, not at the ENABLE."""

        def _enter(self, state):
            if state == NodeState.ENABLED:
                self._armed = False
            super()._enter(state)

        def setpoint_received(self, cycle=None):
            self._armed = True
            super().setpoint_received(cycle)

        def watchdog_gap(self, cycle):
            return super().watchdog_gap(cycle) if getattr(self, "_armed", True) else 0

    return M


def _as_if(base: type, when: NodeState, acts: NodeState) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Steps its physics in state ``when`` as it would in ``acts`` (the status is unchanged)."""

        def advance(self) -> None:
            state = self.state
            if state != when:
                return super().advance()
            self.state = acts
            try:
                super().advance()
            finally:
                self.state = state

    return M


def _never_applies(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Takes set points (the watchdog is fed) but never applies them."""

        def advance(self) -> None:
            state = self.state
            self.state = NodeState.READY
            try:
                super().advance()
            finally:
                self.state = state

    return M


def _old_setpoints_at_enable(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """At the ENABLE, the last set point received before it counts as new and is applied."""

        def on_state_change(self, old, new):
            super().on_state_change(old, new)
            if new == NodeState.ENABLED:
                for name in ("_seen_joint", "_seen_stiff", "_seen_cmd"):
                    if hasattr(self, name) and getattr(self, name) > 0:
                        setattr(self, name, getattr(self, name) - 1)

    return M


def _states_of_last_cycle(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """State frames carry the cycle before the SYNC they answer."""

        def sample(self):
            fresh = [tx for tx in self.endpoint.transmitters() if tx.codec.fresh]
            for tx in fresh:
                tx.cycle = (tx.cycle - 1) & 0xFFFF
            try:
                return super().sample()
            finally:
                for tx in fresh:
                    tx.cycle = (tx.cycle + 1) & 0xFFFF

    return M


def _status_counter_slips(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Every seventh status frame repeats the previous one's counter."""

        def _status_message(self):
            tx = self._tx_status
            if tx.sent % 7 == 3:
                tx.counter = (tx.counter - 1) & 0xFF
            return super()._status_message()

    return M


def _ctrl_no_crc(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """NODE_CTRL taken with any CRC."""

        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            _swap(self._rx_ctrl, _NoCrc)

    return M


def _ctrl_no_counter(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """NODE_CTRL's CRC checked, its counter not: a replayed request is obeyed."""

        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            _swap(self._rx_ctrl, _NoCounter)

    return M


def _sync_no_crc(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """SYNC taken with any CRC: a corrupted tick is answered and steps the node."""

        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            _swap(self.endpoint._rx[self.protocol.SYNC.frame_id], _NoCrc)

    return M


def _identify_any(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Answers IDENTIFY whatever node it is addressed to."""

        def _on_ctrl(self, rx):
            target, command = rx.values
            if command == NodeCommand.IDENTIFY and target not in (NodeTarget.ALL, self.target):
                self.send_identity()
                return
            super()._on_ctrl(rx)

    return M


def _targets(base: type, how: str) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Reads the Target wrongly: ``other`` obeys the other node's requests, ``all`` ignores
        requests for ALL, ``unknown`` takes a Target outside the table as its own."""

        def _on_ctrl(self, rx):
            target, command = rx.values
            other = NodeTarget.HANDLE if self.target == NodeTarget.ACTUATOR else NodeTarget.ACTUATOR
            if how == "all" and target == NodeTarget.ALL:
                return
            if (how == "other" and target == other) or (
                    how == "unknown" and target not in (NodeTarget.ALL, NodeTarget.ACTUATOR, NodeTarget.HANDLE)):
                rx.values = (int(self.target), command)
            super()._on_ctrl(rx)

    return M


#: the node-state table's cells, as the suite names them, and the wrong outcome a mutant gives each
_ALLOWED = {
    (NodeState.DISABLED, NodeCommand.CONFIGURE): NodeState.READY,
    (NodeState.READY, NodeCommand.ENABLE): NodeState.ENABLED,
    (NodeState.READY, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.ENABLED, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.FAULT, NodeCommand.FAULT_RESET): NodeState.DISABLED,
}
_STATES = (NodeState.DISABLED, NodeState.READY, NodeState.ENABLED, NodeState.FAULT)
_COMMANDS = (NodeCommand.CONFIGURE, NodeCommand.ENABLE, NodeCommand.DISABLE, NodeCommand.FAULT_RESET,
             NodeCommand.NONE, NodeCommand.IDENTIFY)


def _cell(base: type, state: NodeState, command: NodeCommand) -> type:
    allowed = (state, command) in _ALLOWED
    wrong = NodeState.READY if state == NodeState.DISABLED else NodeState.DISABLED

    class M(base):  # type: ignore[misc, valid-type]
        """One cell of the node-state table wrong: an allowed transition refused, or a refused
        request obeyed (to READY from DISABLED, to DISABLED from any other state)."""

        def _on_ctrl(self, rx):
            target, cmd = rx.values
            if target in (NodeTarget.ALL, self.target) and self.state == state and cmd == command:
                if allowed:
                    self.rejected_requests += 1
                else:
                    if command == NodeCommand.IDENTIFY:
                        self.send_identity()
                    self._enter(wrong)
                return
            super()._on_ctrl(rx)

    return M


def _cells(base: type, prefix: str, skip: tuple[tuple[NodeState, NodeCommand], ...] = ()) -> list[Mutant]:
    node = "actuator" if base is ActuatorNode else "handle"
    out = []
    for state in _STATES:
        for command in _COMMANDS:
            if (state, command) in skip:
                continue
            allowed = (state, command) in _ALLOWED
            what = (f"{state.name} --{command.name}--> refused" if allowed else
                    f"{state.name} --{command.name}--> "
                    f"{'READY' if state == NodeState.DISABLED else 'DISABLED'} obeyed")
            out.append(Mutant(f"{prefix}cell-{state.name}-{command.name}".lower().replace("_", "-"), node,
                              what, f"lifecycle: {state.name} --{command.name}-->", _cell(base, state, command)))
    return out


def _both(name: str, what: str, meant: str, make) -> list[Mutant]:
    """The same defect in the actuator (``name``) and in the handle (``handle-name``)."""
    return [Mutant(name, "actuator", what, meant, make(ActuatorNode)),
            Mutant("handle-" + name, "handle", what, meant, make(HandleNode))]

# -- without SYNC, and at boot ----------------------------------------------------------
def _identity_after_status(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """At boot, the status frame first, the identity frame after it."""

        def __init__(self, *a, **k) -> None:
            send = base.send_identity
            self.send_identity = lambda: None  # type: ignore[method-assign]
            super().__init__(*a, **k)
            del self.send_identity
            self.send_status()
            send(self)

    return M


def _identity_twice(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Announces its identity at boot, and again on its first SYNC."""

        def _on_sync(self, rx):
            if self.syncs == 0:
                self.send_identity()
            super()._on_sync(rx)

    return M


def _boot_stays_boot(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Stays in BOOT until its first request (it does not leave BOOT by itself)."""

        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            self.state = NodeState.BOOT

        def _on_ctrl(self, rx):
            if self.state == NodeState.BOOT:
                self.state = NodeState.DISABLED
            super()._on_ctrl(rx)

    return M


def _boot_tracks(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Applies set points in its first 20 SYNC periods, as if ENABLED (the status says DISABLED)."""

        def advance(self) -> None:
            if self.syncs > 20 or self.state != NodeState.DISABLED:
                return super().advance()
            self.state = NodeState.ENABLED
            try:
                super().advance()
            finally:
                self.state = NodeState.DISABLED

    return M


def _heartbeat_missing(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """No status frame while no SYNC comes (SYNC supervision still works)."""

        def send_status(self) -> None:
            pass

    return M


def _heartbeat_drifts(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """The next heartbeat is timed from when the last one went out, not on a fixed grid."""

        _beat: float | None = None

        def tick(self, now: float) -> None:
            own = self._own
            if own.last_sync is None:
                own.last_sync = now
            if self.syncs != own.syncs:
                own.syncs, own.last_sync, self._beat = self.syncs, now, None
                return
            if now - own.last_sync < own.sync_timeout - 1e-9:
                return
            self.sync_lost()
            if self._beat is None:
                self.forget_master()
            if self._beat is None or now - self._beat > self.idle_heartbeat:
                self.send_status()
                self._beat = now

    return M


def _sync_supervision(base: type, factor: float) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """SYNC supervision at ``factor`` times the SYNC timeout (0: none); the heartbeat as ever."""

        _now = 0.0

        def tick(self, now: float) -> None:
            self._now = now
            super().tick(now)

        def sync_lost(self) -> None:
            if factor and self._now - self._own.last_sync >= factor * self.sync_timeout - 1e-9:
                super().sync_lost()

    return M


def _sync_lost_status_late(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """SYNC supervision's FAULT without its status frame at once: the first idle heartbeat goes
        out before the FAULT (still ENABLED), which the next heartbeat, 10 ms later, shows first."""

        _deferred = False

        def sync_lost(self) -> None:
            if self.state != NodeState.ENABLED:
                return super().sync_lost()
            if not self._deferred:  # this time round: the heartbeat first
                self._deferred = True
                return
            send = self.endpoint.send
            self.endpoint.send = lambda msgs: 0  # type: ignore[method-assign]
            try:
                super().sync_lost()
            finally:
                self.endpoint.send = send  # type: ignore[method-assign]

        def _on_sync(self, rx):
            self._deferred = False
            super()._on_sync(rx)

    return M


class MechanismLimitFaults(ActuatorNode):
    """Takes a KSet or BSet beyond the mechanism (within the DBC range) for out of range: FAULT
    with SETPOINT_LIMIT, instead of the nearest setting the mechanism has."""

    def in_range(self, rx: RxFrame) -> bool:
        if rx is self._rx_stiff:
            k, b = rx.values
            if not 10.0 <= k <= 100.0 or b > 0.8:
                return False
        return super().in_range(rx)


def _sequences_kept(base: type) -> type:
    class M(base):  # type: ignore[misc, valid-type]
        """Keeps the last master's counter sequences when SYNC stops: a new master's first two
        SYNCs are refused (not answered) and its first two NODE_CTRL not obeyed."""

        def forget_master(self) -> None:
            pass

    return M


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
    Mutant("holds-last-setpoint", "actuator", "FAULT holds the joint at its last set point, not where it is",
           "safe state: FAULT holds the joint", HoldsLastSetpoint),
    Mutant("damped-safe-state", "actuator", "FAULT keeps the commanded damping",
           "safe state: FAULT goes to the safe damping", DampedSafeState),
    Mutant("watchdog-joint-only", "actuator", "the watchdog fed by JOINT_CMD alone",
           "watchdog: JOINT_CMD without STIFF_CMD", _JointFeeds),
    Mutant("watchdog-either", "actuator", "the watchdog fed by either set point",
           "watchdog: STIFF_CMD without JOINT_CMD", _EitherFeeds),
    Mutant("handle-watchdog-slow", "handle", "watchdog at three times the timeout", "watchdog: FAULT within",
           _watchdog(H, 3)),
    Mutant("handle-wrong-identity", "handle", "identity of another DBC", "identity:", _wrong_identity(H)),
    Mutant("handle-quiet-changes", "handle", "no status frame on a state change", "status: sent at once",
           _quiet_changes(H)),
    Mutant("handle-slow-status", "handle", "status every 20 ms", "status: HANDLE_STATUS every", _slow_status(H)),
    Mutant("handle-states-late", "handle", "state frames sent after the answer window", "sync:", _late_states(H)),
    Mutant("handle-counter-unchecked", "handle", "torque commands with any counter are taken",
           "e2e: HANDLE_CMD with a repeated counter", _e2e_mutant(H, _NoCounter)),
    Mutant("handle-length-unchecked", "handle", "a torque command of the wrong length is taken",
           "e2e: HANDLE_CMD with a wrong length", _e2e_mutant(H, _NoLength)),
    Mutant("handle-resync-after-two", "handle", "a new counter sequence is taken at its second frame",
           "e2e: a new HANDLE_CMD counter sequence", _e2e_mutant(H, E2EReceiver, resync_frames=2)),
    *_both("watchdog-hasty", "watchdog at a tenth of the timeout (one period)",
           "watchdog: stays ENABLED while fed", lambda b: _watchdog(b, 0.1)),
    *_both("watchdog-armed-late", "the watchdog starts at the first set point, not at the ENABLE",
           "watchdog: runs from the ENABLE", _armed_late),
    *_both("applies-when-ready", "set points applied while READY",
           "safe state: set points are not applied while READY",
           lambda b: _as_if(b, NodeState.READY, NodeState.ENABLED)),
    *_both("old-setpoint-at-enable", "the last set point of READY applied at the ENABLE",
           "safe state: set points received before the ENABLE", _old_setpoints_at_enable),
    *_both("setpoints-ignored", "valid set points never applied (the watchdog is fed)",
           "e2e: control", _never_applies),
    *_both("states-last-cycle", "state frames carry the cycle before their SYNC's", "sync:",
           _states_of_last_cycle),
    *_both("status-counter-slips", "every seventh status frame repeats its counter",
           "e2e: the node's own frames", _status_counter_slips),
    *_both("ctrl-crc-unchecked", "NODE_CTRL with any CRC obeyed", "e2e: NODE_CTRL with a bad CRC",
           _ctrl_no_crc),
    Mutant("obeys-other-target", "actuator", "obeys requests for the handle",
           "lifecycle: a request for HANDLE", _targets(A, "other")),
    Mutant("handle-obeys-other-target", "handle", "obeys requests for the actuator",
           "lifecycle: a request for ACTUATOR", _targets(H, "other")),
    *_both("ignores-all", "ignores requests for ALL", "lifecycle: a request for ALL",
           lambda b: _targets(b, "all")),
    *_both("unknown-target-obeyed", "a Target outside the table taken as its own",
           "lifecycle: a Target", lambda b: _targets(b, "unknown")),
    *_both("identity-after-status", "at boot the identity frame after the first status frame",
           "boot: the identity frame", _identity_after_status),
    *_both("identity-twice-at-boot", "the identity frame at boot and again on the first SYNC",
           "boot: the identity frame", _identity_twice),
    *_both("boot-stays-boot", "stays in BOOT until a request", "boot: DISABLED by itself", _boot_stays_boot),
    *_both("boot-tracks", "set points applied in the first 20 periods after boot", "boot: DISABLED by itself",
           _boot_tracks),
    *_both("heartbeat-missing", "no status frame while no SYNC comes", "status: idle heartbeat",
           _heartbeat_missing),
    *_both("heartbeat-drifts", "the idle heartbeat timed from the last beat, not on a fixed grid",
           "status: idle heartbeat", _heartbeat_drifts),
    *_both("sync-supervision-off", "no SYNC supervision (an ENABLED node stays ENABLED without SYNC)",
           "sync supervision:", lambda b: _sync_supervision(b, 0)),
    Mutant("late-keeps-sequence", "actuator", "set points 1 cycle late never move the counter sequence (SHOULD)",
           "e2e: JOINT_CMD frames 1 cycle late", _e2e_mutant(A, _LateKeepsSequence)),
    Mutant("handle-late-keeps-sequence", "handle", "set points 1 cycle late never move the counter sequence "
           "(SHOULD)", "e2e: HANDLE_CMD frames 1 cycle late", _e2e_mutant(H, _LateKeepsSequence)),
    Mutant("mechanism-limit-faults", "actuator", "KSet/BSet beyond the mechanism taken for out of range (SHOULD)",
           "range: KSet and BSet beyond the mechanism", MechanismLimitFaults),
    *_both("sync-lost-status-late", "SYNC supervision's FAULT status left to the next idle heartbeat",
           "sync supervision: the FAULT's status at once", _sync_lost_status_late),
    *_both("sequences-kept", "the counter sequences kept when SYNC stops (a new master's first SYNCs refused)",
           "e2e: after the SYNC timeout, a new master's", _sequences_kept),
    *_both("sync-timeout-long", "SYNC supervision at three times the SYNC timeout", "sync supervision:",
           lambda b: _sync_supervision(b, 3)),
    Mutant("lost-frame-refused", "actuator", "a counter step of 2 (one frame lost) refused",
           "e2e: JOINT_CMD with a counter step of 2", _e2e_mutant(A, _NoLoss)),
    Mutant("handle-lost-frame-refused", "handle", "a counter step of 2 (one frame lost) refused",
           "e2e: HANDLE_CMD with a counter step of 2", _e2e_mutant(H, _NoLoss)),
    *_both("stale-no-anomaly", "set points of another SYNC cycle refused, never counted as anomalies",
           "e2e: set points 256 periods late", lambda b: _e2e_mutant(b, _StaleHarmless)),
    *_both("ahead-no-anomaly", "set points of a cycle not yet begun refused, never counted as anomalies",
           "e2e: set points of a cycle not yet begun", lambda b: _e2e_mutant(b, _AheadHarmless)),
    *_both("watchdog-signed-gap", "the watchdog waits while SYNC's Cycle is behind the last set point's",
           "watchdog: fires when SYNC's Cycle goes backwards", _watchdog_signed),
    *_both("ctrl-counter-unchecked", "NODE_CTRL with any counter obeyed (a replay too)",
           "e2e: a replayed NODE_CTRL", _ctrl_no_counter),
    *_both("sync-crc-unchecked", "SYNC with any CRC taken", "e2e: a SYNC with a bad CRC", _sync_no_crc),
    Mutant("identify-other-target", "actuator", "answers an IDENTIFY for the handle",
           "lifecycle: a request for HANDLE", _identify_any(A)),
    Mutant("handle-identify-other-target", "handle", "answers an IDENTIFY for the actuator",
           "lifecycle: a request for ACTUATOR", _identify_any(H)),
    *_cells(A, "", skip=((NodeState.DISABLED, NodeCommand.ENABLE), (NodeState.FAULT, NodeCommand.FAULT_RESET))),
    *_cells(H, "handle-"),
)

BY_NAME = {m.name: m for m in MUTANTS}
