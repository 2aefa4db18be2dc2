"""A rig: the loop's node on a bus, the nodes that answer it, and one way to run the loop.

Two rigs, one run path:

* :class:`SimRig`: the whole bench in one process. The loop and both simulated
  nodes on a private in-process bus (``inproc``, or python-can's ``virtual``),
  in lockstep: the nodes are serviced right after SYNC.
* :class:`BusRig`: the loop alone on a configured bus (a real adapter, vcan);
  whatever answers there (the bench's devices, ``dyrac sim-ecu`` processes)
  is driven. The rig keeps its bus, endpoint and master from run to run, so
  the rolling counters of its frames run on: nodes that check them keep
  accepting a later run's lifecycle requests (a new connection per run would
  restart the counters, and a node refuses such frames until three arrive in
  sequence).

Both are context managers; :meth:`Rig.run` runs the loop for a bench time and
returns its :class:`~dyrac.loop.runner.RunResult`. The simulated bench, a
vcan bench and the real one differ only in the bus they open and in who
answers on it.

Why the bus path exists beside the batch engines: it is the one with frames
(the codec, E2E and freshness, the nodes' lifecycle and watchdogs), so
everything that has frames runs on it: the bench, ``dyrac sim`` and ``run``,
the vcan tier, every fault test, Rerun telemetry. The batch engines
(:mod:`dyrac.experiment.simulation.kernel` for studies, sweeps and fits,
:mod:`dyrac.harness.batch` its reference) are held to its results.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from typing import Any, Callable, Iterable, Self

import can

from dyrac.dbc import Protocol
from dyrac.hal.bus import INPROC, BusConfig, enlarge_receive_buffer, open_bus
from dyrac.hal.devices import BenchMaster
from dyrac.hal.endpoint import Endpoint
from dyrac.hal.events import SafetyLog
from dyrac.hal.faults import Babbler, FaultPlan, FaultyBus
from dyrac.hal.files import WriteError
from dyrac.hal.log import FrameRecorder, LogSpec
from dyrac.loop.clock import LockstepClock, RealTimeClock
from dyrac.loop.listener import LoopListener
from dyrac.loop.runner import LoopSettings, RunResult, TeleopLoop
from dyrac.sim_ecu.operators import Operator

from .config import ConfigError
from .parts import (actuator_node, bus_config, check_against_dbc, cycles_for, fault_plan,
                    handle_node, limiter_from, loop_settings, make_controller, make_operator_from,
                    protocol_from, relaxed)

_unique = itertools.count()


def _protocol(cfg: dict[str, Any], given: Protocol | None) -> Protocol:
    """The compiled DBC: the one given (checked against ``cfg``), else compiled from ``cfg``."""
    if given is None:
        return protocol_from(cfg)
    check_against_dbc(cfg, given)
    return given

#: called with the loop just before it runs (prefer ``listeners``: they are given to the loop)
Observer = Callable[[TeleopLoop], None]


class IdentityError(RuntimeError):
    """A node announces a protocol other than the loaded DBC's (one line; the run is refused)."""


