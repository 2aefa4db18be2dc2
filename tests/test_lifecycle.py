"""Node lifecycle and the set-point watchdog, driven through frames only."""

from __future__ import annotations

import pytest

from dyrac.dbc import Fault, NodeCommand, NodeState, NodeTarget
from dyrac.sim_ecu.actuator import ActuatorNode
from dyrac.sim_ecu.handle import HandleNode

from .helpers import Driver, channel, inproc_bus

PERIOD = 0.001


@pytest.fixture
def rig(protocol):
    name = channel("life")
    buses = [inproc_bus(name) for _ in range(3)]
    from dyrac.hal.endpoint import Endpoint
    drv = Driver(protocol, buses[0])
    act = ActuatorNode(Endpoint(buses[1]), protocol, PERIOD)
    hdl = HandleNode(Endpoint(buses[2]), protocol, PERIOD)

    def pump():
        act.endpoint.poll(0)
        hdl.endpoint.poll(0)
        drv.ep.poll(0)

    yield drv, act, hdl, pump
    for b in buses:
        b.shutdown()


def status(rx):
    return NodeState(rx.values[0]), Fault(rx.values[1])


def test_configure_enable_disable_cycle(rig):
    drv, act, hdl, pump = rig
    assert act.state == NodeState.DISABLED
    drv.ctrl(NodeCommand.ENABLE)  # not allowed from DISABLED: ignored, counted
    pump()
    assert act.state == NodeState.DISABLED and act.rejected_requests == 1
    drv.ctrl(NodeCommand.CONFIGURE)
    pump()
    assert act.state == hdl.state == NodeState.READY
    assert status(drv.act_status)[0] == NodeState.READY  # status sent at once on change
    drv.ctrl(NodeCommand.ENABLE, NodeTarget.ACTUATOR)
    pump()
    assert act.state == NodeState.ENABLED and hdl.state == NodeState.READY
    drv.ctrl(NodeCommand.DISABLE)
    pump()
    assert act.state == hdl.state == NodeState.DISABLED


def enable_all(drv, pump):
    drv.ctrl(NodeCommand.CONFIGURE)
    pump()
    drv.ctrl(NodeCommand.ENABLE)
    pump()


def test_watchdog_faults_within_its_timeout_and_latches(rig):
    drv, act, hdl, pump = rig
    enable_all(drv, pump)
    last_valid = None
    for k in range(40):
        drv.sync()
        pump()
        if k < 20:  # set points for 20 cycles, then a blackout
            drv.ep.send([drv.joint_tx.message(0.0), drv.stiff_tx.message(50.0, 0.3),
                         drv.torque_tx.message(0.0)])
            last_valid = k
    fault_time = next(t for t, s, f in act.transitions if s == NodeState.FAULT)
    # the last valid set point arrived during cycle `last_valid`
    assert fault_time - last_valid * PERIOD <= 0.010 + 1e-12
    assert Fault.SETPOINT_TIMEOUT in act.faults
    assert status(drv.act_status) == (NodeState.FAULT, Fault.SETPOINT_TIMEOUT)
    assert hdl.state == NodeState.FAULT
    # latched: set points alone do not leave FAULT; ENABLE is refused
    drv.ep.send([drv.joint_tx.message(0.0), drv.stiff_tx.message(50.0, 0.3)])
    drv.ctrl(NodeCommand.ENABLE)
    drv.sync()
    pump()
    assert act.state == NodeState.FAULT
    drv.ctrl(NodeCommand.FAULT_RESET)
    pump()
    assert act.state == NodeState.DISABLED and act.faults == Fault(0)


def test_safe_state_holds_position_soft(rig, protocol):
    drv, act, hdl, pump = rig
    enable_all(drv, pump)
    for k in range(600):
        drv.sync()
        pump()
        if k < 200:
            drv.ep.send([drv.joint_tx.message(0.2), drv.stiff_tx.message(100.0, 0.8),
                         drv.torque_tx.message(1.0)])
    assert act.state == NodeState.FAULT
    motor, tool, vel, spring = drv.joint.values
    k, b = drv.stiff.values
    assert motor == pytest.approx(0.2, abs=1e-3)  # held where it was, not chasing
    assert k == pytest.approx(act.config.safe_stiffness, abs=0.5)
    assert drv.handle.values[2] == 0.0  # handle torque zero in its safe state


def test_corrupted_setpoints_are_not_applied(rig):
    drv, act, hdl, pump = rig
    enable_all(drv, pump)
    for k in range(50):
        drv.sync()
        pump()
        good = [drv.joint_tx.message(0.1), drv.stiff_tx.message(100.0, 0.8), drv.torque_tx.message(0.0)]
        if k >= 10:
            bad = drv.joint_tx.message(1.5)  # a jump that must never be applied
            bad.data[5] ^= 0x10
            good.append(bad)
        drv.ep.send(good)
    pump()
    assert act.endpoint.refused() == 40
    assert drv.joint.values[0] < 0.11
    # one corrupted frame per cycle: the third within eight frames trips the anomaly window
    assert act.state == NodeState.FAULT and act.faults == Fault.E2E_ERROR
