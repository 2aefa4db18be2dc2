"""The 1 kHz loop: read every input, update the controller, write every output.

One cycle ``k`` (bench time t = k * period):

1. ``clock.wait(k)``: real time sleeps to the deadline; lockstep returns.
2. SYNC(k) out. Every node samples its state on it and sends it.
3. read: take frames until every cyclic input of this cycle arrived, or the
   read timeout passed (inputs that did not come are counted as missing).
4. update: the pure controller turns measurements into commands.
5. write: the cycle's commands in one batch, plus due heartbeat, lifecycle
   and environment frames. Nodes apply them on SYNC(k+1).

Start-up: the loop asks every node to CONFIGURE, then ENABLE, while cycling
(commands are ignored by nodes that are not enabled), and asks again every
``STARTUP_RETRY_CYCLES`` for what a node still lacks. If a node has not
reached ENABLED within ``startup_timeout``, the run stops and says why.

End of a run: after the last cycle the loop holds the joint, softens the
tool and asks every node to DISABLE, cycling until they report it (at most
``HALT_CYCLES``; these cycles are not counted or traced), so a run never
leaves a device enabled behind it.

Supervision: a node reporting FAULT, or any cyclic input missing for
``stale_cycles`` cycles in a row, halts the run: the loop commands zero
handle torque, a joint hold at the last motor position and the soft
impedance, asks every node to DISABLE, sends that for a few more cycles and
stops with ``stop_reason`` set. Nothing raises out of a cycle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from dyrac.dbc import E2EStatus, Fault, NodeCommand, NodeState, NodeTarget
from dyrac.hal.devices import BenchMaster
from dyrac.hal.events import SafetyLog

from .clock import LockstepClock, RealTimeClock, TimingStats
from .controller import ControllerState, Measurements, TeleopController
from .limits import CommandLimiter
from .trace import Trace

HALT_CYCLES = 20  #: cycles the halt commands are sent before the run ends
STARTUP_RETRY_CYCLES = 25  #: cycles between repeats of lifecycle requests during start-up


@dataclass(frozen=True)
class LoopSettings:
    read_timeout: float = 0.2  #: s to wait for a cycle's inputs after SYNC
    stale_cycles: int = 3  #: consecutive cycles with a missing input -> halt
    startup_timeout: float = 0.5  #: s of bench time for nodes to reach ENABLED
    halt_stiffness: float = 10.0  #: N m/rad commanded when halting
    halt_damping: float = 0.5  #: N m s/rad commanded when halting
    wall_enabled: bool = False
    wall_position: float = 0.3  #: rad


@dataclass
class RunResult:
    """What a run did; ``summary()`` is the ``--json`` output."""

    mode: str
    clock: str
    cycles: int
    sim_time_s: float
    wall_time_s: float
    timing: TimingStats
    stop_reason: str | None
    missing_inputs: int
    node_states: dict[str, str]
    link: dict[str, object] = field(default_factory=dict)
    safety_events: list[dict[str, object]] = field(default_factory=list)
    faults: list[dict[str, object]] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    def summary(self) -> dict[str, object]:
        t = self.timing
        return {
            "mode": self.mode,
            "clock": self.clock,
            "cycles": self.cycles,
            "sim_time_s": round(self.sim_time_s, 6),
            "wall_time_s": round(self.wall_time_s, 6),
            "realtime_factor": round(self.realtime_factor, 3),
            "overruns": t.overruns,
            "timing": {k: (round(v, 9) if isinstance(v, float) else v) for k, v in t.as_dict().items()},
            "missing_inputs": self.missing_inputs,
            "stop_reason": self.stop_reason,
            "node_states": self.node_states,
            "link": self.link,
            "safety_events": self.safety_events,
            "faults": self.faults,
        }


def _node_text(name: str, state: NodeState, faults: Fault) -> str:
    bits = "|".join(f.name for f in Fault if f in faults) or "no faults"
    return f"{name} {state.name} ({bits})"


class TeleopLoop:
    """Runs ``controller`` over ``master``'s bus, paced by ``clock``.

    :param after_sync: called right after SYNC is sent; the in-process bench
        passes the simulated nodes' service here so they answer within the
        cycle without threads.
    :param trace: filled with one row per cycle when given.
    :param limiter: limits applied to every command after the controller
        (:mod:`dyrac.loop.limits`); a non-finite command halts the run.
    :param events: the run's safety event log.
    :param on_cycle: called at the end of every cycle with that cycle's row
        (the trace's :data:`~dyrac.loop.trace.COLUMNS`); the experiment's task logic
        and on-the-fly measures run here. It runs inside the cycle: it must be
        short and must not raise. Unset, it costs nothing.
    """

    def __init__(self, master: BenchMaster, controller: TeleopController,
                 clock: LockstepClock | RealTimeClock, settings: LoopSettings = LoopSettings(),
                 trace: Trace | None = None, after_sync: Callable[[], None] | None = None,
                 on_cycle: Callable[[tuple[float, ...]], None] | None = None,
                 limiter: CommandLimiter | None = None, events: SafetyLog | None = None) -> None:
        self.master = master
        self.limiter = limiter
        self.events = events
        self.controller = controller
        self.clock = clock
        self.settings = settings
        self.trace = trace
        self.after_sync = after_sync
        self.on_cycle = on_cycle
        self.stop_reason: str | None = None

    def _halt_reason(self, missing_run: int, missing_names: str) -> str | None:
        for name, node in (("actuator", self.master.actuator), ("handle", self.master.handle)):
            st = node.status
            if st.state == NodeState.FAULT:
                return _node_text(name, st.state, st.faults)
        if missing_run >= self.settings.stale_cycles:
            return f"feedback stale: {missing_names} missing for {missing_run} cycles"
        return None

    def _retry_startup(self) -> None:
        """Ask again for the transitions a node still lacks (lost or refused requests).

        A lifecycle request is an event frame: if it is lost, or refused (a node
        that heard an earlier loop takes a new loop's counter only after three
        frames in sequence), nothing would repeat it. A node in FAULT is left
        alone: its fault is latched until someone resets it on purpose.
        """
        m = self.master
        if m.pending_requests:
            return
        for node in (m.actuator, m.handle):
            state = node.status.state
            if state in (NodeState.BOOT, NodeState.DISABLED):
                m.request(node.target, NodeCommand.CONFIGURE)
                m.request(node.target, NodeCommand.ENABLE)
            elif state == NodeState.READY:
                m.request(node.target, NodeCommand.ENABLE)

    def _shutdown(self, k: int, hold: float) -> None:
        """After the last cycle: hold, go soft, DISABLE every node, until they say so.

        These cycles go on the bus (paced by the same clock) but are neither
        counted nor traced: they belong to no run time the user asked for.
        """
        m, s = self.master, self.settings
        m.request(NodeTarget.ALL, NodeCommand.DISABLE)
        nodes = (m.handle, m.actuator)
        for _ in range(HALT_CYCLES):
            self.clock.wait(k)
            m.sync(k)
            if self.after_sync is not None:
                self.after_sync()
            m.read(s.read_timeout)
            m.write(k, [m.handle.torque_command(0.0), m.actuator.position_command(hold),
                        m.actuator.impedance_command(s.halt_stiffness, s.halt_damping)])
            k += 1
            if m.pending_requests == 0 and all(
                    n.status.state in (NodeState.DISABLED, NodeState.FAULT) for n in nodes):
                break

    def run(self, cycles: int, stop: Callable[[], bool] | None = None) -> RunResult:
        """Run ``cycles`` cycles (fewer if halted, or when ``stop()`` turns true)."""
        m = self.master
        s = self.settings
        ctl = self.controller
        clock = self.clock
        period = m.period
        handle, act = m.handle, m.actuator
        rx_h, rx_j, rx_k = handle.rx_state, act.rx_joint, act.rx_stiffness
        st_h, st_a = handle.rx_status, act.rx_status
        trace_append = self.trace.append if self.trace is not None else None
        on_cycle = self.on_cycle
        after_sync = self.after_sync
        read_timeout = s.read_timeout
        startup_cycles = max(1, round(s.startup_timeout / period))

        m.set_environment(s.wall_position, s.wall_enabled)
        m.request(NodeTarget.ALL, NodeCommand.CONFIGURE)
        m.request(NodeTarget.ALL, NodeCommand.ENABLE)
        m.state = NodeState.ENABLED
        limiter = self.limiter
        events = self.events
        limited_seen = 0

        cstate: ControllerState | None = None
        missing_total = 0
        missing_run = 0
        runs = {rx: 0 for rx in m.cyclic_inputs}  # consecutive misses per cyclic input
        status_seen = (-1, -1)
        enabled = False
        halt_at: int | None = None
        hold = 0.0
        k = 0
        wall0 = time.perf_counter()
        clock.start()
        try:
            while k < cycles:
                clock.wait(k)
                t = k * period
                m.sync(k)
                if after_sync is not None:
                    after_sync()
                missing = m.read(read_timeout)
                hp, hv, ht = rx_h.values
                mp, tp, tv, sp = rx_j.values
                kk, bb = rx_k.values
                meas = Measurements(hp, hv, mp, tp, tv, sp, kk, bb)
                if cstate is None:
                    cstate = ctl.initial_state(meas)
                cstate, cmd = ctl.update(cstate, meas, t, period)
                if limiter is not None:
                    if k == 0:
                        limiter.reset(mp)
                    limited = limiter.apply(cmd)
                    if limited is None:
                        if halt_at is None:
                            halt_at, hold = k, mp
                            self.stop_reason = f"controller output not finite at t = {t:.3f} s: {cmd}"
                            m.request(NodeTarget.ALL, NodeCommand.DISABLE)
                            if events is not None:
                                events.add("safe_state", "loop", self.stop_reason, t)
                    else:
                        cmd = limited
                        if events is not None and limiter.limited != limited_seen:
                            if not limited_seen:
                                events.add("limited", "loop", f"command clamped: {cmd}", t)
                            limited_seen = limiter.limited
                if missing:
                    # consecutive misses per input: an input is stale after stale_cycles
                    missing_total += len(missing)
                    for rx in missing:
                        rx.e2e.counts[E2EStatus.NO_NEW_DATA] += 1
                        if not runs[rx] and events is not None:
                            events.add("detected", "loop", f"NO_NEW_DATA: {rx.codec.name}", t)
                    for rx in runs:
                        runs[rx] = runs[rx] + 1 if rx in missing else 0
                    missing_run = max(runs.values())
                elif missing_run:
                    for rx in runs:
                        runs[rx] = 0
                    missing_run = 0

                if halt_at is None:
                    seen = (st_h.updates, st_a.updates)
                    if seen != status_seen or missing_run:
                        status_seen = seen
                        if not enabled:
                            enabled = (handle.status.state == NodeState.ENABLED
                                       and act.status.state == NodeState.ENABLED)
                        reason = self._halt_reason(missing_run, ", ".join(
                            rx.codec.name for rx, n in runs.items() if n == missing_run))
                        if reason is not None:
                            halt_at, hold = k, mp
                            self.stop_reason = reason
                            m.request(NodeTarget.ALL, NodeCommand.DISABLE)
                            if events is not None:
                                events.add("safe_state", "loop", f"halted: {reason}", t)
                    if not enabled and halt_at is None and k % STARTUP_RETRY_CYCLES == 0 and k:
                        self._retry_startup()
                    if not enabled and halt_at is None and k >= startup_cycles:
                        halt_at, hold = k, mp
                        self.stop_reason = "start-up: " + "; ".join(
                            _node_text(n, d.status.state, d.status.faults)
                            for n, d in (("actuator", act), ("handle", handle))
                            if d.status.state != NodeState.ENABLED) + " after " \
                            f"{s.startup_timeout:g} s"
                    if stop is not None and stop():
                        halt_at, hold = k, mp
                        m.request(NodeTarget.ALL, NodeCommand.DISABLE)
                if halt_at is None:
                    tau, q, ks, bs = cmd
                else:
                    tau, q, ks, bs = 0.0, hold, s.halt_stiffness, s.halt_damping
                m.write(k, [handle.torque_command(tau), act.position_command(q),
                            act.impedance_command(ks, bs)])
                if trace_append is not None or on_cycle is not None:
                    row = (t, k, hp, hv, tau, ht, q, mp, tp, tv, ks, kk, bs, bb, sp,
                           abs(cstate.handle_vel_f), len(missing))
                    if trace_append is not None:
                        trace_append(row)
                    if on_cycle is not None:
                        on_cycle(row)
                k += 1
                if halt_at is not None and k - halt_at >= HALT_CYCLES and m.pending_requests == 0:
                    break
        except Exception as exc:  # never out of the cycle: halt into the safe commands
            self.stop_reason = f"internal error in cycle {k}: {type(exc).__name__}: {exc}"
            if events is not None:
                events.add("safe_state", "loop", self.stop_reason, k * period)
            halt_at = halt_at if halt_at is not None else k
            try:
                self._shutdown(k, rx_j.values[0])
            except Exception:
                pass
        wall = time.perf_counter() - wall0
        if not enabled and self.stop_reason is None:
            # a run shorter than the start-up timeout must say so too
            self.stop_reason = "start-up: " + "; ".join(
                _node_text(n, d.status.state, d.status.faults)
                for n, d in (("actuator", act), ("handle", handle))
                if d.status.state != NodeState.ENABLED) + f" at the end of the run ({k} cycles)"
        if halt_at is None:
            self._shutdown(k, rx_j.values[0])
        m.state = NodeState.DISABLED
        ep = m.endpoint
        return RunResult(
            mode=ctl.law.mode, clock="realtime" if clock.realtime else "lockstep", cycles=k,
            sim_time_s=k * period, wall_time_s=wall, timing=clock.stats(k),
            stop_reason=self.stop_reason, missing_inputs=missing_total,
            node_states={n: _node_text(n, d.status.state, d.status.faults)
                         for n, d in (("actuator", act), ("handle", handle))},
            link={"rx_frames": ep.stats.rx_frames, "tx_frames": ep.stats.tx_frames,
                  "tx_errors": ep.stats.tx_errors, "error_frames": ep.stats.error_frames,
                  "unknown_ids": ep.stats.unknown_ids, "refused_frames": ep.refused()})
