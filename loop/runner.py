"""The 1 kHz loop: read every input, update the controller, write every output.

One cycle ``k`` (bench time t = k * period), :meth:`TeleopLoop.step`:

1. ``clock.wait(k)``: real time sleeps to the deadline; lockstep returns.
2. SYNC(k) out. Every node samples its state on it and sends it.
3. read: hal takes frames until every cyclic input of this cycle arrived, or
   the read timeout passed (real time; in lockstep over a bus there is no
   deadline, only a node that stopped answering ends the wait), and returns typed measurements, the inputs that
   did not come and the node status changes it saw
   (:meth:`dyrac.hal.devices.BenchMaster.read`).
4. update: the pure controller turns measurements into commands; the
   limiter bounds them; supervision may turn the run to halting.
5. write: the cycle's commands, a value, to hal, which sends them in one
   batch with due heartbeat, lifecycle and environment frames. Nodes apply
   them on SYNC(k+1).
6. the cycle's :class:`~dyrac.loop.trace.CycleRow` to the listeners.

A run is a small lifecycle (:class:`Phase`)::

    STARTING --both nodes ENABLED--> ACTIVE --last cycle--> shutdown --> DONE
        |                              |
        +---------- halt(reason) ------+--> HALTING --HALT_CYCLES--> DONE

STARTING: the loop asks every node to CONFIGURE, then ENABLE, while cycling
(commands are ignored by nodes that are not enabled), and asks again every
``STARTUP_RETRY_CYCLES`` for what a node still lacks. A node not ENABLED
within ``startup_timeout`` halts the run.

HALTING: one path, :meth:`TeleopLoop.halt`, whatever the cause (a node in
FAULT, an input missing for ``stale_cycles`` cycles in a row, a non-finite
command, the start-up timeout, an error in the cycle, the caller's
``stop``): it records the reason once, asks every node to DISABLE and logs
the safe state; the loop then commands zero handle torque, a joint hold at
the last motor position and the soft impedance for ``HALT_CYCLES`` more
cycles (traced) and stops. Nothing raises out of a cycle.

End of a run: after the last cycle the loop holds the joint, softens the
tool and asks every node to DISABLE, cycling until they report it (at most
``HALT_CYCLES``; these cycles are not counted or traced), so a run never
leaves a device enabled behind it.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from dyrac.dbc import NodeCommand, NodeState, NodeTarget
from dyrac.hal.devices import BenchMaster, Commands
from dyrac.hal.events import SafetyLog

from .clock import LockstepClock, RealTimeClock, TimingStats
from .controller import ControllerState, TeleopController
from .limits import CommandLimiter
from .listener import LoopListener, overridden
from .row import CycleRow
from .supervision import motion_reason, motion_within

_new = tuple.__new__  # a NamedTuple from a tuple without argument parsing (1 kHz path)

HALT_CYCLES = 20  #: cycles the halt commands are sent before the run ends
STARTUP_RETRY_CYCLES = 25  #: cycles between repeats of lifecycle requests during start-up


@dataclass(frozen=True)
class LoopSettings:
    read_timeout: float = 0.2  #: s to wait for a cycle's inputs after SYNC (a deadline: real time)
    #: lockstep over a bus (> 0): wait for every input as long as it takes; a node that sent
    #: none of its inputs for this many s of wall time is gone (BenchMaster.read)
    node_timeout: float = 0.0
    stale_cycles: int = 3  #: consecutive cycles with a missing input -> halt
    startup_timeout: float = 0.5  #: s of bench time for nodes to reach ENABLED
    halt_stiffness: float = 10.0  #: N m/rad commanded when halting
    halt_damping: float = 0.5  #: N m s/rad commanded when halting
    wall_enabled: bool = False
    wall_position: float = 0.3  #: rad
    #: motion supervision (the safety envelope's [motion]): beyond any, the run halts
    position_limit: float = 2.8  #: rad, handle and tool positions within +-this
    velocity_limit: float = 60.0  #: rad/s, handle and tool velocities within +-this
    tracking_error: float = 2.0  #: rad, |handle position - tool position| at most this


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


class Phase(enum.Enum):
    """Where a run is in its lifecycle."""

    STARTING = "starting"  #: asking the nodes to enable; commands are sent but not yet applied
    ACTIVE = "active"  #: both nodes ENABLED: the controller drives them
    HALTING = "halting"  #: safe commands, every node asked to DISABLE
    DONE = "done"


_STARTING, _ACTIVE, _HALTING = Phase.STARTING, Phase.ACTIVE, Phase.HALTING  # module constants: no attribute lookups per cycle


def _stop_text(value: object) -> str | None:
    """A ``stop()`` result as a halt reason: a string says why, ``True`` is a plain stop."""
    return value if isinstance(value, str) else None


class TeleopLoop:
    """Runs ``controller`` over ``master``'s bus, paced by ``clock``.

    :param listeners: told about the run as it goes (:class:`~dyrac.loop.listener.LoopListener`):
        the trace, telemetry, the experiment's task and measures. Given here, when the loop is
        built; the loop calls only the hooks a listener overrides.
    :param after_sync: called right after SYNC is sent; the in-process bench
        passes the simulated nodes' service here so they answer within the
        cycle without threads.
    :param limiter: limits applied to every command after the controller
        (:mod:`dyrac.loop.limits`); a non-finite command halts the run.
    :param events: the run's safety event log.
    """

    def __init__(self, master: BenchMaster, controller: TeleopController,
                 clock: LockstepClock | RealTimeClock, settings: LoopSettings = LoopSettings(),
                 listeners: Iterable[LoopListener] = (),
                 after_sync: Callable[[], None] | None = None,
                 limiter: CommandLimiter | None = None, events: SafetyLog | None = None) -> None:
        self.master = master
        self.limiter = limiter
        self.events = events
        self.controller = controller
        self.clock = clock
        self.settings = settings
        self.after_sync = after_sync
        self.listeners = tuple(listeners)
        self.period = master.period
        self.phase = Phase.STARTING
        self.stop_reason: str | None = None
        self.cycles = 0  #: cycles run so far (traced)
        self._halt_at: int | None = None
        self._safe = Commands(0.0, 0.0, settings.halt_stiffness, settings.halt_damping)
        self._motion = (settings.position_limit, settings.velocity_limit, settings.tracking_error)

    # -- the one halt path ---------------------------------------------------------------
    def halt(self, k: int, reason: str | None, hold: float) -> None:
        """Begin halting in cycle ``k``: joint hold at ``hold`` rad, soft impedance, DISABLE all.

        The first call records ``reason`` (None: a requested stop, not a failure) and
        tells the listeners; later calls only fill in a reason a plain stop left empty.
        """
        if self._halt_at is not None:
            if reason is not None and self.stop_reason is None:
                self.stop_reason = reason
                self._log_halt(k, reason)
            return
        self._halt_at = k
        self.phase = Phase.HALTING
        self.stop_reason = reason
        s = self.settings
        self._safe = Commands(0.0, hold, s.halt_stiffness, s.halt_damping)
        self.master.request(NodeTarget.ALL, NodeCommand.DISABLE)
        if reason is not None:
            self._log_halt(k, reason)
        for fn in self._on_halt:
            fn(k, reason)

    def _log_halt(self, k: int, reason: str) -> None:
        if self.events is not None:
            self.events.add("safe_state", "loop", f"halted: {reason}", k * self.period)

    def _halt_reason(self) -> str | None:
        m = self.master
        for node in m.nodes:
            st = node.status
            if st.state == NodeState.FAULT:
                return node.text()
        if m.endpoint.tripped is not None:
            return m.endpoint.anomaly_text()
        if m.missing_run >= self.settings.stale_cycles:
            return (f"feedback stale: {', '.join(m.stale_inputs())} missing for "
                    f"{m.missing_run} cycles")
        return None

    def _motion_reason(self, meas: tuple[Any, ...]) -> str:
        """Which measurement left the envelope's motion figures (the halt reason)."""
        hp, hv, _, _, tp, tv = meas[:6]
        return motion_reason(hp, hv, tp, tv, *self._motion)

    def _not_enabled(self) -> str:
        return "; ".join(n.text() for n in self.master.nodes if n.status.state != NodeState.ENABLED)

    # -- start-up ---------------------------------------------------------------------------
    def _begin(self, stop: Callable[[], object] | None) -> None:
        """Per-run state, the start-up requests, the listeners' hooks."""
        m, s = self.master, self.settings
        self.phase = Phase.STARTING
        self.stop_reason = None
        self.cycles = 0
        self._halt_at = None
        self._stop = stop
        self._cstate: ControllerState | None = None
        self._limited_seen = 0
        self._missing = 0
        self._startup_cycles = max(1, round(s.startup_timeout / self.period))
        self._on_cycle = overridden(self.listeners, "on_cycle")
        self._on_node = overridden(self.listeners, "on_node_state")
        self._on_halt = overridden(self.listeners, "on_halt")
        m.begin()
        m.endpoint.set_late_cycles(s.stale_cycles)  # late within the stale limit: only missing
        m.set_environment(s.wall_position, s.wall_enabled)
        m.request(NodeTarget.ALL, NodeCommand.CONFIGURE)
        m.request(NodeTarget.ALL, NodeCommand.ENABLE)
        m.state = NodeState.ENABLED
        for fn in overridden(self.listeners, "on_start"):
            fn(self)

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
        for node in m.nodes:
            state = node.status.state
            if state in (NodeState.BOOT, NodeState.DISABLED):
                m.request(node.target, NodeCommand.CONFIGURE)
                m.request(node.target, NodeCommand.ENABLE)
            elif state == NodeState.READY:
                m.request(node.target, NodeCommand.ENABLE)

    def _supervise(self, k: int, hold: float) -> None:
        """After a status change or a missing input: enabled yet? a reason to halt?"""
        if self.phase is Phase.STARTING and all(
                n.status.state == NodeState.ENABLED for n in self.master.nodes):
            self.phase = Phase.ACTIVE
        reason = self._halt_reason()
        if reason is not None:
            self.halt(k, reason, hold)

    def _starting(self, k: int, hold: float) -> None:
        if k % STARTUP_RETRY_CYCLES == 0 and k:
            self._retry_startup()
        if k >= self._startup_cycles:
            self.halt(k, f"start-up: {self._not_enabled()} after "
                      f"{self.settings.startup_timeout:g} s", hold)

    # -- one cycle --------------------------------------------------------------------------
    def step(self, k: int) -> None:
        """Cycle ``k``: wait, SYNC, read, update, write, tell the listeners."""
        m = self.master
        self.clock.wait(k)
        period = self.period
        t = k * period
        m.sync(k)
        if self.after_sync is not None:
            self.after_sync()
        s = self.settings
        # halting: a node that stopped answering is not waited for again
        meas, missing, changes = m.read(k, s.read_timeout, s.node_timeout, self.phase is not _HALTING)
        if changes:
            for node, status in changes:
                for fn in self._on_node:
                    fn(k, node, status)
        if missing:
            self._missing += len(missing)
        hp, hv, ht, mp, tp, tv, sp, kk, bb = meas  # one unpack: locals are the cheapest reads
        ctl = self.controller
        cstate = self._cstate
        if cstate is None:
            cstate = ctl.initial_state(meas)
        cstate, cmd = ctl.update(cstate, meas, t, period)
        self._cstate = cstate
        limiter = self.limiter
        if limiter is not None:
            if k == 0:
                limiter.reset(mp)
            limited = limiter.apply(cmd)
            if limited is None:
                self.halt(k, f"controller output not finite at t = {t:.3f} s: {cmd}", mp)
            else:
                cmd = limited
                if limiter.limited != self._limited_seen:
                    if not self._limited_seen and self.events is not None:
                        self.events.add("limited", "loop", f"command clamped: {cmd}", t)
                    self._limited_seen = limiter.limited
        phase = self.phase
        if phase is not _HALTING:
            if changes or m.missing_run or m.endpoint.tripped is not None:
                self._supervise(k, mp)
            if self.phase is _STARTING:
                self._starting(k, mp)
            elif self.phase is _ACTIVE:
                pl, vl, te = self._motion
                if not motion_within(hp, hv, tp, tv, pl, vl, te):  # the batch engines' rule too
                    self.halt(k, self._motion_reason(meas), mp)
            if self._stop is not None and self.phase is not _HALTING:
                why = self._stop()
                if why:
                    self.halt(k, _stop_text(why), mp)
            phase = self.phase
        if phase is _HALTING:
            cmd = self._safe
        m.write(k, cmd)
        if self._on_cycle:
            tau, q, ks, bs = cmd
            # built with tuple.__new__: no argument parsing for 17 fields (1 kHz path)
            row = _new(CycleRow, (t, k, hp, hv, tau, ht, q, mp, tp, tv, ks, kk, bs, bb, sp,
                                  abs(cstate.handle_vel_f), len(missing)))
            for fn in self._on_cycle:
                fn(row)
        halt_at = self._halt_at
        if phase is _HALTING and halt_at is not None and k + 1 - halt_at >= HALT_CYCLES \
                and m.pending_requests == 0:
            self.phase = Phase.DONE

    def _shutdown(self, k: int) -> None:
        """After the last cycle: hold, go soft, DISABLE every node, until they say so.

        These cycles go on the bus (paced by the same clock) but are neither
        counted nor traced: they belong to no run time the user asked for.
        """
        m, s = self.master, self.settings
        safe = Commands(0.0, m.actuator.joint.motor_position, s.halt_stiffness, s.halt_damping)
        m.request(NodeTarget.ALL, NodeCommand.DISABLE)
        end = k  # changes seen now are told as of the run's end
        for _ in range(HALT_CYCLES):
            self.clock.wait(k)
            m.sync(k)
            if self.after_sync is not None:
                self.after_sync()
            changes = m.read(k, s.read_timeout, s.node_timeout, False).changes
            for node, status in changes:
                for fn in self._on_node:
                    fn(end, node, status)
            m.write(k, safe)
            k += 1
            if m.pending_requests == 0 and all(
                    n.status.state in (NodeState.DISABLED, NodeState.FAULT) for n in m.nodes):
                break

    # -- a run ------------------------------------------------------------------------------
    def run(self, cycles: int, stop: Callable[[], object] | None = None) -> RunResult:
        """Run ``cycles`` cycles (fewer if halted, or when ``stop()`` turns true).

        ``stop()`` may return a string: the run halts with it as its reason
        (an interrupt says so); ``True`` halts it without one.
        """
        m = self.master
        self._begin(stop)
        clock = self.clock
        k = 0
        wall0 = time.perf_counter()
        clock.start()
        step = self.step  # bound once (1 kHz path)
        done = Phase.DONE
        try:
            while k < cycles:
                step(k)
                k += 1
                if self.phase is done:
                    break
        except Exception as exc:  # never out of the cycle: halt into the safe commands
            self.cycles = k
            self.halt(k, f"internal error in cycle {k}: {type(exc).__name__}: {exc}",
                      m.actuator.joint.motor_position)
            self._safe_shutdown(k)
        else:
            self.cycles = k
            halted = self._halt_at is not None
            if self.phase is Phase.STARTING:  # a run shorter than the start-up timeout says so too
                self.halt(k, f"start-up: {self._not_enabled()} at the end of the run ({k} cycles)",
                          m.actuator.joint.motor_position)
            if not halted:
                self._safe_shutdown(k)
        wall = time.perf_counter() - wall0
        self.phase = Phase.DONE
        m.state = NodeState.DISABLED
        ep = m.endpoint
        result = RunResult(
            mode=self.controller.law.mode, clock="realtime" if clock.realtime else "lockstep",
            cycles=k, sim_time_s=k * self.period, wall_time_s=wall, timing=clock.stats(k),
            stop_reason=self.stop_reason, missing_inputs=self._missing,
            node_states={n.name: n.text() for n in m.nodes},
            link={"rx_frames": ep.stats.rx_frames, "tx_frames": ep.stats.tx_frames,
                  "tx_errors": ep.stats.tx_errors, "error_frames": ep.stats.error_frames,
                  "unknown_ids": ep.stats.unknown_ids, "refused_frames": ep.refused()})
        for fn in overridden(self.listeners, "on_end"):
            fn(result)
        return result

    def _safe_shutdown(self, k: int) -> None:
        try:
            self._shutdown(k)
        except Exception as exc:  # the bus itself failed: report it, never raise
            if self.events is not None:
                self.events.add("detected", "loop", f"shutdown failed: {type(exc).__name__}: {exc}",
                                k * self.period)
