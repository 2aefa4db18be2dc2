"""The numpy batch engine: many runs of the in-process bench at once, as arrays; the reference.

:class:`BatchBench` runs ``width`` lanes side by side in lockstep; each lane
is one run of the bench (a block of the study, a sweep's trial) and takes
the next :class:`Lane` from a queue when its run ends. Every cycle does for
all lanes at once what :class:`~dyrac.harness.rig.SimRig` does for one:

1. every node samples its state and the loop reads it: each value
   quantised to its DBC signal's scale and range
   (:func:`dyrac.dbc.codec.quantize`, the codec's own rule);
2. the nodes advance their physics by one period with the commands of the
   previous cycle (the one-cycle command delay: nodes apply commands at the
   next SYNC): :class:`~dyrac.sim_ecu.model.ActuatorBatch`, the handle
   (:func:`~dyrac.sim_ecu.model.handle_step`) pulled by the lane's operator;
3. the controller (:class:`~dyrac.loop.controller.TeleopController`, the same
   object as on the bus: its arithmetic is elementwise) and each lane's
   impedance law (:mod:`dyrac.loop.impedance`) turn the measurements into
   commands, limited as on the bus (:class:`~dyrac.loop.limits.BatchLimiter`);
   the commands are quantised as their frames would carry them;
4. each lane's ``on_cycle`` hook gets the cycle's row (the trace's columns),
   exactly as :class:`~dyrac.loop.runner.TeleopLoop` gives it; a task, a
   measure, a synthetic participant run there unchanged.

The bus path's start-up is reproduced cycle for cycle: the lifecycle
requests go out one per ``NODE_CTRL`` minimum interval (CONFIGURE in cycle
0, ENABLE in cycle ``gap``), the nodes are ENABLED on SYNC ``gap + 1`` and
apply the loop's commands from SYNC ``gap + 2`` on; until then the actuator
holds with the safe impedance and the handle's motor is off. An environment
(wall) change made in cycle k's hook goes out with cycle k+1's commands and
acts from SYNC k+2, as on the bus. ``tests/test_batch.py`` runs the same
trials both ways and compares the traces.

Supervision is the loop's: the safety envelope's ``[motion]`` figures, read
through :func:`~dyrac.harness.parts.loop_settings` as the bus path reads
them, judged by the loop's own rule
(:func:`dyrac.loop.supervision.motion_within`) on the same quantised
measurements, from the SYNC the nodes enable on (the cycle in which the loop
sees them ENABLED and begins to supervise). A lane that breaches ends with
that cycle, whose row holds the halt commands as the loop's does, and its
:class:`LaneResult` holds the loop's halt reason (``halted``); so does a lane
whose commands turn non-finite. The loop supervises a cycle before it asks
``stop()``, so a lane whose ``stop`` turned true is also judged on the
samples of the cycle after (:meth:`BatchBench._after_stop`).

What the batch does not have is what exists only in frames: no counter,
checksum, data id or SYNC cycle travels, so there is no E2E check and no E2E
window (the window counts anomalous frames: lost, late, repeated or
corrupted ones, and the batch passes values, not frames), no freshness, no
missing input and so no stale-input halt, and no node lifecycle beyond the
start-up (no watchdog, no FAULT). Nor does a lane send the twenty halt
cycles a run on the bus sends after a halt or after its task ended: a lane
ends with the cycle in which it halted, or in which its ``stop`` turned
true. It is for simulated studies and sweeps; the bus path stays what the
bench and every fault test of frames use.

Why it exists: it is the compiled engine's reference
(:mod:`dyrac.experiment.simulation.kernel`, which runs studies, sweeps and fits).
It runs any lane (a scripted operator, or a study block with its own task
and participant objects) through the bus path's own Python functions and
objects, its hooks called every cycle, without frames, a few times faster
than the bus path; numpy's elementwise float64 operations are the IEEE
operations Python's floats do. ``tests/test_batch.py`` holds it to the bus
path and the compiled engine to it, bit for bit, over more blocks, tasks
and learners than the bus path could run in the tests' time. No command
runs on it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, cast

import numpy as np

from dyrac.dbc import Protocol
from dyrac.dbc.codec import quantize
from dyrac.loop.controller import ControllerState, Measurements, TeleopController
from dyrac.loop.impedance import Law
from dyrac.loop.limits import BatchLimiter, Limits
from dyrac.loop.row import CycleRow
from dyrac.loop.supervision import motion_reason, motion_within
from dyrac.loop.trace import Trace
from dyrac.sim_ecu.model import ActuatorBatch, ActuatorParams, handle_step
from dyrac.sim_ecu.operators import Operator

from .parts import actuator_params, law_from, limiter_from, loop_settings, make_controller, protocol_from


@dataclass
class Lane:
    """One run in the batch: what the bus path's ``SimRig.run`` would be given.

    :param law: the impedance law (:func:`dyrac.harness.parts.law_from`).
    :param operator: the hand on the handle (intent and arm impedance).
    :param cycles: the most cycles the run may take (``cycles_for(duration)``).
    :param on_cycle: called with every cycle's row (the trace's columns).
    :param on_start: called with the lane's :class:`LaneControl` (to switch the
        wall) when the lane takes its slot, before its first cycle.
    :param stop: checked after every cycle's hook; true ends the run.
    :param limits: the command limits (default: the bench's configuration).
    :param stiffness_cutoff_hz: the stiffness motor's bandwidth (default: the configuration's).
    :param trace: filled with one row per cycle when given.
    :param wall: the environment at the start, (position, enabled).
    :param tag: anything the caller wants back with the result.
    """

    law: Law
    operator: Operator
    cycles: int
    on_cycle: Callable[[CycleRow], None] | None = None
    on_start: Callable[["LaneControl"], None] | None = None
    stop: Callable[[], bool] | None = None
    limits: Limits | None = None
    stiffness_cutoff_hz: float | None = None
    trace: Trace | None = None
    wall: tuple[float, bool] = (0.3, False)
    tag: Any = None


@dataclass
class LaneResult:
    lane: Lane
    cycles: int  #: cycles run
    sim_time_s: float
    stopped: bool  #: ``stop`` turned true (else the cycle cap ended it)
    #: why the run halted, as the bus path's ``stop_reason`` says it (motion beyond the safety
    #: envelope, a non-finite command); None: it ran to its stop or its cycle cap
    halted: str | None = None


@dataclass
class LaneControl:
    """What a lane's hook may do to its bench: the wall (``set_environment``)."""

    slot: int
    bench: "BatchBench"
    pending: deque[tuple[Any, ...]] = field(default_factory=deque)

    def set_environment(self, wall_position: float, wall_enabled: bool) -> None:
        """As :meth:`dyrac.hal.devices.BenchMaster.set_environment`: acts from the SYNC after next."""
        b = self.bench
        k = int(b.k[self.slot])
        if self.pending and self.pending[-1][0] == k + 2:
            self.pending.pop()  # a second change in the same cycle replaces the first
        self.pending.append((k + 2, float(wall_position), bool(wall_enabled)))
        b._env_pending.add(self.slot)


