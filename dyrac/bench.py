"""Assembling the bench from configuration: protocol, bus, loop, simulated nodes.

The CLI and the tests build everything through these functions, so the
simulated bench, a vcan bench and the real one differ only in the bus they
open and in who answers on it.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Callable

import can

from dbc import DbcError, Protocol, load_protocol
from hal.bus import INPROC, BusConfig, open_bus
from hal.devices import BenchMaster
from hal.endpoint import Endpoint
from hal.events import SafetyLog
from hal.faults import Babbler, FaultPlan, FaultSpecError, FaultyBus
from hal.log import FrameRecorder
from loop.clock import LockstepClock, RealTimeClock
from loop.controller import ControllerParams, TeleopController
from loop.impedance import ImpedanceLaw, ImpedanceParams
from loop.limits import CommandLimiter, Limits
from loop.runner import LoopSettings, RunResult, TeleopLoop
from loop.trace import Trace
from sim_ecu.actuator import ActuatorNode, ActuatorNodeConfig
from sim_ecu.handle import HandleNode, HandleNodeConfig
from sim_ecu.model import ActuatorParams, HandleParams
from sim_ecu.operators import Operator, make_operator

from .config import ConfigError

_unique = itertools.count()

#: called with the loop just before it runs (see :func:`run_on_bus`)
Observer = Callable[[TeleopLoop], None]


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


def bus_config(cfg: dict[str, Any], protocol: Protocol | None = None) -> BusConfig:
    """The configured bus; bit rates from the DBC for adapters that set their own."""
    b = cfg["bus"]
    timing = protocol.timing if protocol is not None else None
    return BusConfig(interface=b["interface"], channel=b["channel"], fd=b["fd"],
                     bitrate=timing.bitrate if timing else None,
                     data_bitrate=timing.data_bitrate if timing and timing.fd else None,
                     options=dict(b.get("options", {})))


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


def limiter_from(cfg: dict[str, Any], period: float) -> CommandLimiter:
    i, lim = cfg["impedance"], cfg["limits"]
    return CommandLimiter(Limits(k_min=i["k_min"], k_max=i["k_max"], b_max=i["b_max"],
                                 joint_min=lim["joint_min"], joint_max=lim["joint_max"],
                                 joint_slew_rate=lim["joint_slew_rate"],
                                 handle_torque=lim["handle_torque"]), period)


def fault_plan(protocol: Protocol, specs: list[str] | tuple[str, ...] | None) -> FaultPlan:
    try:
        return FaultPlan.parse(list(specs or ()), protocol)
    except FaultSpecError as exc:
        raise ConfigError(str(exc)) from None


def actuator_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any],
                  events: SafetyLog | None = None) -> ActuatorNode:
    a = cfg["actuator"]
    params = ActuatorParams(inertia=a["inertia"], joint_cutoff_hz=a["joint_cutoff_hz"],
                            stiffness_cutoff_hz=a["stiffness_cutoff_hz"],
                            wall_stiffness=a["wall_stiffness"], wall_damping=a["wall_damping"],
                            contact_substeps=a["contact_substeps"])
    node_cfg = ActuatorNodeConfig(model=params, watchdog_timeout=a["watchdog_timeout"],
                                  safe_stiffness=a["safe_stiffness"], safe_damping=a["safe_damping"])
    return ActuatorNode(endpoint, protocol, protocol.SYNC.cycle_time_s, node_cfg, events)


def handle_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any],
                operator: Operator, events: SafetyLog | None = None) -> HandleNode:
    h = cfg["handle"]
    node_cfg = HandleNodeConfig(model=HandleParams(inertia=h["inertia"], torque_limit=h["torque_limit"]),
                                watchdog_timeout=h["watchdog_timeout"], operator=operator)
    return HandleNode(endpoint, protocol, protocol.SYNC.cycle_time_s, node_cfg, events)


class SimBench:
    """The whole bench in one process: the loop and both simulated nodes on one bus.

    Buses are opened per node on a private channel (``inproc`` by default, or
    python-can's ``virtual``), so two benches in one process never hear
    each other. Lockstep only: the nodes are serviced right after SYNC. On
    ``inproc`` every frame is stamped with bench time (cycle * period).

    :param log: a log file (.blf, .asc, .log, .csv, .trc) that receives every
        frame on the bus.
    :param faults: fault specs (:mod:`hal.faults`): each node's bus is wrapped
        with the rules that act on what it sends; babblers join the bus.

    ``events`` is the run's :class:`~hal.events.SafetyLog` (bench time).
    """

    LOG_DRAIN_CYCLES = 64  #: cycles between writes of the frame log

    def __init__(self, cfg: dict[str, Any], operator: Operator | None = None,
                 log: str | None = None, faults: list[str] | tuple[str, ...] | None = None,
                 track_faults: bool = False) -> None:
        protocol = protocol_from(cfg)
        self.faults = fault_plan(protocol, faults)
        bc = bus_config(cfg)
        if bc.interface not in (INPROC, "virtual"):
            raise ConfigError(f"bus.interface: the in-process bench runs on inproc or virtual, "
                              f"not {bc.interface!r} (use dyrac run with dyrac sim-ecu)")
        period = protocol.SYNC.cycle_time_s
        bc = BusConfig(interface=bc.interface, channel=f"{bc.channel}-{next(_unique)}", fd=bc.fd)
        holder: dict[str, BenchMaster] = {}

        def bench_time() -> float:
            return holder["m"].cycle * period if "m" in holder else 0.0

        extra = {"clock": bench_time} if bc.interface == INPROC else {}
        self.events = SafetyLog(bench_time)
        self.buses: list[can.BusABC] = []
        self.recorder: FrameRecorder | None = None
        self.babblers: list[Babbler] = []
        self.limiter = limiter_from(cfg, period)
        try:
            if log is not None:
                self.recorder = FrameRecorder(log, bc, threaded=False, **extra)
            for node in ("loop", "actuator", "handle"):
                bus = open_bus(bc, **extra)
                rules = self.faults.for_node(node)
                self.buses.append(FaultyBus(bus, rules, bench_time, node, self.events,
                                            track=track_faults) if rules else bus)
            for i, rule in enumerate(self.faults.babblers()):
                self.buses.append(open_bus(bc, **extra))
                self.babblers.append(Babbler(self.buses[-1], rule, bench_time, self.events, seed=i))
            delta = cfg["bus"]["max_delta_counter"]
            ev = self.events
            self.protocol = protocol
            self.master = holder["m"] = BenchMaster(Endpoint(self.buses[0], delta, "loop", ev),
                                                    protocol)
            self.actuator = actuator_node(Endpoint(self.buses[1], delta, "actuator", ev),
                                          protocol, cfg, ev)
            self.handle = handle_node(Endpoint(self.buses[2], delta, "handle", ev), protocol, cfg,
                                      operator or make_operator_from(cfg), ev)
        except BaseException:
            self.close()
            raise
        for ep in (self.master.endpoint, self.actuator.endpoint, self.handle.endpoint):
            ep.install_filters()
        self._cycles_since_drain = 0

    @classmethod
    def build(cls, cfg: dict[str, Any], operator: Operator | None = None,
              log: str | None = None, faults: list[str] | tuple[str, ...] | None = None) -> "SimBench":
        return cls(cfg, operator, log, faults)

    def service_nodes(self) -> None:
        for b in self.babblers:
            b.tick()
        self.actuator.endpoint.poll(0.0)
        self.handle.endpoint.poll(0.0)
        if self.recorder is not None:
            self._cycles_since_drain += 1
            if self._cycles_since_drain >= self.LOG_DRAIN_CYCLES:
                self._cycles_since_drain = 0
                self.recorder.drain()

    def run(self, cfg: dict[str, Any], duration: float, mode: str | None = None,
            trace: Trace | None = None, observer: Observer | None = None,
            stop: Callable[[], bool] | None = None) -> RunResult:
        """Run the loop for ``duration`` s of bench time.

        :param observer: called with the :class:`TeleopLoop` just before it runs
            (telemetry attaches its consumer there).
        :param stop: checked every cycle; true ends the run early (as in ``run_on_bus``).
        """
        period = self.master.period
        # in one process the nodes have answered once they were serviced: waiting longer
        # for a frame that did not come cannot bring it
        settings = dataclasses.replace(loop_settings(cfg, realtime=False), read_timeout=0.0)
        loop = TeleopLoop(self.master, make_controller(cfg, mode), LockstepClock(period),
                          settings, trace, after_sync=self.service_nodes,
                          limiter=self.limiter, events=self.events)
        if observer is not None:
            observer(loop)
        result = loop.run(cycles_for(duration, period), stop=stop)
        for b in self.buses:
            if isinstance(b, FaultyBus):
                b.flush()
        self.service_nodes()
        if self.recorder is not None:
            self.recorder.drain()
            result.link["logged_frames"] = self.recorder.frames
        result.safety_events = self.events.as_list()
        result.faults = self.faults.summary()
        return result

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        for b in self.buses:
            b.shutdown()
        self.buses = []

    def __enter__(self) -> "SimBench":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def cycles_for(duration: float, period: float) -> int:
    return max(1, round(duration / period))


def run_on_bus(cfg: dict[str, Any], duration: float, realtime: bool, mode: str | None = None,
               trace: Trace | None = None, stop: Any = None, log: str | None = None,
               observer: Observer | None = None,
               faults: list[str] | tuple[str, ...] | None = None) -> RunResult:
    """The loop against whatever answers on the configured bus (bench or sim-ecu processes).

    ``observer`` is called with the :class:`TeleopLoop` just before it runs.
    ``faults`` act on what the loop sends (``node=loop`` rules only: the other
    nodes are other processes or real devices).
    """
    import time as _time

    protocol = protocol_from(cfg)
    plan = fault_plan(protocol, faults)
    foreign = [r.spec for r in plan.rules if r.node != "loop" or r.kind == "babble"]
    if foreign:
        raise ConfigError(f"fault {foreign[0]!r}: on a real bus only faults in what the loop "
                          "sends apply (node=loop, no babble)")
    bc = bus_config(cfg, protocol)
    recorder = FrameRecorder(log, bc, threaded=True) if log is not None else None
    try:
        bus = open_bus(bc)
    except BaseException:
        if recorder is not None:
            recorder.close()
        raise
    try:
        holder: dict[str, BenchMaster] = {}
        t0 = _time.monotonic()

        def bench_time() -> float:  # real time: since start; lockstep: the cycle
            if realtime or "m" not in holder:
                return _time.monotonic() - t0
            return holder["m"].cycle * holder["m"].period

        events = SafetyLog(bench_time)
        if plan.rules:
            bus = FaultyBus(bus, plan.rules, bench_time, "loop", events)
        ep = Endpoint(bus, cfg["bus"]["max_delta_counter"], "loop", events)
        master = holder["m"] = BenchMaster(ep, protocol)
        ep.install_filters()
        period = master.period
        clock = RealTimeClock(period, cfg["loop"]["spin"]) if realtime else LockstepClock(period)
        loop = TeleopLoop(master, make_controller(cfg, mode), clock, loop_settings(cfg, realtime),
                          trace, limiter=limiter_from(cfg, period), events=events)
        if observer is not None:
            observer(loop)
        result = loop.run(cycles_for(duration, period), stop=stop)
    finally:
        bus.shutdown()
        if recorder is not None:
            recorder.close()
    if recorder is not None:
        result.link["logged_frames"] = recorder.frames
    result.safety_events = events.as_list()
    result.faults = plan.summary()
    return result
