"""The simulated handle device, and the operator whose hand is on it.

Receives ``HANDLE_CMD``; sends ``HANDLE_STATE`` on every SYNC and
``HANDLE_STATUS``. In ``ENABLED`` the motor applies the newest valid torque
command, saturated at the device's torque limit; in every other state (its
safe state) the motor torque is zero, so the handle is passive and the hand
is free. The operator (:mod:`dyrac.sim_ecu.operators`) acts in every state: a
person does not let go of the handle because the device faulted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from dyrac.dbc import Fault, NodeState, NodeTarget, Protocol
from dyrac.hal.endpoint import Endpoint, RxFrame
from dyrac.hal.events import SafetyLog

from .model import HandleModel, HandleParams
from .node import ENABLED, SimNode
from .operators import Operator, hold


@dataclass(frozen=True)
class HandleNodeConfig:
    model: HandleParams = HandleParams()
    watchdog_timeout: float = 0.010  #: s without a valid torque command -> FAULT
    operator: Operator = field(default_factory=hold)


class HandleNode(SimNode):
    """Simulated handle device on ``endpoint``."""

    target = NodeTarget.HANDLE

    def __init__(self, endpoint: Endpoint, protocol: Protocol, period: float,
                 config: HandleNodeConfig | None = None, events: SafetyLog | None = None) -> None:
        config = config or HandleNodeConfig()
        super().__init__(endpoint, protocol, protocol.HANDLE_STATUS, period,
                         config.watchdog_timeout, events, protocol.HANDLE_IDENTITY)
        self.config = config
        self.operator = config.operator
        self.model = HandleModel(config.model, period)
        x0, _ = self.operator.reference(0.0)
        self.model.x = x0
        self._rx_cmd = endpoint.receiver(protocol.HANDLE_CMD, self._on_command)
        self._tx_state = endpoint.transmitter(protocol.HANDLE_STATE)
        self._seen_cmd = 0
        self._ref_next: tuple[float, float] = (0.0, 0.0)
        self._ref_next_cycle = -1

    def _on_command(self, rx: RxFrame) -> None:
        if self.state == ENABLED and not self.in_range(rx):
            self.fault(Fault.SETPOINT_LIMIT)  # never applied: the torque stays zero
            return
        if self.state == ENABLED:
            self.setpoint_received()

    def on_state_change(self, old: NodeState, new: NodeState) -> None:
        self._seen_cmd = self._rx_cmd.updates

    def sample(self) -> list[can.Message]:
        m = self.model
        return [self._tx_state.message(m.x, m.v, m.torque)]

    def advance(self) -> None:
        tau = 0.0
        if self.state == ENABLED and self._rx_cmd.updates > self._seen_cmd:
            (tau,) = self._rx_cmd.values
        op = self.operator
        t = self.t
        # the reference at the end of this step is the next step's start
        ref0 = self._ref_next if self._ref_next_cycle == self.cycle else op.reference(t)
        ref1 = op.reference(t + self.period)
        self._ref_next, self._ref_next_cycle = ref1, self.cycle + 1
        self.model.step(tau, ref0[0], ref0[1], ref1[0], ref1[1], op.stiffness, op.damping)
