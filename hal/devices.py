"""The loop's view of the bench devices: typed states in SI units, commands, lifecycle.

The same classes drive the real handle and the real Dyrac ECU on the bench
and the simulated nodes of :mod:`dyrac.sim_ecu`: they only see frames.

* :class:`HandleDevice`: the haptic handle (one motor, one encoder).
* :class:`DyracActuator`: the Dyrac VIA (joint position motor and
  stiffness motor) and, in simulation, its environment.
* :class:`BenchMaster`: the loop's own node: SYNC, heartbeat, lifecycle
  requests (``NODE_CTRL``), and the device proxies above.

The cycle is read / update / write, in the loop's vocabulary:
:meth:`BenchMaster.read` returns a :class:`Reading` (typed
:class:`Measurements`, the cyclic inputs that did not arrive, the node
status changes) and :meth:`BenchMaster.write` takes the cycle's
:class:`Commands`, a plain value. Frames, codecs and E2E counters stay in
this layer: the missing inputs are counted as ``NO_NEW_DATA`` here, and the
``*_command`` methods that turn values into :class:`can.Message` objects
(without sending them) are used by :meth:`BenchMaster.write` alone. Lifecycle calls (``configure``, ``enable``, ``disable``,
``fault_reset``) queue a request; the master sends queued requests no
faster than the DBC's ``GenMsgDelayTime`` allows, and the node's status
frame tells when the transition happened. :meth:`BenchMaster.identify` asks
every node for its protocol identity (``IDENTIFY``) before a run; each
device's ``identity`` holds what it announced.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import NamedTuple

import can

from dyrac.dbc import Fault, NodeCommand, NodeState, NodeTarget, Protocol
from dyrac.dbc.e2e import E2EStatus
from dyrac.dbc.identity import ProtocolIdentity

from .endpoint import Endpoint, RxFrame, TxFrame

_new = tuple.__new__  # builds a NamedTuple from a tuple without argument parsing (1 kHz path)


class HandleState(NamedTuple):
    position: float  #: rad
    velocity: float  #: rad/s
    torque: float  #: N m, motor torque actually applied


class JointState(NamedTuple):
    motor_position: float  #: rad, joint motor actual position
    tool_position: float  #: rad, end effector
    tool_velocity: float  #: rad/s, end effector
    spring_torque: float  #: N m, elastic element torque on the end effector


class StiffnessState(NamedTuple):
    stiffness: float  #: N m/rad
    damping: float  #: N m s/rad


class NodeStatus(NamedTuple):
    state: NodeState
    faults: Fault

    def text(self, compact: bool = False) -> str:
        """``ENABLED (no faults)``, ``FAULT (WATCHDOG|LIMIT)``: the one way a status is written.

        ``compact`` leaves out ``(no faults)`` (a state timeline: ``ENABLED``).
        """
        return status_text(self.state, self.faults, compact)


def status_text(state: int, faults: int, compact: bool = False) -> str:
    """A node's state and faults as text, from raw frame values too (an unknown state is a number).

    The one formatting of a node's status: the run summary, the loop's halt
    reasons, telemetry's state timeline and the passive monitor use it.
    """
    try:
        name = NodeState(state).name
    except ValueError:
        name = f"state {state}"
    if compact and not faults:
        return name
    known = sum(int(f) for f in Fault)
    text = Fault(int(faults) & known).describe()
    if int(faults) & ~known:  # bits this DBC does not name
        extra = f"0x{int(faults) & ~known:X}"
        text = extra if text == "no faults" else f"{text}|{extra}"
    return f"{name} ({text})"


def node_status(state: int, faults: int) -> NodeStatus:
    """A status from a frame's raw values (an unknown state number is kept as BOOT-like text)."""
    return NodeStatus(NodeState(state), Fault(faults))


