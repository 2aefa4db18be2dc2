"""What every simulated node shares with real firmware: lifecycle, SYNC, watchdog.

A node starts ``DISABLED``. Requests (``NODE_CTRL``, addressed to the node
or to ALL) move it::

    DISABLED --CONFIGURE--> READY --ENABLE--> ENABLED
    READY, ENABLED --DISABLE--> DISABLED
    any --fault--> FAULT --FAULT_RESET--> DISABLED

A request that does not apply in the current state is ignored and counted
(``rejected_requests``). The status frame goes out every 10 ms and at once
on every state change.

Identity: the node announces the protocol it implements (its identity frame,
:mod:`dyrac.dbc.identity`) once when it is built (its boot) and on every
``IDENTIFY`` request, in any state, without changing state.

Set points outside the range the DBC gives their signal are never applied:
an ENABLED node that receives one goes to ``FAULT`` with ``SETPOINT_LIMIT``
(a master that sends what the DBC forbids is broken; the safe state follows).

Time is the SYNC tick: on each valid SYNC the node samples its state, sends
it, then advances its physics by one period (:meth:`on_sync`). The
set-point watchdog counts SYNC periods: in ``ENABLED``, no valid set point
for ``watchdog_timeout`` seconds -> ``FAULT`` with ``SETPOINT_TIMEOUT``, on the
first SYNC at least that long after the period in which the last valid set
point arrived (so the safe state comes no later than the timeout after it).

A node whose SYNC stops cannot count periods: what is left is its own clock,
which whoever serves the node passes to :meth:`tick` (the stand-alone runner
its monotonic wall clock, the conformance harness a simulated one). From it
come SYNC supervision (an ENABLED node without SYNC for ``sync_timeout`` goes
to FAULT with ``SYNC_LOST``, NODE-SYNC-3) and the idle heartbeat (the status
frame every ``idle_heartbeat`` from the moment the SYNC timeout expires, on a
fixed grid, NODE-ST-4). At that moment the node also forgets the counter sequences
of what it receives (NODE-E2E-9): the master is gone, and the next one's first
SYNC and first request are taken, as after a boot.
"""

from __future__ import annotations

import math

import can

from dyrac.dbc import Fault, MessageCodec, NodeCommand, NodeState, NodeTarget, Protocol
from dyrac.hal.endpoint import Endpoint, RxFrame
from dyrac.hal.events import SafetyLog

_TRANSITIONS = {
    (NodeState.DISABLED, NodeCommand.CONFIGURE): NodeState.READY,
    (NodeState.READY, NodeCommand.ENABLE): NodeState.ENABLED,
    (NodeState.READY, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.ENABLED, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.FAULT, NodeCommand.FAULT_RESET): NodeState.DISABLED,
}


#: the enabled state as a module constant: the 1 kHz path compares with it (an Enum class's
#: attribute is looked up through the class's metaclass each time)
ENABLED = NodeState.ENABLED

FIRMWARE_VERSION = 1  #: the simulated nodes' own version number (identity frame)
SYNC_TIMEOUT = 0.010  #: s of its own clock without SYNC before a node counts SYNC as lost (NODE-SYNC-3)


def out_of_range(rx: RxFrame) -> bool:
    """Whether a valid frame carries a value outside its signal's DBC range (half an LSB slack)."""
    for v, s in zip(rx.values, rx.codec.signals):
        if v < s.minimum - s.scale / 2 or v > s.maximum + s.scale / 2:
            return True
    return False


class _OwnClock:
    """A node's own clock's state (:meth:`SimNode.tick`)."""

    __slots__ = ("sync_timeout", "idle_heartbeat", "syncs", "last_sync", "next_beat")

    def __init__(self, sync_timeout: float, idle_heartbeat: float) -> None:
        self.sync_timeout = sync_timeout  #: s without SYNC -> SYNC lost
        self.idle_heartbeat = idle_heartbeat  #: s between status frames without SYNC
        self.syncs = 0  #: the node's SYNC count at the last tick
        self.last_sync: float | None = None  #: own clock at the last SYNC (or at power-on)
        self.next_beat: float | None = None


