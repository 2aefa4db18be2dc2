"""The simulated Dyrac ECU: the actuator model behind the bench's CAN frames.

Receives ``JOINT_CMD``, ``STIFF_CMD`` and (simulation only) ``ENV_CFG``;
sends ``JOINT_STATE``, ``STIFF_STATE`` on every SYNC and ``ACTUATOR_STATUS``.

Behaviour per lifecycle state:

* ``ENABLED``: the joint motor tracks the newest valid ``PosSet``, the
  stiffness motor the newest valid ``KSet``/``BSet``. Until the first valid
  set point after enabling, it holds.
* ``DISABLED``, ``READY``, ``FAULT``: the safe state. The joint motor holds
  the position it had when the state was entered (it never chases a set
  point), and the elastic element goes to the safe impedance
  (``safe_stiffness``, ``safe_damping``: by default the softest setting,
  10 N m/rad, damped at about 0.7 of critical). Soft is the safe side for a
  variable impedance actuator next to a person: a compliant tool stores
  little energy and transmits little force on contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

from dyrac.dbc import Fault, NodeState, NodeTarget, Protocol
from dyrac.hal.endpoint import Endpoint, RxFrame
from dyrac.hal.events import SafetyLog

from .model import ActuatorModel, ActuatorParams
from .node import ENABLED, SimNode, out_of_range


@dataclass(frozen=True)
class ActuatorNodeConfig:
    model: ActuatorParams = ActuatorParams()
    watchdog_timeout: float = 0.010  #: s without a valid set point -> FAULT
    safe_stiffness: float = 10.0  #: N m/rad
    safe_damping: float = 0.5  #: N m s/rad
    initial_position: float = 0.0  #: rad


class ActuatorNode(SimNode):
    """Simulated Dyrac ECU on ``endpoint``."""

    target = NodeTarget.ACTUATOR

    def __init__(self, endpoint: Endpoint, protocol: Protocol, period: float,
                 config: ActuatorNodeConfig = ActuatorNodeConfig(),
                 events: SafetyLog | None = None) -> None:
        super().__init__(endpoint, protocol, protocol.ACTUATOR_STATUS, period,
                         config.watchdog_timeout, events, protocol.ACTUATOR_IDENTITY)
        self.config = config
        self.model = ActuatorModel(config.model, period, config.safe_stiffness, config.safe_damping)
        self.model.reset(config.initial_position, config.safe_stiffness, config.safe_damping)
        self._rx_joint = endpoint.receiver(protocol.JOINT_CMD, self._on_setpoint)
        self._rx_stiff = endpoint.receiver(protocol.STIFF_CMD, self._on_setpoint)
        endpoint.receiver(protocol.ENV_CFG, self._on_env)
        self._tx_joint = endpoint.transmitter(protocol.JOINT_STATE)
        self._tx_stiff = endpoint.transmitter(protocol.STIFF_STATE)
        self._hold = config.initial_position
        self._tracking = False
        self._seen_joint = 0
        self._seen_stiff = 0
        self._joint_cycle = -1
        self._stiff_cycle = -1

    def _on_setpoint(self, rx: RxFrame) -> None:
        if self.state == ENABLED and not self.in_range(rx):
            self.fault(Fault.SETPOINT_LIMIT)  # never applied: the safe state holds
            return
        # the watchdog needs both set points: it is fed with the older one's arrival
        if rx is self._rx_joint:
            self._joint_cycle = self.cycle
        else:
            self._stiff_cycle = self.cycle
        if self.state == ENABLED:
            self.setpoint_received(min(self._joint_cycle, self._stiff_cycle))

    def _on_env(self, rx: RxFrame) -> None:
        if out_of_range(rx):  # ACT-ENV-1: ignored, the previous environment stays, no fault
            return
        wall_pos, enabled = rx.values
        self.model.wall_position = wall_pos
        self.model.wall_enabled = bool(enabled)

    def on_state_change(self, old: NodeState, new: NodeState) -> None:
        self._joint_cycle = self._stiff_cycle = self.cycle  # the watchdog starts afresh
        self._hold = self.model.motor_position
        self._tracking = False
        self._seen_joint = self._rx_joint.updates
        self._seen_stiff = self._rx_stiff.updates

    def sample(self) -> list[can.Message]:
        m = self.model
        return [self._tx_joint.message(m.motor_position, m.x, m.v, m.spring_torque),
                self._tx_stiff.message(m.stiffness, m.damping)]

    def advance(self) -> None:
        cfg = self.config
        if self.state == ENABLED:
            if not self._tracking:
                # start tracking only once both set points arrived after enabling
                self._tracking = (self._rx_joint.updates > self._seen_joint
                                  and self._rx_stiff.updates > self._seen_stiff)
            if self._tracking:
                (q,) = self._rx_joint.values
                k, b = self._rx_stiff.values
                self.model.step(q, k, b)
                return
        self.model.step(self._hold, cfg.safe_stiffness, cfg.safe_damping)
