"""The loop's view of the bench devices: typed states in SI units, commands, lifecycle.

The same classes drive the real handle and the real Dyrac ECU on the bench
and the simulated nodes of :mod:`dyrac.sim_ecu`: they only see frames.

* :class:`HandleDevice`: the haptic handle (one motor, one encoder).
* :class:`DyracActuator`: the Dyrac VIA (joint position motor and
  stiffness motor) and, in simulation, its environment.
* :class:`BenchMaster`: the loop's own node: SYNC, heartbeat, lifecycle
  requests (``NODE_CTRL``), and the device proxies above.

Commands are values: ``*_command`` methods return :class:`can.Message`
objects without sending them; :meth:`BenchMaster.write` sends a cycle's
batch. Lifecycle calls (``configure``, ``enable``, ``disable``,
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
from dyrac.dbc.identity import ProtocolIdentity

from .endpoint import Endpoint, RxFrame, TxFrame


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


_UNKNOWN = NodeStatus(NodeState.BOOT, Fault(0))


class NodeIdentity(NamedTuple):
    """What a node announced in its identity frame."""

    protocol: ProtocolIdentity
    firmware_version: int


class RemoteNode:
    """Lifecycle of a node seen through its status frame; its identity through its identity frame."""

    target: NodeTarget

    def __init__(self, master: "BenchMaster", status: RxFrame, identity: RxFrame) -> None:
        self._master = master
        self._status = status
        self.rx_identity = identity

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
        return NodeStatus(NodeState(state), Fault(faults))

    @property
    def status_updates(self) -> int:
        return self._status.updates

    @property
    def rx_status(self) -> RxFrame:
        """The receiver of the node's status frame (telemetry hooks its ``handler``)."""
        return self._status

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

    def __init__(self, master: "BenchMaster", protocol: Protocol) -> None:
        ep = master.endpoint
        super().__init__(master, ep.receiver(protocol.HANDLE_STATUS),
                         ep.receiver(protocol.HANDLE_IDENTITY))
        self.rx_state = ep.receiver(protocol.HANDLE_STATE)
        self._tx_cmd = ep.transmitter(protocol.HANDLE_CMD)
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

    def __init__(self, master: "BenchMaster", protocol: Protocol) -> None:
        ep = master.endpoint
        super().__init__(master, ep.receiver(protocol.ACTUATOR_STATUS),
                         ep.receiver(protocol.ACTUATOR_IDENTITY))
        self.rx_joint = ep.receiver(protocol.JOINT_STATE)
        self.rx_stiffness = ep.receiver(protocol.STIFF_STATE)
        self._tx_joint = ep.transmitter(protocol.JOINT_CMD)
        self._tx_stiffness = ep.transmitter(protocol.STIFF_CMD)
        self._tx_env = ep.transmitter(protocol.ENV_CFG)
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
    def sync(self, cycle: int) -> None:
        """Start cycle ``cycle``: send SYNC; every node samples on it."""
        self.cycle = cycle
        self._seen = [rx.updates for rx in self.cyclic_inputs]
        self.endpoint.send((self._tx_sync.message(cycle & 0xFFFFFFFF),))

    def _all_fresh(self) -> bool:
        for rx, seen in zip(self.cyclic_inputs, self._seen):
            if rx.updates == seen:
                return False
        return True

    def read(self, timeout: float = 0.0) -> tuple[RxFrame, ...]:
        """Take frames off the bus until every cyclic input is fresh or ``timeout`` s pass.

        Returns the inputs that did not arrive this cycle (empty when all did).
        """
        ep = self.endpoint
        ep.poll(0.0)
        if self._all_fresh():
            return ()
        if timeout > 0:
            deadline = time.monotonic() + timeout
            while not self._all_fresh():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                ep.poll(remaining)
        return self.missing()

    def missing(self) -> tuple[RxFrame, ...]:
        seen = self._seen
        return tuple(rx for i, rx in enumerate(self.cyclic_inputs) if rx.updates == seen[i])

    def write(self, cycle: int, commands: list[can.Message]) -> None:
        """Send this cycle's commands, then due heartbeat, lifecycle and environment frames."""
        out = commands
        self._writes += 1  # counts across runs (a new run restarts the cycle numbers)
        if self._requests and self._writes - self._last_ctrl_write >= self._ctrl_gap:
            target, command = self._requests.popleft()
            out = out + [self._tx_ctrl.message(int(target), int(command))]
            self._last_ctrl_write = self._writes
        if self._env_due or cycle % self._env_every == 0:
            out = out + [self.actuator.environment_command(*self._env)]
            self._env_due = False
        if cycle % self._status_every == 0:
            out = out + [self._tx_status.message(int(self.state), int(self.faults))]
        self.endpoint.send(out)

    @property
    def pending_requests(self) -> int:
        return len(self._requests)