class BatchBench:
    """``width`` lanes of the simulated bench in lockstep, from one configuration.

    The configuration gives everything but what a :class:`Lane` sets: the
    controller's gains, the DBC (signal scales and ranges, the start-up
    timing), the actuator's and handle's parameters.
    """

    def __init__(self, cfg: dict[str, Any], width: int, protocol: Protocol | None = None) -> None:
        if width < 1:
            raise ValueError("batch width must be at least 1")
        self.cfg = cfg
        self.width = n = width
        self.protocol = p = protocol or cached_protocol(cfg)
        su = self.setup = bench_setup(cfg, p)
        self.period = period = su.period
        self.params = su.params
        self.safe_k, self.safe_b = su.safe_k, su.safe_b
        self.handle_inertia, self.torque_limit = su.handle_inertia, su.torque_limit
        self.limits = su.limits
        self.controller: TeleopController = su.controller
        self.laws = LaneLaws(n)
        self.controller.law = self.laws  # the controller's law is every lane's own
        q = su.signals
        self.q_motor, self.q_tool, self.q_tool_v, self.q_spring = q["motor"], q["tool"], q["tool_v"], q["spring"]
        self.q_k, self.q_b = q["k"], q["b"]
        self.q_hpos, self.q_hvel, self.q_htorque = q["handle_pos"], q["handle_vel"], q["handle_torque"]
        self.q_pos_set, self.q_k_set, self.q_b_set = q["pos_set"], q["k_set"], q["b_set"]
        self.q_torque_cmd, self.q_wall = q["torque_cmd"], q["wall"]
        self.enable_sync = su.enable_sync  #: SYNC on which the nodes enter ENABLED
        self.first_applied = su.first_applied  #: first SYNC at which the nodes apply commands
        self.motion = su.motion  #: the envelope's motion figures (:mod:`dyrac.loop.supervision`)
        self.halt_k, self.halt_b = su.halt_k, su.halt_b
        self.actuator = ActuatorBatch(self.params, period, n)
        z = np.zeros(n)
        self.hx, self.hv, self.htau = z.copy(), z.copy(), z.copy()
        self.k = np.zeros(n, dtype=np.int64)  #: each lane's cycle
        self.active = np.zeros(n, dtype=bool)
        self.hold = z.copy()
        self.cmd = (z.copy(), z.copy(), z.copy(), z.copy())  # quantised: tau, q, k, b (as received)
        self.k_op, self.b_op = z.copy(), z.copy()
        self.ref_x, self.ref_v = z.copy(), z.copy()  # the intent at the start of the next step
        # the loop's own state record with one array per field where the scalar loop has a float:
        # the controller is numpy-broadcast, so the batch runs it on these (hence not typed as floats)
        self.state: Any = ControllerState._make(z.copy() for _ in range(4))
        self.limiter = BatchLimiter(self.limits, period, n)
        self.lanes: list[Lane | None] = [None] * n
        self.controls: list[LaneControl] = [LaneControl(i, self) for i in range(n)]
        self._env_pending: set[int] = set()
        self._fresh: list[int] = []

    # -- lanes ----------------------------------------------------------------------------
    def _start(self, slot: int, lane: Lane) -> None:
        self.lanes[slot] = lane
        self.active[slot] = True
        self.k[slot] = 0
        act = self.actuator
        act.reset(slot, 0.0, self.safe_k, self.safe_b, lane.stiffness_cutoff_hz)
        self.hold[slot] = 0.0
        ctl = self.controls[slot]
        ctl.pending.clear()
        # the loop sends the configured environment with its first commands: it acts from SYNC 1
        ctl.pending.append((1, float(lane.wall[0]), bool(lane.wall[1])))
        self._env_pending.add(slot)
        op = lane.operator
        x0, v0 = op.reference(0.0)
        self.hx[slot], self.hv[slot], self.htau[slot] = x0, 0.0, 0.0
        self.ref_x[slot], self.ref_v[slot] = x0, v0
        self.k_op[slot], self.b_op[slot] = op.stiffness, op.damping
        for c in self.cmd:
            c[slot] = 0.0
        self.laws.set(slot, lane.law)
        self.limiter.set_lane(slot, lane.limits or self.limits)
        self._fresh.append(slot)
        if lane.on_start is not None:
            lane.on_start(ctl)

    def run(self, lanes: Iterable[Lane] | Callable[[], Lane | None],
            on_result: Callable[[LaneResult], None] | None = None) -> list[LaneResult]:
        """Run lanes until none is left; results in the order they end.

        :param lanes: an iterable of lanes (taken as slots free up), or a callable giving the
            next lane or None when none is ready now (asked again whenever a lane ends, after
            ``on_result``: a lane may depend on the one before it, as a participant's blocks do).
        """
        if callable(lanes):
            nxt = lanes
        else:
            it: Iterator[Lane] = iter(lanes)

            def nxt() -> Lane | None:
                return next(it, None)
        results: list[LaneResult] = []
        for slot in range(self.width):
            lane = nxt()
            if lane is None:
                break
            self._start(slot, lane)
        while self.active.any():
            for slot, res in self.cycle():
                results.append(res)
                if on_result is not None:
                    on_result(res)
                lane = nxt()
                if lane is not None:
                    self._start(slot, lane)
        return results

    # -- the cycle --------------------------------------------------------------------------
    def cycle(self) -> list[tuple[int, LaneResult]]:
        """One cycle of every lane; the lanes that ended in it."""
        act, period = self.actuator, self.period
        k = self.k
        # 1. the nodes sample on SYNC(k); the loop reads their frames
        hp = quantize(self.q_hpos, self.hx)
        hv = quantize(self.q_hvel, self.hv)
        ht = quantize(self.q_htorque, self.htau)
        mp = quantize(self.q_motor, act.qy)
        tp = quantize(self.q_tool, act.x)
        tv = quantize(self.q_tool_v, act.v)
        sp = quantize(self.q_spring, act.spring_torque)
        k_act, b_act = act.impedance
        kk = quantize(self.q_k, k_act)
        bb = quantize(self.q_b, b_act)

        # 2. the nodes apply what arrived before this SYNC and advance by one period
        if self._env_pending:
            self._apply_environment()
        at_change = (k == 1) | (k == self.enable_sync)
        if at_change.any():
            self.hold = np.where(at_change, act.qy, self.hold)
        tracking = k >= self.first_applied
        tau_c, q_c, k_c, b_c = self.cmd
        if tracking.all():
            act.step(q_c, k_c, b_c)
            tau = tau_c
        else:
            act.step(np.where(tracking, q_c, self.hold), np.where(tracking, k_c, self.safe_k),
                     np.where(tracking, b_c, self.safe_b))
            tau = np.where(tracking, tau_c, 0.0)
        lim = self.torque_limit
        tau = np.minimum(np.maximum(tau, -lim), lim)
        t = k * period
        x1 = np.empty(self.width)
        v1 = np.empty(self.width)
        lanes = self.lanes
        for i, t1 in enumerate((t + period).tolist()):
            lane = lanes[i]
            if lane is None:
                x1[i] = v1[i] = 0.0
            else:
                x1[i], v1[i] = lane.operator.reference(t1)
        self.htau = tau
        self.hx, self.hv = handle_step(self.hx, self.hv, self.handle_inertia, tau, self.ref_x, self.ref_v,
                                       x1, v1, self.k_op, self.b_op, period)
        self.ref_x, self.ref_v = x1, v1

        # 3. the loop's controller, law and limits
        meas = Measurements(hp, hv, ht, mp, tp, tv, sp, kk, bb)
        if self._fresh:
            self._first_cycle(meas)
        self.state, cmd = self.controller.update(self.state, meas, 0.0, period)
        tau_s, q_s, k_s, b_s, finite = self.limiter.apply(*cast(tuple[np.ndarray, ...], cmd))
        if not finite.all():  # those lanes end below; their slots go on with zeros
            tau_s, q_s, k_s, b_s = (np.where(finite, c, 0.0) for c in (tau_s, q_s, k_s, b_s))
        self.cmd = (quantize(self.q_torque_cmd, tau_s), quantize(self.q_pos_set, q_s),
                    quantize(self.q_k_set, k_s), quantize(self.q_b_set, b_s))
        # supervision, the loop's rule on the same measurements, from the SYNC the nodes enable on
        within = motion_within(hp, hv, tp, tv, *self.motion)
        halt = None
        if not within.all():
            halt = ~within & finite & (k >= self.enable_sync)
            if halt.any():  # a halting cycle's row holds the halt commands, as the loop's does
                tau_s, q_s = np.where(halt, 0.0, tau_s), np.where(halt, mp, q_s)
                k_s, b_s = np.where(halt, self.halt_k, k_s), np.where(halt, self.halt_b, b_s)

        # 4. each lane's row and hook
        speed = np.abs(self.state.handle_vel_f)
        rows = np.stack((t, k.astype(float), hp, hv, tau_s, ht, q_s, mp, tp, tv, k_s, kk, b_s, bb, sp,
                         speed, np.zeros(self.width)), axis=1).tolist()
        ended: list[tuple[int, LaneResult]] = []
        bad = ~finite
        kl = k.tolist()
        make_row = CycleRow._make  # the row type the loop's listeners get
        for i in np.nonzero(self.active)[0].tolist():
            lane = lanes[i]
            assert lane is not None  # an active slot holds its lane
            row = rows[i]
            if lane.trace is not None:
                lane.trace.append(row)
            if bad[i]:
                ended.append((i, self._end(i, kl[i] + 1, False,
                                           f"controller output not finite at t = {row[0]:.3f} s")))
                continue
            if halt is not None and halt[i]:  # ends in this cycle: its hooks see no more rows
                ended.append((i, self._end(i, kl[i] + 1, False,
                                           motion_reason(row[2], row[3], row[8], row[9], *self.motion))))
                continue
            if lane.on_cycle is not None:
                lane.on_cycle(make_row(row))
            if lane.stop is not None and lane.stop():
                ended.append((i, self._end(i, kl[i] + 1, True, self._after_stop(i, kl[i] + 1, lane))))
            elif kl[i] + 1 >= lane.cycles:
                ended.append((i, self._end(i, kl[i] + 1, False)))
        k += 1
        return ended

    def _end(self, slot: int, cycles: int, stopped: bool, halted: str | None = None) -> LaneResult:
        lane = self.lanes[slot]
        assert lane is not None
        self.active[slot] = False
        self.lanes[slot] = None  # the slot idles on (its law kept) until the next lane
        return LaneResult(lane, cycles, cycles * self.period, stopped, halted)

    def _after_stop(self, slot: int, cycles: int, lane: Lane) -> str | None:
        """The motion halt the loop would give in the cycle after a stop, or None.

        The loop supervises a cycle before it asks ``stop()`` (which a hook turned true in
        the cycle before), so a run on the bus still halts when that next cycle's samples
        leave the envelope: they are the nodes' state now, quantised and judged the same way.
        """
        if cycles >= lane.cycles or cycles < self.enable_sync:
            return None  # the run's last cycle, or before the loop supervises
        act = self.actuator
        hp, hv = quantize(self.q_hpos, float(self.hx[slot])), quantize(self.q_hvel, float(self.hv[slot]))
        tp, tv = quantize(self.q_tool, float(act.x[slot])), quantize(self.q_tool_v, float(act.v[slot]))
        if motion_within(hp, hv, tp, tv, *self.motion):
            return None
        return motion_reason(hp, hv, tp, tv, *self.motion)

    def _first_cycle(self, m: Any) -> None:
        """Lanes in their cycle 0: the controller's initial state and the limiter's start.

        :param m: the cycle's :class:`Measurements`, one array per field (as :attr:`state`).
        """
        s = self.state
        law = self.laws
        for i in self._fresh:
            s.handle_vel_f[i] = m.handle_vel[i]
            s.motor_vel_f[i] = 0.0
            s.motor_pos_prev[i] = m.motor_pos[i]
            lane_law = law.laws[i]
            assert lane_law is not None  # a lane's law is set before its first cycle
            s.law[i] = lane_law.start(float(m.handle_vel[i]))
            self.limiter.reset(i, float(m.motor_pos[i]))
        self._fresh = []

    def _apply_environment(self) -> None:
        act = self.actuator
        done = []
        for slot in self._env_pending:
            pend = self.controls[slot].pending
            k = int(self.k[slot])
            while pend and pend[0][0] <= k:
                _, pos, en = pend.popleft()
                act.wall_position[slot] = quantize(self.q_wall, pos)
                act.wall_enabled[slot] = en
            if not pend:
                done.append(slot)
        for slot in done:
            self._env_pending.discard(slot)