class SimNode:
    """Base of the simulated nodes. Subclasses implement :meth:`sample` and :meth:`advance`."""

    target: NodeTarget

    def __init__(self, endpoint: Endpoint, protocol: Protocol, status: MessageCodec,
                 period: float, watchdog_timeout: float, events: SafetyLog | None = None,
                 identity: MessageCodec | None = None) -> None:
        if watchdog_timeout < 2 * period:
            raise ValueError("watchdog_timeout must be at least two periods")
        self.endpoint = endpoint
        self.events = events
        self.protocol = protocol
        self.period = period
        self.watchdog_cycles = max(1, math.ceil(watchdog_timeout / period - 1e-9))
        self.state = NodeState.DISABLED
        self.faults = Fault(0)
        self.cycle = -1  #: last SYNC cycle number
        self.t = 0.0  #: bench time of the last SYNC, s
        self.rejected_requests = 0
        self.transitions: list[tuple[float, NodeState, Fault]] = []
        self._tx_status = endpoint.transmitter(status)
        self._status_every = max(1, round((status.cycle_time_s or 0.01) / period))
        self._last_setpoint_cycle = -1
        # the own clock (:meth:`tick`): SYNC supervision and the idle heartbeat, in one object
        self._own = _OwnClock(SYNC_TIMEOUT, status.cycle_time_s or 0.01)
        self.syncs = 0  #: valid SYNC frames received
        endpoint.receiver(protocol.SYNC, self._on_sync)
        endpoint.receiver(protocol.NODE_CTRL, self._on_ctrl)
        self._tx_identity = endpoint.transmitter(identity) if identity is not None else None
        self.send_identity()  # at boot

    # the node's attributes are kept few (tests/test_hot_objects.py): what only the own clock
    # or a conformance mutant needs is reached through these
    @property
    def sync_timeout(self) -> float:
        """s of the own clock without SYNC -> SYNC lost (NODE-SYNC-3)."""
        return self._own.sync_timeout

    @sync_timeout.setter
    def sync_timeout(self, value: float) -> None:
        self._own.sync_timeout = value

    @property
    def idle_heartbeat(self) -> float:
        """s between status frames without SYNC (NODE-ST-4)."""
        return self._own.idle_heartbeat

    @idle_heartbeat.setter
    def idle_heartbeat(self, value: float) -> None:
        self._own.idle_heartbeat = value

    @property
    def _rx_ctrl(self) -> RxFrame:
        """The NODE_CTRL receiver."""
        codec = self.protocol.NODE_CTRL
        return next(rx for rx in self.endpoint.receivers() if rx.codec is codec)

    def identity_values(self) -> tuple[int, int, int, int]:
        """(ProtocolMajor, ProtocolMinor, DbcHash, FirmwareVersion) this node announces."""
        ident = self.protocol.identity
        return ident.major, ident.minor, ident.dbc_hash, FIRMWARE_VERSION

    def in_range(self, rx: RxFrame) -> bool:
        """Whether a set-point frame's values lie within their DBC ranges."""
        return not out_of_range(rx)

    def send_identity(self) -> None:
        if self._tx_identity is not None:
            self.endpoint.send((self._tx_identity.message(*self.identity_values()),))

    # -- lifecycle -----------------------------------------------------------------
    def _on_ctrl(self, rx: RxFrame) -> None:
        target, command = rx.values
        if target not in (NodeTarget.ALL, self.target):
            return
        try:
            command = NodeCommand(command)
        except ValueError:
            self.rejected_requests += 1
            return
        if command == NodeCommand.IDENTIFY:
            self.send_identity()
            return
        new = _TRANSITIONS.get((self.state, command))
        if new is None:
            if command != NodeCommand.NONE:
                self.rejected_requests += 1
            return
        if command == NodeCommand.FAULT_RESET:
            self.faults = Fault(0)
        self._enter(new)

    def _enter(self, state: NodeState) -> None:
        old = self.state
        self.state = state
        if state == NodeState.ENABLED:
            self._last_setpoint_cycle = self.cycle  # the watchdog starts now
            self.endpoint.clear_anomalies()  # and a fresh anomaly window
            self.endpoint.set_late_cycles(self.watchdog_cycles)  # late within it: only missing
        self.on_state_change(old, state)
        self.transitions.append((self.t, state, self.faults))
        if state == NodeState.FAULT and self.events is not None:
            self.events.add("safe_state", self.target.name.lower(),
                            f"FAULT ({self.faults.describe()})", self.t)
        self.endpoint.send((self._status_message(),))

    def fault(self, bits: Fault) -> None:
        """Enter (or stay in) FAULT with ``bits`` added; the safe state follows."""
        self.faults |= bits
        if self.state != NodeState.FAULT:
            self._enter(NodeState.FAULT)

    def sync_lost(self) -> None:
        """SYNC stopped (the own clock, :meth:`tick`): ENABLED -> FAULT with SYNC_LOST."""
        if self.state == NodeState.ENABLED:
            self.fault(Fault.SYNC_LOST)
            self.on_sync_lost()

    def setpoint_received(self, cycle: int | None = None) -> None:
        """Feed the watchdog: a valid set point arrived (in SYNC period ``cycle``)."""
        self._last_setpoint_cycle = self.cycle if cycle is None else cycle

    def send_status(self) -> None:
        """Send the status frame now (the idle heartbeat)."""
        self.endpoint.send((self._status_message(),))

    # -- the own clock -------------------------------------------------------------
    def tick(self, now: float) -> None:
        """The node's own clock reads ``now`` (s, monotonic), after the frames up to now were taken.

        Without SYNC for ``sync_timeout`` (counted from the last SYNC, or from the first tick
        when none came yet): :meth:`sync_lost` and :meth:`forget_master`, and the status frame
        at once and then every ``idle_heartbeat``, on the grid that starts when the timeout
        expired (a late beat does not move the next ones; beats a stalled clock missed are
        skipped, not sent in a burst).
        A SYNC ends it; the next loss starts a new grid.
        """
        own = self._own
        if own.last_sync is None:
            own.last_sync = now  # powered on: the clock starts
        if self.syncs != own.syncs:
            own.syncs = self.syncs
            own.last_sync, own.next_beat = now, None
            return
        if now - own.last_sync < own.sync_timeout - 1e-9:
            return
        self.sync_lost()
        if own.next_beat is None:
            own.next_beat = own.last_sync + own.sync_timeout
            self.forget_master()
        if now >= own.next_beat - 1e-9:
            self.send_status()
            hb = own.idle_heartbeat
            own.next_beat += hb * (math.floor((now - own.next_beat) / hb + 1e-9) + 1)

    def forget_master(self) -> None:
        """The SYNC timeout expired (:meth:`tick`): forget the counter sequences of every message
        received, as a boot does, so the next master's first frames start new ones (NODE-E2E-9).
        A master that runs sends SYNC every period: this never happens while one does."""
        self.endpoint.forget_sequences()

    def _status_message(self) -> can.Message:
        return self._tx_status.message(int(self.state), int(self.faults))

    # -- the tick ------------------------------------------------------------------
    def _on_sync(self, rx: RxFrame) -> None:
        cycle = rx.values[0]
        self.cycle = cycle
        self.syncs += 1
        self.endpoint.set_cycle(cycle)  # set points fresh from now on carry this cycle, as the states
        self.t = cycle * self.period
        if self.state == ENABLED and self.endpoint.tripped is not None:
            self.fault(Fault.E2E_ERROR)  # repeated E2E anomalies (the endpoint logged which)
        if self.state == ENABLED:
            gap = self.watchdog_gap(cycle)
            if gap == 2 and self.events is not None:  # the first period without a set point
                self.events.add("detected", self.target.name.lower(),
                                "NO_NEW_DATA: set point", self.t)
            if gap >= self.watchdog_cycles:
                self.fault(Fault.SETPOINT_TIMEOUT)
        out = self.sample()
        if cycle % self._status_every == 0:
            out.append(self._status_message())
        self.endpoint.send(out)
        self.advance()

    def watchdog_gap(self, cycle: int) -> int:
        """Periods since the last valid set point: ``Cycle`` - c modulo 2**32 (NODE-WD-1), so a
        SYNC whose cycle went backwards counts as far beyond the watchdog, never as recent."""
        return (cycle - self._last_setpoint_cycle) & 0xFFFFFFFF

    # -- for subclasses ------------------------------------------------------------
    def sample(self) -> list[can.Message]:
        """State frames for the SYNC just received."""
        raise NotImplementedError

    def advance(self) -> None:
        """Advance the physics by one period."""
        raise NotImplementedError

    def on_state_change(self, old: NodeState, new: NodeState) -> None:
        """Hook: apply the behaviour of the new state (safe state on FAULT)."""

    def on_sync_lost(self) -> None:
        """Hook: without SYNC, emit what the node must still tell (its safe state)."""