class Measurements(NamedTuple):
    """Everything the loop measures in one cycle, SI units, as decoded from the state frames.

    The fields are HANDLE_STATE's, JOINT_STATE's and STIFF_STATE's signals in
    DBC order, so a reading is the three frames' values side by side.
    """

    handle_pos: float  #: rad
    handle_vel: float  #: rad/s
    handle_torque: float  #: N m, applied by the handle's motor
    motor_pos: float  #: rad, joint motor
    tool_pos: float  #: rad, end effector
    tool_vel: float  #: rad/s, end effector
    spring_torque: float  #: N m, elastic element torque on the end effector
    k: float  #: N m/rad, actual stiffness
    b: float  #: N m s/rad, actual damping


class Commands(NamedTuple):
    """One cycle's commands to the devices (values; :meth:`BenchMaster.write` sends them)."""

    handle_torque: float  #: N m
    joint_pos_set: float  #: rad
    k_set: float  #: N m/rad
    b_set: float  #: N m s/rad


class NodeChange(NamedTuple):
    """A node whose reported status changed in this cycle's read."""

    node: str  #: ``actuator`` or ``handle``
    status: NodeStatus


class Reading(NamedTuple):
    """What :meth:`BenchMaster.read` returns for one cycle."""

    measurements: Measurements  #: newest valid values (the last good ones for a missing input)
    missing: tuple[str, ...]  #: names of the cyclic inputs that did not arrive (usually empty)
    changes: tuple[NodeChange, ...]  #: status changes seen in this read (usually empty)


_UNKNOWN = NodeStatus(NodeState.BOOT, Fault(0))


class NodeIdentity(NamedTuple):
    """What a node announced in its identity frame."""

    protocol: ProtocolIdentity
    firmware_version: int


class RemoteNode:
    """Lifecycle of a node seen through its status frame; its identity through its identity frame."""

    target: NodeTarget
    name: str

    def __init__(self, master: "BenchMaster", status: RxFrame, identity: RxFrame) -> None:
        self._master = master
        self._status = status
        self.rx_identity = identity
        self._seen_updates = 0
        self._last: NodeStatus | None = None
        self.cyclic: tuple[RxFrame, ...] = ()  #: the inputs it sends on every SYNC
        self.silent = False  #: lockstep over a bus: it did not answer the last SYNC (BenchMaster.read)
        self._heard = 0  #: frames of its cyclic inputs received, valid or not, when last looked at
        self._told_silent = False  #: its silence is logged (until it is heard again)

    def answers_heard(self) -> int:
        """Frames of this node's cyclic inputs received so far, valid or refused."""
        return sum(rx.received for rx in self.cyclic)

    @property
    def identity(self) -> NodeIdentity | None:
        """The last identity the node announced (None before its first identity frame)."""
        if not self.rx_identity.updates:
            return None
        major, minor, dbc_hash, fw = self.rx_identity.values
        return NodeIdentity(ProtocolIdentity(int(major), int(minor), int(dbc_hash)), int(fw))

    @property
    def status(self) -> NodeStatus:
        """Last valid status (``BOOT`` until the first heartbeat)."""
        if not self._status.updates:
            return _UNKNOWN
        state, faults = self._status.values
        return node_status(state, faults)

    @property
    def status_updates(self) -> int:
        return self._status.updates

    def text(self) -> str:
        """``actuator ENABLED (no faults)``."""
        return f"{self.name} {self.status.text()}"

    def _changed(self) -> NodeStatus | None:
        """The new status if a status frame since the last call changed it."""
        n = self._status.updates
        if n == self._seen_updates:
            return None
        self._seen_updates = n
        if not n:  # nothing heard yet: no status to report
            return None
        st = self.status
        if st == self._last:
            return None
        self._last = st
        return st

    def configure(self) -> None:
        self._master.request(self.target, NodeCommand.CONFIGURE)

    def enable(self) -> None:
        self._master.request(self.target, NodeCommand.ENABLE)

    def disable(self) -> None:
        self._master.request(self.target, NodeCommand.DISABLE)

    def fault_reset(self) -> None:
        self._master.request(self.target, NodeCommand.FAULT_RESET)