@dataclass
class BenchSetup:
    """What a batch of the simulated bench takes from the configuration and the DBC."""

    period: float  #: s, the SYNC period
    params: ActuatorParams
    safe_k: float  #: the actuator's impedance before the loop's commands apply
    safe_b: float
    handle_inertia: float
    torque_limit: float  #: N m, the handle motor's saturation
    limits: Limits  #: the loop's command limits
    controller: TeleopController  #: a controller with the configured gains (its law: the config's)
    signals: dict[str, Any]  #: name -> the DBC signal a value crosses the bus in
    enable_sync: int  #: SYNC on which the nodes enter ENABLED (and the loop's supervision begins)
    first_applied: int  #: first SYNC at which the nodes apply the loop's commands
    #: the safety envelope's motion figures as the loop reads them (``LoopSettings``):
    #: position limit, velocity limit, tracking error
    motion: tuple[float, float, float]
    halt_k: float  #: N m/rad, the halt stiffness (``LoopSettings.halt_stiffness``)
    halt_b: float  #: N m s/rad, the halt damping


def bench_setup(cfg: dict[str, Any], p: Protocol) -> BenchSetup:
    """The :class:`BenchSetup` of ``cfg`` with the compiled DBC ``p``."""
    period = p.period
    a, h = cfg["actuator"], cfg["handle"]
    params = actuator_params(cfg)
    js, ss, hs = p.JOINT_STATE.signals, p.STIFF_STATE.signals, p.HANDLE_STATE.signals
    signals = {"motor": js[0], "tool": js[1], "tool_v": js[2], "spring": js[3], "k": ss[0], "b": ss[1],
               "handle_pos": hs[0], "handle_vel": hs[1], "handle_torque": hs[2],
               "pos_set": p.JOINT_CMD.signals[0], "k_set": p.STIFF_CMD.signals[0],
               "b_set": p.STIFF_CMD.signals[1], "torque_cmd": p.HANDLE_CMD.signals[0],
               "wall": p.ENV_CFG.signals[0]}
    # start-up: requests one per NODE_CTRL interval (BenchMaster.write)
    gap = max(1, math.ceil((p.NODE_CTRL.min_interval_s or period) / period - 1e-9))
    ls = loop_settings(cfg, realtime=False)  # the loop's own settings: no second copy of a figure
    return BenchSetup(period, params, a["safe_stiffness"], a["safe_damping"], h["inertia"],
                      h["torque_limit"], limiter_from(cfg, period).limits, make_controller(cfg),
                      signals, gap + 1, gap + 2,
                      (ls.position_limit, ls.velocity_limit, ls.tracking_error),
                      ls.halt_stiffness, ls.halt_damping)