def identity_findings(protocol: Any, identities: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(mismatches, silent) lines for the identities :meth:`BenchMaster.identify` returned."""
    want = protocol.identity
    bad, silent = [], []
    for name, ident in identities.items():
        if ident is None:
            silent.append(f"{name} did not announce its protocol identity (no {name.upper()}_IDENTITY "
                          "frame: absent, or firmware older than DBC 1.1)")
        elif ident.protocol != want:
            bad.append(f"{name} implements protocol {ident.protocol} (firmware {ident.firmware_version}), "
                       f"the DBC {protocol.path.name} is {want}")
    return bad, silent


class Rig:
    """What both rigs share: the loop's master, its safety log, its faults, one run path."""

    master: BenchMaster
    events: SafetyLog
    faults: FaultPlan
    protocol: Protocol
    recorder: FrameRecorder | None = None
    #: the frame log's failed write (a full disk...), known once the rig is closed
    log_error: OSError | None = None
    realtime = False

    def _clock(self, cfg: dict[str, Any]) -> LockstepClock | RealTimeClock:
        period = self.master.period
        return RealTimeClock(period, cfg["loop"]["spin"]) if self.realtime else LockstepClock(period)

    def _settings(self, cfg: dict[str, Any]) -> LoopSettings:
        return loop_settings(cfg, self.realtime)

    def _after_sync(self) -> Callable[[], None] | None:
        return None

    def _finish(self, result: RunResult) -> None:
        """After the loop: every frame of the run in the frame log, and counted."""
        if self.recorder is not None:
            result.link["logged_frames"] = self.recorder.settle()

    def run(self, cfg: dict[str, Any], duration: float, mode: str | None = None,
            trace: LoopListener | None = None, observer: Observer | None = None,
            stop: Callable[[], object] | None = None,
            listeners: Iterable[LoopListener] = ()) -> RunResult:
        """Run the loop for ``duration`` s of bench time.

        :param cfg: the configuration the controller, limits and loop settings come from
            (the rig's bus and nodes are those it was built with).
        :param mode: impedance mode for this run (default: the configuration's).
        :param trace: where the rows go (:class:`~dyrac.loop.trace.Trace` in memory,
            :class:`~dyrac.loop.trace.TraceWriter` to a file): the first listener.
        :param listeners: more :class:`~dyrac.loop.listener.LoopListener` objects
            (telemetry, the experiment's task), told in this order after the trace.
        :param observer: called with the :class:`TeleopLoop` just before it runs (for probes
            such as benchmarks; what watches a run is a listener).
        :param stop: checked every cycle; true halts the run into its safe state (a
            string is the halt's reason, e.g. an interrupt).
        """
        period = self.master.period
        given = ([trace] if trace is not None else []) + list(listeners)
        loop = TeleopLoop(self.master, make_controller(cfg, mode), self._clock(cfg),
                          self._settings(cfg), given, after_sync=self._after_sync(),
                          limiter=limiter_from(cfg, period), events=self.events)
        if observer is not None:
            observer(loop)
        for text in relaxed(cfg):  # the one deliberate loosening, stated where the run is told
            self.events.add("override", "loop", f"relaxed timing (safety.relaxed_timing): {text}", 0.0)
        result = loop.run(cycles_for(duration, period), stop=self._log_stop(stop))
        self._finish(result)
        result.safety_events = self.events.as_list()
        result.faults = self.faults.summary()
        return result

    def _log_stop(self, stop: Callable[[], object] | None) -> Callable[[], object] | None:
        """``stop``, and a frame log that could not be written (the run halts at once)."""
        rec = self.recorder
        if rec is None:
            return stop
        if stop is None:
            return rec.failed
        return lambda: rec.failed() or stop()

    def _close_recorder(self) -> None:
        """Close the frame log; a write that failed is kept in :attr:`log_error` for the report."""
        rec, self.recorder = self.recorder, None
        if rec is not None:
            try:
                rec.close()
            except WriteError as exc:
                self.log_error = exc

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimRig(Rig):
    """The whole bench in one process: the loop and both simulated nodes on one bus.

    Buses are opened per node on a private channel (``inproc`` by default, or
    python-can's ``virtual``), so two rigs in one process never hear each
    other. Lockstep only. On ``inproc`` every frame is stamped with bench
    time (cycle * period).

    :param operator: the simulated operator (default: the configuration's profile).
    :param log: a log file (.blf, .asc, .log, .csv, .trc) that receives every
        frame on the bus.
    :param faults: fault specs (:mod:`dyrac.hal.faults`): each node's bus is
        wrapped with the rules that act on what it sends; babblers join the bus.
    :param protocol: the compiled DBC, when the caller has it already (compiled
        from ``cfg`` otherwise).
    """

    LOG_DRAIN_CYCLES = 64  #: cycles between writes of the frame log

    def __init__(self, cfg: dict[str, Any], operator: Operator | None = None,
                 log: str | LogSpec | None = None, faults: list[str] | tuple[str, ...] | None = None,
                 track_faults: bool = False, protocol: Protocol | None = None) -> None:
        protocol = _protocol(cfg, protocol)
        self.faults = fault_plan(protocol, faults)
        bc = bus_config(cfg)
        if bc.interface not in (INPROC, "virtual"):
            raise ConfigError(f"bus.interface: the in-process bench runs on inproc or virtual, "
                              f"not {bc.interface!r} (use dyrac run with dyrac sim-ecu)")
        period = protocol.period
        bc = BusConfig(interface=bc.interface, channel=f"{bc.channel}-{next(_unique)}", fd=bc.fd)
        holder: dict[str, BenchMaster] = {}

        def bench_time() -> float:
            return holder["m"].cycle * period if "m" in holder else 0.0

        epoch0 = math.floor(time.time())  # a log's times: epoch seconds, bench time from the start

        def frame_time() -> float:  # bench_time() inlined: the bus stamps every frame with it
            return epoch0 + (holder["m"].cycle * period if "m" in holder else 0.0)

        extra = {"clock": frame_time} if bc.interface == INPROC else {}
        self.events = SafetyLog(bench_time)
        self.buses: list[can.BusABC] = []
        self.babblers: list[Babbler] = []
        try:
            spec = LogSpec.of(log)
            if spec is not None:
                self.recorder = FrameRecorder(spec.path, bc, threaded=False, local_ids=_sent_by_loop(protocol),
                                              label=cfg["bus"]["channel"], max_bytes=spec.max_bytes,
                                              max_seconds=spec.max_seconds, **extra)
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

    def service_nodes(self) -> None:
        """Let the simulated nodes (and babblers) take what the loop just sent."""
        for b in self.babblers:
            b.tick()
        self.actuator.endpoint.poll(0.0)
        self.handle.endpoint.poll(0.0)
        if self.recorder is not None:
            self._cycles_since_drain += 1
            if self._cycles_since_drain >= self.LOG_DRAIN_CYCLES:
                self._cycles_since_drain = 0
                self.recorder.drain()

    def _settings(self, cfg: dict[str, Any]) -> LoopSettings:
        # in one process the nodes have answered once they were serviced: waiting longer
        # for a frame that did not come cannot bring it
        return dataclasses.replace(loop_settings(cfg, realtime=False), read_timeout=0.0, node_timeout=0.0)

    def _after_sync(self) -> Callable[[], None]:
        return self.service_nodes

    def _finish(self, result: RunResult) -> None:
        for b in self.buses:
            if isinstance(b, FaultyBus):
                b.flush()
        self.service_nodes()
        super()._finish(result)

    def close(self) -> None:
        self._close_recorder()
        for b in self.buses:
            b.shutdown()
        self.buses = []


class BusRig(Rig):
    """The loop's node on the configured bus; the nodes are elsewhere (devices, processes).

    :param realtime: wall-clock deadlines (the bench) or lockstep (every node
        steps on SYNC as fast as the slowest allows).
    :param log: a frame log of everything on the bus, written by a thread.
    :param faults: fault specs acting on what the loop sends (``node=loop``
        rules only: the other nodes are other processes or real devices).
    """

    def __init__(self, cfg: dict[str, Any], realtime: bool = True, log: str | LogSpec | None = None,
                 faults: list[str] | tuple[str, ...] | None = None,
                 protocol: Protocol | None = None, force: bool = False) -> None:
        protocol = _protocol(cfg, protocol)
        self.faults = fault_plan(protocol, faults)
        foreign = [r.spec for r in self.faults.rules if r.node != "loop" or r.kind == "babble"]
        if foreign:
            raise ConfigError(f"fault {foreign[0]!r}: on a real bus only faults in what the loop "
                              "sends apply (node=loop, no babble)")
        self.realtime = realtime
        self.protocol = protocol
        self._node_timeout = cfg["loop"]["read_timeout_lockstep"]
        bc = bus_config(cfg, protocol)
        spec = LogSpec.of(log)
        # SocketCAN's kernel knows each frame's direction; elsewhere the loop's own frames are T
        local = None if bc.interface == "socketcan" else _sent_by_loop(protocol)
        self.recorder = FrameRecorder(spec.path, bc, threaded=True, local_ids=local,
                                      max_bytes=spec.max_bytes, max_seconds=spec.max_seconds) \
            if spec is not None else None
        try:
            bus: can.BusABC = open_bus(bc)
        except BaseException:
            self.close()
            raise
        self.bus = bus
        # frames keep coming (the nodes' heartbeats) while the run is still being set up: the
        # kernel must queue them all, not drop the newest and break their counters' sequence
        enlarge_receive_buffer(bus)
        if not force:  # a second master where a loop already runs would fight it for the nodes
            from .live import LISTEN_S, describe, traffic_from

            seen = traffic_from(bus, protocol, ("MASTER",))
            if seen:
                self.close()
                raise ConfigError(f"{bc.interface} {bc.channel}: another master is running there "
                                  f"({describe(seen)} frames in {LISTEN_S * 1e3:g} ms); a second loop "
                                  "would fight it for the nodes: stop it, or --force")
        t0 = time.monotonic()
        holder: dict[str, BenchMaster] = {}

        def bench_time() -> float:  # real time: since the rig opened; lockstep: the cycle
            if realtime or "m" not in holder:
                return time.monotonic() - t0
            return holder["m"].cycle * holder["m"].period

        self.events = SafetyLog(bench_time)
        if self.faults.rules:
            bus = FaultyBus(bus, self.faults.rules, bench_time, "loop", self.events)
        ep = Endpoint(bus, cfg["bus"]["max_delta_counter"], "loop", self.events)
        self.master = holder["m"] = BenchMaster(ep, protocol)
        ep.install_filters()

    def _finish(self, result: RunResult) -> None:
        if self.recorder is not None and not self.faults.rules:
            # every frame the loop sent or took is on the bus, so in the log: wait for them all
            # (with loop-side faults some frames it sent never reached the bus)
            st = self.master.endpoint.stats
            result.link["logged_frames"] = self.recorder.settle(at_least=st.tx_frames + st.rx_frames)
            return
        super()._finish(result)

    def verify_identity(self, require: bool = False, timeout: float | None = None) -> list[str]:
        """Ask every node for its identity before enabling anything.

        ``timeout``: s to wait for the answers; by default 0.3 in real time and, in
        lockstep, ``loop.read_timeout_lockstep`` (a loaded machine may take its time,
        only a node that stays silent that long is reported as silent).

        A node whose identity differs from the loaded DBC's raises
        :class:`IdentityError`: the run is refused before any node is
        enabled. A node that never answers (firmware that predates the
        identity frame) is a warning line in the returned list, or an
        :class:`IdentityError` with ``require``.
        """
        if timeout is None:
            timeout = 0.3 if self.realtime else self._node_timeout
        bad, silent = identity_findings(self.protocol, self.master.identify(timeout))
        if bad:
            raise IdentityError(f"{bad[0]}: refusing to enable it")
        if silent and require:
            raise IdentityError(f"{silent[0]}; --require-identity refuses to enable it")
        return silent

    def close(self) -> None:
        bus = getattr(self, "bus", None)
        if bus is not None:
            bus.shutdown()
            del self.bus
        self._close_recorder()


def _sent_by_loop(protocol: Any) -> frozenset[int]:
    """Frame ids the loop's node (the DBC's MASTER) sends: T in a frame log written beside it."""
    return frozenset(m.frame_id for m in protocol.messages if "MASTER" in m.senders)