class HandleDevice(RemoteNode):
    """The haptic handle device."""

    target = NodeTarget.HANDLE
    name = "handle"

    def __init__(self, master: "BenchMaster", protocol: Protocol) -> None:
        ep = master.endpoint
        super().__init__(master, ep.receiver(protocol.HANDLE_STATUS),
                         ep.receiver(protocol.HANDLE_IDENTITY))
        self.rx_state = ep.receiver(protocol.HANDLE_STATE)
        self._tx_cmd = ep.transmitter(protocol.HANDLE_CMD)
        self.cyclic = (self.rx_state,)
        master.cyclic_inputs.append(self.rx_state)

    @property
    def state(self) -> HandleState:
        """Newest valid state (zeros before the first frame)."""
        return HandleState(*self.rx_state.values)

    def torque_command(self, torque: float) -> can.Message:
        """Motor torque command in N m (saturated at the DBC range)."""
        return self._tx_cmd.message(torque)


class DyracActuator(RemoteNode):
    """The Dyrac variable impedance actuator: joint motor and stiffness motor."""

    target = NodeTarget.ACTUATOR
    name = "actuator"

    def __init__(self, master: "BenchMaster", protocol: Protocol) -> None:
        ep = master.endpoint
        super().__init__(master, ep.receiver(protocol.ACTUATOR_STATUS),
                         ep.receiver(protocol.ACTUATOR_IDENTITY))
        self.rx_joint = ep.receiver(protocol.JOINT_STATE)
        self.rx_stiffness = ep.receiver(protocol.STIFF_STATE)
        self._tx_joint = ep.transmitter(protocol.JOINT_CMD)
        self._tx_stiffness = ep.transmitter(protocol.STIFF_CMD)
        self._tx_env = ep.transmitter(protocol.ENV_CFG)
        self.cyclic = (self.rx_joint, self.rx_stiffness)
        master.cyclic_inputs += [self.rx_joint, self.rx_stiffness]

    @property
    def joint(self) -> JointState:
        return JointState(*self.rx_joint.values)

    @property
    def stiffness(self) -> StiffnessState:
        return StiffnessState(*self.rx_stiffness.values)

    def position_command(self, position: float) -> can.Message:
        """Joint motor position set point in rad."""
        return self._tx_joint.message(position)

    def impedance_command(self, stiffness: float, damping: float) -> can.Message:
        """Elastic element set points: N m/rad and N m s/rad."""
        return self._tx_stiffness.message(stiffness, damping)

    def environment_command(self, wall_position: float, wall_enabled: bool) -> can.Message:
        """Simulation only: a one-sided wall at ``wall_position`` rad, or free air."""
        return self._tx_env.message(wall_position, 1 if wall_enabled else 0)


#: s: the most one look at the clock adds to a node's silence in a lockstep read (the reads
#: poll every 50 ms; a larger jump is the machine, not the node, stopped)
_QUIET_STEP_MAX = 0.25