class LaneLaws(Law):
    """Every lane's own law, as one law over the batch: each law computes its lanes at once."""

    name = "lanes"
    mode = "-"

    def __init__(self, n: int) -> None:
        self.laws: list[Law | None] = [None] * n
        self._groups: list[tuple[Law, np.ndarray]] | None = []
        self._same: dict[tuple[Any, ...], Law] = {}

    def set(self, slot: int, law: Law) -> None:
        # lanes whose laws have the same name and parameters share one law object (one group)
        key = (type(law), tuple(sorted(law.describe().items())))
        law = self._same.setdefault(key, law)
        if self.laws[slot] is not law:
            self.laws[slot] = law
            self._groups = None

    def clear(self, slot: int) -> None:
        self.laws[slot] = None
        self._groups = None

    def groups(self) -> list[tuple[Law, np.ndarray]]:
        if self._groups is None:
            by: dict[int, tuple[Law, list[int]]] = {}
            for i, law in enumerate(self.laws):
                if law is not None:
                    by.setdefault(id(law), (law, []))[1].append(i)
            self._groups = [(law, np.array(idx)) for law, idx in by.values()]
        return self._groups

    def start(self, velocity: Any) -> Any:
        return np.zeros(np.shape(velocity))

    def update(self, state: Any, velocity: Any, dt: float) -> tuple[Any, Any, Any]:
        n = len(velocity)
        k = np.full(n, np.nan)
        b = np.full(n, np.nan)
        new = np.array(state, dtype=float, copy=True)
        groups = self.groups()
        if len(groups) == 1 and len(groups[0][1]) == n:
            s, k, b = groups[0][0].update(state, velocity, dt)
            new[:] = s
            return new, np.asarray(k, dtype=float), np.asarray(b, dtype=float)
        for law, idx in groups:
            s, ki, bi = law.update(state[idx], velocity[idx], dt)
            new[idx] = s
            k[idx] = ki
            b[idx] = bi
        return new, k, b


