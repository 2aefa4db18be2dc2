"""Assembling the bench from configuration: protocol, bus, loop, simulated nodes.

The CLI and the tests build everything through these functions, so the
simulated bench, a vcan bench and the real one differ only in the bus they
open and in who answers on it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import can

from dbc import DbcError, Protocol, load_protocol
from hal.bus import INPROC, BusConfig, open_bus
from hal.devices import BenchMaster
from hal.endpoint import Endpoint
from loop.clock import LockstepClock, RealTimeClock
from loop.controller import ControllerParams, TeleopController
from loop.impedance import ImpedanceLaw, ImpedanceParams
from loop.runner import LoopSettings, RunResult, TeleopLoop
from loop.trace import Trace
from sim_ecu.actuator import ActuatorNode, ActuatorNodeConfig
from sim_ecu.handle import HandleNode, HandleNodeConfig
from sim_ecu.model import ActuatorParams, HandleParams
from sim_ecu.operators import Operator, make_operator

from .config import ConfigError

_unique = itertools.count()


def protocol_from(cfg: dict[str, Any]) -> Protocol:
    protocol = load_protocol(cfg["bus"]["dbc"] or None)
    check_against_dbc(cfg, protocol)
    return protocol


def check_against_dbc(cfg: dict[str, Any], protocol: Protocol) -> None:
    """Reject set points the frames cannot carry (the DBC ranges are the limits)."""
    ks = protocol.STIFF_CMD.signals
    k_sig, b_sig = ks[0], ks[1]
    imp = cfg["impedance"]
    for key in ("k_high", "k_low", "k_max", "k_min"):
        if not k_sig.minimum <= imp[key] <= k_sig.maximum:
            raise ConfigError(f"impedance.{key}: {imp[key]:g} is outside STIFF_CMD.KSet's range "
                              f"[{k_sig.minimum:g}, {k_sig.maximum:g}] {k_sig.unit}")
    for key in ("b_high", "b_low", "b_max"):
        if not b_sig.minimum <= imp[key] <= b_sig.maximum:
            raise ConfigError(f"impedance.{key}: {imp[key]:g} is outside STIFF_CMD.BSet's range "
                              f"[{b_sig.minimum:g}, {b_sig.maximum:g}] {b_sig.unit}")
    if protocol.SYNC.cycle_time_s is None:
        raise DbcError(f"{protocol.path.name}: SYNC needs a GenMsgCycleTime (the loop period)")


def bus_config(cfg: dict[str, Any]) -> BusConfig:
    b = cfg["bus"]
    return BusConfig(interface=b["interface"], channel=b["channel"], fd=b["fd"])


def make_controller(cfg: dict[str, Any], mode: str | None = None) -> TeleopController:
    c = cfg["controller"]
    i = cfg["impedance"]
    params = ControllerParams(cm_kp=c["cm_kp"], cm_ki=c["cm_ki"], c1=c["c1"], c2=c["c2"],
                              velocity_filter=c["velocity_filter"],
                              velocity_cutoff_hz=c["velocity_cutoff_hz"])
    law = ImpedanceLaw(mode or i["mode"], ImpedanceParams(**{k: v for k, v in i.items() if k != "mode"}))
    return TeleopController(params, law)


def loop_settings(cfg: dict[str, Any], realtime: bool) -> LoopSettings:
    lp = cfg["loop"]
    return LoopSettings(
        read_timeout=lp["read_timeout_realtime"] if realtime else lp["read_timeout_lockstep"],
        stale_cycles=lp["stale_cycles"], startup_timeout=lp["startup_timeout"],
        halt_stiffness=cfg["limits"]["halt_stiffness"], halt_damping=cfg["limits"]["halt_damping"],
        wall_enabled=cfg["environment"]["wall_enabled"],
        wall_position=cfg["environment"]["wall_position"])


def make_operator_from(cfg: dict[str, Any], name: str | None = None) -> Operator:
    name = name or cfg["operator"]["profile"]
    try:
        return make_operator(name, cfg["operator"].get(name, {}))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def actuator_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any]) -> ActuatorNode:
    a = cfg["actuator"]
    params = ActuatorParams(inertia=a["inertia"], joint_cutoff_hz=a["joint_cutoff_hz"],
                            stiffness_cutoff_hz=a["stiffness_cutoff_hz"],
                            wall_stiffness=a["wall_stiffness"], wall_damping=a["wall_damping"],
                            contact_substeps=a["contact_substeps"])
    node_cfg = ActuatorNodeConfig(model=params, watchdog_timeout=a["watchdog_timeout"],
                                  safe_stiffness=a["safe_stiffness"], safe_damping=a["safe_damping"])
    return ActuatorNode(endpoint, protocol, protocol.SYNC.cycle_time_s, node_cfg)


def handle_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any],
                operator: Operator) -> HandleNode:
    h = cfg["handle"]
    node_cfg = HandleNodeConfig(model=HandleParams(inertia=h["inertia"], torque_limit=h["torque_limit"]),
                                watchdog_timeout=h["watchdog_timeout"], operator=operator)
    return HandleNode(endpoint, protocol, protocol.SYNC.cycle_time_s, node_cfg)


@dataclass
class SimBench:
    """The whole bench in one process: the loop and both simulated nodes on one bus.

    Buses are opened per node on a private channel (``inproc`` by default, or
    python-can's ``virtual``), so two benches in one process never hear
    each other. Lockstep only: the nodes are serviced right after SYNC.
    """

    protocol: Protocol
    master: BenchMaster
    actuator: ActuatorNode
    handle: HandleNode
    buses: list[can.BusABC]

    @classmethod
    def build(cls, cfg: dict[str, Any], operator: Operator | None = None) -> "SimBench":
        protocol = protocol_from(cfg)
        bc = bus_config(cfg)
        if bc.interface not in (INPROC, "virtual"):
            raise ConfigError(f"bus.interface: the in-process bench runs on inproc or virtual, "
                              f"not {bc.interface!r} (use dyrac run with dyrac sim-ecu)")
        channel = f"{bc.channel}-{next(_unique)}"
        bc = BusConfig(interface=bc.interface, channel=channel, fd=bc.fd)
        buses = [open_bus(bc) for _ in range(3)]
        delta = cfg["bus"]["max_delta_counter"]
        master = BenchMaster(Endpoint(buses[0], delta), protocol)
        op = operator or make_operator_from(cfg)
        act = actuator_node(Endpoint(buses[1], delta), protocol, cfg)
        hdl = handle_node(Endpoint(buses[2], delta), protocol, cfg, op)
        for ep in (master.endpoint, act.endpoint, hdl.endpoint):
            ep.install_filters()
        return cls(protocol, master, act, hdl, buses)

    def service_nodes(self) -> None:
        self.actuator.endpoint.poll(0.0)
        self.handle.endpoint.poll(0.0)

    def run(self, cfg: dict[str, Any], duration: float, mode: str | None = None,
            trace: Trace | None = None) -> RunResult:
        period = self.master.period
        loop = TeleopLoop(self.master, make_controller(cfg, mode), LockstepClock(period),
                          loop_settings(cfg, realtime=False), trace, after_sync=self.service_nodes)
        return loop.run(cycles_for(duration, period))

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()

    def __enter__(self) -> "SimBench":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def cycles_for(duration: float, period: float) -> int:
    return max(1, round(duration / period))


def run_on_bus(cfg: dict[str, Any], duration: float, realtime: bool, mode: str | None = None,
               trace: Trace | None = None, stop: Any = None) -> RunResult:
    """The loop against whatever answers on the configured bus (bench or sim-ecu processes)."""
    protocol = protocol_from(cfg)
    bus = open_bus(bus_config(cfg))
    try:
        ep = Endpoint(bus, cfg["bus"]["max_delta_counter"])
        master = BenchMaster(ep, protocol)
        ep.install_filters()
        period = master.period
        clock = RealTimeClock(period, cfg["loop"]["spin"]) if realtime else LockstepClock(period)
        loop = TeleopLoop(master, make_controller(cfg, mode), clock, loop_settings(cfg, realtime), trace)
        return loop.run(cycles_for(duration, period), stop=stop)
    finally:
        bus.shutdown()