class BenchMaster:
    """The loop's node on the bus and the devices it drives.

    :param endpoint: the loop's endpoint on the bench bus.
    :param protocol: the compiled DBC.
    :param period: cycle period in s (the DBC's SYNC cycle time by default).
    """

    def __init__(self, endpoint: Endpoint, protocol: Protocol, period: float | None = None) -> None:
        self.endpoint = endpoint
        self.protocol = protocol
        self.period = period if period is not None else (protocol.SYNC.cycle_time_s or 0.001)
        self.cyclic_inputs: list[RxFrame] = []
        self._tx_sync: TxFrame = endpoint.transmitter(protocol.SYNC)
        self._tx_status: TxFrame = endpoint.transmitter(protocol.MASTER_STATUS)
        self._tx_ctrl: TxFrame = endpoint.transmitter(protocol.NODE_CTRL)
        self.handle = HandleDevice(self, protocol)
        self.actuator = DyracActuator(self, protocol)
        self.state = NodeState.DISABLED
        self.faults = Fault(0)
        self.cycle = 0  #: the cycle in progress (last SYNC sent)
        self._requests: deque[tuple[NodeTarget, NodeCommand]] = deque()
        self._status_every = self._cycles(protocol.MASTER_STATUS.cycle_time_s)
        self._ctrl_gap = self._cycles(protocol.NODE_CTRL.min_interval_s)
        self._env_every = self._cycles(protocol.ENV_CFG.cycle_time_s)
        self._writes = 0
        self._last_ctrl_write = -(10**9)
        self._env = (0.0, False)
        self._env_due = True
        self._seen: list[int] = []
        self.nodes: tuple[RemoteNode, ...] = (self.actuator, self.handle)
        #: per node, its cyclic inputs with their places in cyclic_inputs (the lockstep wait)
        self._owed = tuple((node, tuple((self.cyclic_inputs.index(rx), rx) for rx in node.cyclic))
                           for node in self.nodes)
        self._miss_runs = [0] * len(self.cyclic_inputs)  #: consecutive misses per cyclic input
        self.missing_run = 0  #: the longest current run of misses of any cyclic input
        # the receivers and senders the cycle uses, bound once (1 kHz path); one attribute each
        # for the three, so the master keeps few attributes (tests/test_hot_objects.py)
        self._rx_hjk = (self.handle.rx_state, self.actuator.rx_joint, self.actuator.rx_stiffness)
        self._tx_hqkb = (self.handle._tx_cmd.message, self.actuator._tx_joint.message,
                         self.actuator._tx_stiffness.message)

    def _cycles(self, seconds: float | None) -> int:
        return max(1, math.ceil((seconds or self.period) / self.period - 1e-9))

    # -- lifecycle -----------------------------------------------------------------
    def request(self, target: NodeTarget, command: NodeCommand) -> None:
        """Queue a lifecycle request (sent in a later :meth:`write`)."""
        self._requests.append((target, command))

    def identify(self, timeout: float = 0.3, retry: float = 0.025) -> dict[str, NodeIdentity | None]:
        """Ask every node for its identity (``IDENTIFY``) and wait up to ``timeout`` s of wall time.

        Used before a run, outside the cycle. The request is repeated every
        ``retry`` s until both nodes answered: a node that heard another master
        takes this one's ``NODE_CTRL`` counter only after three frames in
        sequence. Returns the identity per node name, None for a node that
        stayed silent (absent, or firmware older than the identity frame).
        """
        nodes = {"actuator": self.actuator, "handle": self.handle}
        seen = {name: n.rx_identity.updates for name, n in nodes.items()}
        ep = self.endpoint
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                ep.poll(0.0)  # answers queued while this process was not running count too
            if all(n.rx_identity.updates > seen[name] for name, n in nodes.items()) or now >= deadline:
                break
            if now >= next_send:
                ep.send((self._tx_ctrl.message(int(NodeTarget.ALL), int(NodeCommand.IDENTIFY)),))
                next_send = now + max(retry, self.protocol.NODE_CTRL.min_interval_s or 0.0)
            ep.poll(min(0.005, max(0.0, deadline - now)))
        return {name: (n.identity if n.rx_identity.updates > seen[name] else None)
                for name, n in nodes.items()}

    def set_environment(self, wall_position: float, wall_enabled: bool) -> None:
        """Simulation only: the wall the sim actuator renders (sent at once, then every 100 ms)."""
        self._env = (float(wall_position), bool(wall_enabled))
        self._env_due = True

    # -- the cycle -----------------------------------------------------------------
    def begin(self) -> None:
        """Start a run: the next status frame of each node is reported as a change."""
        for node in self.nodes:
            node._last = None
            node._seen_updates = -1
            node.silent = node._told_silent = False
        for i in range(len(self._miss_runs)):
            self._miss_runs[i] = 0
        self.missing_run = 0
        self.endpoint.clear_anomalies()

    def sync(self, cycle: int) -> None:
        """Start cycle ``cycle``: send SYNC; every node samples on it."""
        self.cycle = cycle
        self._seen = [rx.updates for rx in self.cyclic_inputs]
        self.endpoint.set_cycle(cycle)  # this cycle's states are fresh, its set points carry it
        self.endpoint.send((self._tx_sync.message(cycle & 0xFFFFFFFF),))

    def _all_fresh(self) -> bool:
        for rx, seen in zip(self.cyclic_inputs, self._seen):
            if rx.updates == seen:
                return False
        return True

    def read(self, cycle: int, timeout: float = 0.0, node_timeout: float = 0.0,
             wait_silent: bool = True) -> Reading:
        """Cycle ``cycle``'s inputs: take frames until every cyclic input is fresh or ``timeout`` s pass.

        With ``node_timeout`` > 0 (lockstep over a bus) there is no deadline:
        the read waits for every input as long as it takes, so what the loop
        reads never depends on how loaded the machine is. A node that is
        gone is told apart by a rule of its own (:meth:`_wait_for_answers`):
        it sent none of its cyclic inputs' frames for ``node_timeout`` s of
        wall time (a jump of the clock, the machine stopped, counts as
        ``_QUIET_STEP_MAX`` at most). Every read gives every node that long again (a node may
        leave a SYNC or two unanswered: the first ones of a new loop, whose
        counter it adopts at the third frame), unless ``wait_silent`` is
        false (a run that is halting): then a node found
        :attr:`RemoteNode.silent` is not waited for until a frame of it arrives.

        Inputs that did not arrive keep their last valid values; they are
        counted as ``NO_NEW_DATA`` and, where a run of misses starts, logged
        as a ``detected`` safety event. :attr:`missing_run` is the longest run
        of consecutive misses of any input (:meth:`stale_inputs` names them).
        """
        ep = self.endpoint
        if node_timeout > 0:
            # what has arrived before this cycle's frames (no frame is taken between SYNC and here)
            before = [rx.received for rx in self.cyclic_inputs]
            ep.poll(0.0)
            fresh = self._all_fresh() or self._wait_for_answers(cycle, node_timeout, before, wait_silent)
        else:
            ep.poll(0.0)
            fresh = self._all_fresh()
        if not fresh and timeout > 0:
            deadline = time.monotonic() + timeout
            while not fresh:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                ep.poll(remaining)
                fresh = self._all_fresh()
        # the decoded tuples side by side are the fields: no per-signal work (1 kHz path)
        rx_h, rx_j, rx_k = self._rx_hjk
        meas = _new(Measurements, rx_h.values + rx_j.values + rx_k.values)
        missing = () if fresh and not self.missing_run else self._account(cycle)
        changes: tuple[NodeChange, ...] = ()
        for node in self.nodes:
            if node._status.updates != node._seen_updates:
                st = node._changed()
                if st is not None:
                    changes = changes + (_new(NodeChange, (node.name, st)),)
        return _new(Reading, (meas, missing, changes))

    def _wait_for_answers(self, cycle: int, node_timeout: float, before: list[int],
                          wait_silent: bool) -> bool:
        """Lockstep over a bus: take frames until each cyclic input's frame of this cycle is in.

        No deadline: an input is waited for until a frame of it arrives (valid, or
        refused: then it is missing), as long as its node is heard from: a frame of
        any of its cyclic inputs within ``node_timeout`` s of the read's start or of
        the node's previous frame. A node quiet for that long is silent (a
        ``detected`` event, once until it is heard again). Returns whether every
        input is fresh.
        """
        ep = self.endpoint
        last = time.monotonic()
        for node in self.nodes:
            heard = node.answers_heard()
            if heard != node._heard:
                node._heard, node._told_silent = heard, False
                node.silent = False
            elif wait_silent:
                node.silent = False
        quiet = dict.fromkeys(self.nodes, 0.0)  # s of waiting since the node was last heard
        drained = False  # the socket was emptied after a node's time was up
        while True:
            owing = [node for node, inputs in self._owed
                     if not node.silent and any(rx.received == before[i] for i, rx in inputs)]
            if not owing:
                return self._all_fresh()
            now = time.monotonic()
            # a jump of the clock larger than a poll is this machine stopped (every process on
            # it, the node's too): it counts as one short step, so a stall is never a silence
            step = min(now - last, _QUIET_STEP_MAX)
            last = now
            wait = 0.05  # s: look at the clock at least this often
            expired = False
            for node in owing:
                heard = node.answers_heard()
                if heard != node._heard:
                    node._heard, node._told_silent = heard, False
                    quiet[node] = 0.0
                else:
                    quiet[node] += step
                left = node_timeout - quiet[node]
                if left > 0:
                    wait = min(wait, left)
                    continue
                if not drained:
                    # what the node sent while this process was not running is queued, unread:
                    # take it before judging
                    expired = True
                    continue
                node.silent = True
                if not node._told_silent and ep.events is not None:
                    node._told_silent = True
                    ep.events.add("detected", ep.name, f"{node.name} silent: no answer to SYNC for "
                                  f"{node_timeout:g} s", cycle * self.period)
            if expired:
                drained = True
                ep.poll(0.0)
                continue
            drained = False
            if not all(node.silent for node in owing):
                ep.poll(wait)

    def _account(self, cycle: int) -> tuple[str, ...]:
        """Count this cycle's missing inputs (NO_NEW_DATA, runs of misses, first-miss events)."""
        seen = self._seen
        runs = self._miss_runs
        names = []
        for i, rx in enumerate(self.cyclic_inputs):
            if rx.updates == seen[i]:
                rx.e2e.counts[E2EStatus.NO_NEW_DATA] += 1
                if not runs[i] and self.endpoint.events is not None:
                    self.endpoint.events.add("detected", self.endpoint.name,
                                             f"NO_NEW_DATA: {rx.codec.name}", cycle * self.period)
                runs[i] += 1
                names.append(rx.codec.name)
            else:
                runs[i] = 0
        self.missing_run = max(runs)
        return tuple(names)

    def stale_inputs(self) -> tuple[str, ...]:
        """The inputs missing for :attr:`missing_run` cycles in a row."""
        run = self.missing_run
        return tuple(rx.codec.name for rx, n in zip(self.cyclic_inputs, self._miss_runs)
                     if n == run and run)

    def missing(self) -> tuple[RxFrame, ...]:
        seen = self._seen
        return tuple(rx for i, rx in enumerate(self.cyclic_inputs) if rx.updates == seen[i])

    def write(self, cycle: int, commands: Commands | None) -> None:
        """Send this cycle's commands (if any), then due heartbeat, lifecycle and environment frames."""
        if commands is not None:
            tau, q, k, b = commands
            tx_h, tx_q, tx_kb = self._tx_hqkb
            out = [tx_h(tau), tx_q(q), tx_kb(k, b)]
        else:
            out = []
        self._writes += 1  # counts across runs (a new run restarts the cycle numbers)
        if self._requests and self._writes - self._last_ctrl_write >= self._ctrl_gap:
            target, command = self._requests.popleft()
            out.append(self._tx_ctrl.message(int(target), int(command)))
            self._last_ctrl_write = self._writes
        if self._env_due or cycle % self._env_every == 0:
            out.append(self.actuator.environment_command(*self._env))
            self._env_due = False
        if cycle % self._status_every == 0:
            out.append(self._tx_status.message(int(self.state), int(self.faults)))
        self.endpoint.send(out)

    @property
    def pending_requests(self) -> int:
        return len(self._requests)