_PROTOCOLS: dict[tuple[str, float], Protocol] = {}


def cached_protocol(cfg: dict[str, Any]) -> Protocol:
    """``protocol_from(cfg)``, compiled once per process and DBC file (its path and mtime)."""
    import os

    from dyrac.dbc.protocol import DEFAULT_DBC

    path = cfg["bus"]["dbc"] or str(DEFAULT_DBC)
    try:
        key = (os.path.abspath(path), os.stat(path).st_mtime)
    except OSError:
        return protocol_from(cfg)  # let the loader say what is wrong
    p = _PROTOCOLS.get(key)
    if p is None:
        p = _PROTOCOLS[key] = protocol_from(cfg)
    else:
        from .parts import check_against_dbc
        check_against_dbc(cfg, p)
    return p


def lane_for(cfg: dict[str, Any], operator: Operator, duration: float, mode: str | None = None,
             **kw: Any) -> Lane:
    """A lane that runs like ``SimRig(cfg, operator).run(cfg, duration, mode)`` (no task)."""
    period = protocol_from(cfg).period
    env = cfg["environment"]
    limits = limiter_from(cfg, period).limits
    return Lane(law_from(cfg, mode), operator, max(1, round(duration / period)), limits=limits,
                stiffness_cutoff_hz=cfg["actuator"]["stiffness_cutoff_hz"],
                wall=(env["wall_position"], env["wall_enabled"]), **kw)
