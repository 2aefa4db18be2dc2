"""Small helpers shared by the bus-level tests."""

from __future__ import annotations

import itertools
import threading
from typing import Any

import can

from dyrac.dbc import NodeCommand, NodeTarget, Protocol
from dyrac.hal.bus import BusConfig, open_bus
from dyrac.hal.endpoint import Endpoint

_n = itertools.count()


def channel(prefix: str = "t") -> str:
    return f"{prefix}-{next(_n)}"


class Driver:
    """A hand-driven master: sends SYNC, set points and lifecycle frames one by one."""

    def __init__(self, protocol: Protocol, bus: can.BusABC) -> None:
        self.p = protocol
        self.ep = Endpoint(bus)
        self.sync_tx = self.ep.transmitter(protocol.SYNC)
        self.ctrl_tx = self.ep.transmitter(protocol.NODE_CTRL)
        self.joint_tx = self.ep.transmitter(protocol.JOINT_CMD)
        self.stiff_tx = self.ep.transmitter(protocol.STIFF_CMD)
        self.torque_tx = self.ep.transmitter(protocol.HANDLE_CMD)
        self.env_tx = self.ep.transmitter(protocol.ENV_CFG)
        self.act_status = self.ep.receiver(protocol.ACTUATOR_STATUS)
        self.hdl_status = self.ep.receiver(protocol.HANDLE_STATUS)
        self.joint = self.ep.receiver(protocol.JOINT_STATE)
        self.stiff = self.ep.receiver(protocol.STIFF_STATE)
        self.handle = self.ep.receiver(protocol.HANDLE_STATE)
        self.cycle = 0

    def ctrl(self, command: NodeCommand, target: NodeTarget = NodeTarget.ALL) -> None:
        self.ep.send([self.ctrl_tx.message(int(target), int(command))])

    def sync(self) -> None:
        self.ep.set_cycle(self.cycle)  # the set points sent after it carry its cycle
        self.ep.send([self.sync_tx.message(self.cycle)])
        self.cycle += 1


def inproc_bus(name: str) -> can.BusABC:
    return open_bus(BusConfig(interface="inproc", channel=name))


def serve_nodes(cfg: dict, stop: threading.Event, operator=None, settings=None):
    """The simulated actuator and handle serving in threads on cfg's ``virtual`` channel.

    As `dyrac sim-ecu` serves them (sim_ecu.runner), until ``stop`` is set; the buses
    close with the threads. Returns (nodes, thread, errors).
    """
    from dyrac.harness.parts import actuator_node, handle_node, make_operator_from, protocol_from
    from dyrac.hal.endpoint import Endpoint
    from dyrac.sim_ecu.runner import RunnerSettings, run_nodes

    settings = settings or RunnerSettings(sync_timeout=5.0)
    protocol = protocol_from(cfg)
    bc = BusConfig(interface="virtual", channel=cfg["bus"]["channel"])
    buses = [open_bus(bc), open_bus(bc)]
    nodes = {"actuator": actuator_node(Endpoint(buses[0]), protocol, cfg),
             "handle": handle_node(Endpoint(buses[1]), protocol, cfg,
                                   operator or make_operator_from(cfg))}
    errors: list[str] = []

    def target() -> None:
        errors.extend(run_nodes(nodes, settings, None, stop))
        for b in buses:
            b.shutdown()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return nodes, th, errors


class _StillRunning:
    """A node left running by an earlier run, as the next run finds it: its own clock goes on,
    and nobody can watch it boot (no ``power_on``)."""

    power_on = None

    def __init__(self, target) -> None:
        self.target = target

    def pump(self) -> None:
        self.target.pump()

    def advance(self, seconds: float) -> None:
        self.target.advance(seconds)

    def now(self) -> float:
        return self.target.now()


def second_run(target, kind: str, gap: float = 1.0) -> tuple[list, list, Any]:
    """Two whole conformance runs, one after the other, against the one node of ``target``
    (a conformance harness: SimTarget, or the C node's), ``gap`` s of its clock without SYNC
    between them (the next process starting): each run with a tester of its own, whose counters
    start afresh. Returns both runs' results and the second tester."""
    from dyrac.conformance import Tester, TesterSettings, run_suite

    first = run_suite(Tester(target.protocol, target.tester_bus, kind, TesterSettings(), harness=target))
    target.advance(gap)
    bus = open_bus(target._bc)
    try:
        tester = Tester(target.protocol, bus, kind, TesterSettings(), harness=_StillRunning(target))
        second = run_suite(tester)
    finally:
        bus.shutdown()
    return first, second, tester
