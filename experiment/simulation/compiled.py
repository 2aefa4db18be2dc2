"""Blocks of the study on the compiled batch kernel (:mod:`dyrac.experiment.simulation.kernel`).

:class:`CompiledBatch` keeps ``width`` lanes, each one block: the block's
:class:`~dyrac.experiment.domain.task.BlockTask` and
:class:`~dyrac.experiment.participants.synthetic.SyntheticOperator`, built exactly as
:func:`dyrac.experiment.simulation.batch.run_blocks` builds them for the numpy batch,
and the lane's row of the kernel's state. The kernel runs the cycles; in a
cycle it flags, this module copies the kernel's share of the objects' state
into them (the dwell timer, the measure's running sums, the cursor, the
sub-movements), calls the task's ``on_cycle`` with the cycle's row (the
participant's ``observe`` and ``on_event`` run from there, random draws and
learning included) and copies their state back. The objects decide; the
kernel only repeats what they do in the cycles where nothing is decided.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from typing import Any, Callable

import numpy as np

from dyrac.dbc.codec import quantize, quantize_scalar
from dyrac.harness.batch import bench_setup, cached_protocol
from dyrac.harness.parts import law_from, limiter_from
from dyrac.loop.impedance import ExponentialLaw, FixedLaw, Law, PeakHoldLaw
from dyrac.loop.row import CycleRow
from dyrac.loop.supervision import motion_reason, motion_within
from dyrac.loop.trace import Trace
from dyrac.sim_ecu.model import butterworth_coefficients, mechanism_setpoints

from dyrac.experiment.domain.measures import DynamicState, PrecisionState
from dyrac.experiment.domain.study_protocol import PHASES, StudyProtocol
from dyrac.experiment.domain.task import NOTHING, BlockState, BlockTask
from dyrac.experiment.participants.synthetic import EyeState, SyntheticOperator, trial_rng
from . import kernel as K

F, G = K.F_, K.G_
CHUNK = 8192  #: trace rows a lane's buffer holds before they are moved out
SEGMENTS = 16  #: sub-movements a lane holds at first (grown when a participant plans more)
DELAY = 256  #: cursor samples a lane's delay line holds at first (grown for longer delays)

Done = Callable[[Any, BlockTask, "str | None", float, "Trace | None"], None]


class RecordRows:
    """Lane rows of one state record class, held as a numpy structured array for the kernel;
    a record moves in and out whole (:meth:`put`, :meth:`get`), its fields as the class names
    them."""

    def __init__(self, cls: type, width: int) -> None:
        self.dtype = K.record_dtype(cls)
        self.names = self.dtype.names or ()
        self.rows = np.zeros(width, dtype=self.dtype)
        self._values = operator.attrgetter(*self.names)
        if not all(f.init for f in dataclasses.fields(cls)):
            raise TypeError(f"{cls.__name__}: every field of a state record is an argument")
        self._fill: Callable[..., None] = vars(cls)["__init__"]  # every field, in the order of the names

    def put(self, lane: int, record: Any) -> None:
        """``record`` into lane ``lane``'s row."""
        self.rows[lane] = self._values(record)

    def get(self, lane: int, record: Any) -> None:
        """Lane ``lane``'s row into ``record``."""
        self._fill(record, *self.rows[lane].item())


class CompiledBatch:
    """``width`` lanes of study blocks on the compiled kernel, from one configuration."""

    def __init__(self, cfg: dict[str, Any], protocol: StudyProtocol, width: int,
                 record_trace: bool = True) -> None:
        if width < 1:
            raise ValueError("batch width must be at least 1")
        self.cfg, self.protocol, self.width = cfg, protocol, width
        self.record_trace = record_trace
        self.dbc = dbc = cached_protocol(cfg)
        su = self.setup = bench_setup(cfg, dbc)
        self.period = period = su.period
        a = su.params
        self._sub = a.contact_substeps
        self._range = (a.stiffness_min, a.stiffness_max, a.damping_max)
        ctl = su.controller
        lim = su.limits
        self._lim = lim
        g = np.zeros(K.NG)
        jc = butterworth_coefficients(a.joint_cutoff_hz, period)
        jf = butterworth_coefficients(a.joint_cutoff_hz, period / a.contact_substeps)
        vals = {"PERIOD": period, "ENABLE_SYNC": su.enable_sync, "FIRST_APPLIED": su.first_applied,
                "SAFE_K": su.safe_k, "SAFE_B": su.safe_b, "HANDLE_INERTIA": su.handle_inertia, "HANDLE_TORQUE_LIMIT": su.torque_limit,
                "CM_KP": ctl.p.cm_kp, "CM_KI": ctl.p.cm_ki, "C1": ctl.p.c1, "C2": ctl.p.c2,
                "LOWPASS": float(ctl.p.velocity_filter == "lowpass"), "ALPHA": ctl.alpha(period),
                "JOINT_MIN": lim.joint_min, "JOINT_MAX": lim.joint_max, "MAX_STEP": lim.joint_slew_rate * period,
                "TORQUE_CMD_LIMIT": lim.handle_torque, "INERTIA": a.inertia, "WALL_K": a.wall_stiffness, "WALL_B": a.wall_damping,
                "MECH_K_MIN": a.stiffness_min, "MECH_K_MAX": a.stiffness_max, "MECH_B_MAX": a.damping_max,
                "SUBSTEPS": a.contact_substeps, "CONTACT_MARGIN": a.contact_margin, "H_COARSE": period,
                "H_FINE": period / a.contact_substeps}
        self.motion = su.motion  # the envelope's figures, as the loop reads them
        vals.update(POSITION_LIMIT=su.motion[0], VELOCITY_LIMIT=su.motion[1], TRACKING_ERROR=su.motion[2], HALT_K=su.halt_k,
                    HALT_B=su.halt_b)
        vals.update({f"JOINT_COARSE{j}": c for j, c in enumerate(jc)})
        vals.update({f"JOINT_FINE{j}": c for j, c in enumerate(jf)})
        for name, v in vals.items():
            g[G[name]] = v
        self.G = g
        sig = su.signals
        order = {"HANDLE_POS": "handle_pos", "HANDLE_VEL": "handle_vel", "HANDLE_TORQUE": "handle_torque", "MOTOR": "motor",
                 "TOOL_POS": "tool", "TOOL_VEL": "tool_v", "SPRING": "spring", "K": "k", "B": "b",
                 "POS_SET": "pos_set", "K_SET": "k_set", "B_SET": "b_set", "TORQUE_CMD": "torque_cmd"}
        self.Q = np.array([[sig[order[n]].minimum, sig[order[n]].maximum, sig[order[n]].scale,
                            sig[order[n]].offset] for n in K.SIGNALS], dtype=float)
        self.q_wall = sig["wall"]
        n = width
        self.F = np.zeros((n, K.NF))
        #: the script's and the measures' records, a row per lane
        self.block = RecordRows(BlockState, n)
        self.precision = RecordRows(PrecisionState, n)
        self.dynamic = RecordRows(DynamicState, n)
        self.eyes = RecordRows(EyeState, n)  # the participants'
        #: the decisions a hook is for: the script's (dyrac.experiment.domain.task), the eyes'
        self.DUE = np.zeros((n, 2), dtype=np.int64)
        self.SEG = np.zeros((n, SEGMENTS, 3))
        self.DL = np.zeros((n, DELAY))
        self.ENVQ = np.zeros((n, 4, 3))
        self.ROW = np.zeros((n, K.NCOL))
        self.TR = np.zeros((n, CHUNK if record_trace else 1, K.NCOL))
        self.EV = np.zeros(n, dtype=np.int64)
        self.active = np.zeros(n, dtype=bool)
        self.jobs: list[Any] = [None] * n
        self.tasks: list[BlockTask | None] = [None] * n
        self.ops: list[SyntheticOperator | None] = [None] * n
        self.chunks: list[list[np.ndarray] | None] = [None] * n
        self._coef: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}

    # -- lanes ----------------------------------------------------------------------------
    def _start(self, slot: int, job: Any) -> None:
        spec, person = job.spec, job.person
        c = job.cfg or self.cfg
        period = self.period
        phase_index = PHASES.index(spec.phase)
        seed, number, block = job.seed, person.number, spec.block
        op = SyntheticOperator(person, spec.task, c["handle"]["inertia"], period,
                               lambda trial: trial_rng(seed, number, phase_index, block, trial), job.learner)
        task = BlockTask(spec, self.protocol, lambda pos, en: self._set_wall(slot, pos, en),
                         listeners=[op.on_event], observers=[op.observe])
        keep = self.record_trace if job.record_trace is None else job.record_trace
        f = self.F[slot]
        f[:] = 0.0
        f[F["RECORD_TRACE"]] = 1.0 if (keep and self.record_trace) else 0.0
        f[F["CYCLE_CAP"]] = max(1, round(task.max_duration() / period))
        s0, d0 = mechanism_setpoints(self.setup.safe_k, self.setup.safe_b, *self._range)
        f[F["STIFF_POS"]], f[F["DAMPER_POS"]] = s0, d0
        x0, v0 = op.operator.reference(0.0)
        f[F["HANDLE_POS"]], f[F["INTENT_POS"]], f[F["INTENT_VEL"]] = x0, x0, v0
        f[F["ARM_K"]], f[F["ARM_B"]] = op.operator.stiffness, op.operator.damping
        self._set_law(f, law_from(c, spec.mode))
        limits = limiter_from(c, period).limits
        lim = self._lim
        if (limits.joint_min, limits.joint_max, limits.joint_slew_rate, limits.handle_torque) != (
                lim.joint_min, lim.joint_max, lim.joint_slew_rate, lim.handle_torque):
            raise ValueError("batch lanes share the joint and torque limits")
        f[F["LIMIT_K_MIN"]], f[F["LIMIT_K_MAX"]], f[F["LIMIT_B_MAX"]] = limits.k_min, limits.k_max, limits.b_max
        coarse, fine = self._coefficients(c["actuator"]["stiffness_cutoff_hz"])
        for j in range(6):
            f[F[f"STIFF_COARSE{j}"]] = coarse[j]
            f[F[f"STIFF_FINE{j}"]] = fine[j]
        env = c["environment"]
        # the loop sends the configured environment with its first commands: it acts from SYNC 1
        self.ENVQ[slot, 0] = (1.0, quantize(self.q_wall, float(env["wall_position"])),
                              1.0 if env["wall_enabled"] else 0.0)
        f[F["WALL_CHANGES"]] = 1.0
        self.jobs[slot], self.tasks[slot], self.ops[slot] = job, task, op
        self.chunks[slot] = []
        self._pull(slot)
        self.active[slot] = True

    def _coefficients(self, hz: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        c = self._coef.get(hz)
        if c is None:
            c = self._coef[hz] = (butterworth_coefficients(hz, self.period),
                                  butterworth_coefficients(hz, self.period / self._sub))
        return c

    def _set_law(self, f: np.ndarray, law: Law) -> None:
        if isinstance(law, FixedLaw):
            f[F["LAW_KIND"]], f[F["LAW_K"]], f[F["LAW_B"]] = 0.0, law.k, law.b
            return
        if not isinstance(law, ExponentialLaw) or type(law) not in (ExponentialLaw, PeakHoldLaw):
            raise ValueError(f"the compiled batch does not know the law {law.name!r}: "
                             "run the study on the bus path (dyrac experiment --bus)")
        p = law.p
        f[F["LAW_KIND"]] = 2.0 if isinstance(law, PeakHoldLaw) else 1.0
        f[F["LAW_K_MIN"]], f[F["LAW_K_MAX"]], f[F["LAW_D_MIN"]], f[F["LAW_D_MAX"]] = p.k_min, p.k_max, p.d_min, p.d_max
        f[F["LAW_RATE"]], f[F["LAW_V_MIN"]], f[F["LAW_INERTIA"]], f[F["LAW_B_MAX"]] = law._rate, p.v_min, p.inertia, p.b_max
        if isinstance(law, PeakHoldLaw):
            f[F["LAW_DECAY"]] = math.exp(-self.period / p.hold_decay)

    def _set_wall(self, slot: int, pos: float, enabled: bool) -> None:
        """As :meth:`dyrac.harness.batch.LaneControl.set_environment`: acts from the SYNC after next."""
        f = self.F[slot]
        k = self.ROW[slot, 1]
        n = int(f[F["WALL_CHANGES"]])
        if n and self.ENVQ[slot, n - 1, 0] == k + 2:
            n -= 1  # a second change in the same cycle replaces the first
        if n == self.ENVQ.shape[1]:
            raise RuntimeError("more than four wall changes pending")
        self.ENVQ[slot, n] = (k + 2, quantize(self.q_wall, float(pos)), 1.0 if enabled else 0.0)
        f[F["WALL_CHANGES"]] = n + 1

    # -- the objects' state in and out of the kernel's ------------------------------------
    def _pull(self, i: int) -> None:
        """The task's and the participant's state into lane ``i``'s row of the kernel's."""
        task, op = self.tasks[i], self.ops[i]
        assert task is not None and op is not None
        self.block.put(i, task.state)
        pm, dm = task.measures
        self.precision.put(i, pm)
        self.dynamic.put(i, dm)
        e = op.eye
        self.eyes.put(i, e)
        if e.nseg > self.SEG.shape[1]:
            self.SEG = np.concatenate([self.SEG, np.zeros_like(self.SEG)], axis=1)
            return self._pull(i)
        if e.nseg:
            self.SEG[i, :e.nseg] = op.segs[:e.nseg]
        if e.delay_len > self.DL.shape[1]:
            self.DL = np.concatenate([self.DL, np.zeros((self.width, e.delay_len))], axis=1)
        self.DL[i, :e.delay_len] = op.delay

    def _push(self, i: int) -> None:
        """Lane ``i``'s kernel state (what the kernel changes) back into the objects."""
        task, op = self.tasks[i], self.ops[i]
        assert task is not None and op is not None
        self.block.get(i, task.state)
        pm, dm = task.measures
        self.precision.get(i, pm)
        self.dynamic.get(i, dm)
        e = op.eye
        self.eyes.get(i, e)
        op.segs = self.SEG[i, :e.nseg].tolist()
        op.delay = self.DL[i, :e.delay_len].tolist()

    # -- running --------------------------------------------------------------------------
    def run(self, next_job: Callable[[], Any], done: Done) -> None:
        """Run blocks until ``next_job`` has none left; ``done(job, task, halted, bench time,
        trace)`` for each as it ends (``next_job`` is asked again after each; ``halted``: the
        halt reason, or None)."""
        for slot in range(self.width):
            job = next_job()
            if job is None:
                break
            self._start(slot, job)
        while self.active.any():
            K.advance(self.F, self.G, self.Q, self.block.rows, self.precision.rows,
                      self.dynamic.rows, self.eyes.rows, self.DUE, self.SEG, self.DL, self.ENVQ, self.ROW, self.TR, self.EV,
                      self.active, 1 << 30)
            for i in np.flatnonzero(self.EV).tolist():
                ev = int(self.EV[i])
                self.EV[i] = 0
                if not self._event(i, ev, done):
                    continue
                job = next_job()
                if job is not None:
                    self._start(i, job)

    def _event(self, i: int, ev: int, done: Done) -> bool:
        """Handle lane ``i``'s flags; True when the lane ended."""
        if ev & K.EV_FLUSH:
            self._flush(i)
        row = self.ROW[i].tolist()
        if ev & K.EV_FAIL:
            self._end(i, done, f"controller output not finite at t = {row[0]:.3f} s")
            return True
        if ev & K.EV_HALT:
            self._end(i, done, motion_reason(row[2], row[3], row[8], row[9], *self.motion))
            return True
        cycles = self.F[i, F["CYCLE_CAP"]]
        if ev & K.EV_HOOK:
            task = self.tasks[i]
            assert task is not None
            self._push(i)
            task_due, eyes_due = self.DUE[i].tolist()
            if task_due != NOTHING:  # the script decides: the rest of the cycle in Python
                task.decide(task_due, CycleRow._make(row))
            else:  # the participant decides
                op = self.ops[i]
                assert op is not None
                try:
                    op.decide(eyes_due, row[0])
                except Exception as exc:  # as in the task's cycle: the block ends
                    task.fail(exc)
            if row[1] + 1 >= cycles:
                self._end(i, done, None)
                return True
            if task.done():
                self._end(i, done, self._after_stop(i))
                return True
            self._pull(i)
            return False
        if ev & K.EV_CAP:
            self._end(i, done, None)
            return True
        return False

    def _after_stop(self, i: int) -> str | None:
        """As :meth:`dyrac.harness.batch.BatchBench._after_stop`: the loop supervises the cycle
        after the script's end before it sees the stop; that cycle's samples, judged."""
        f = self.F[i]
        if f[F["CYCLE"]] < self.setup.enable_sync:
            return None
        def sample(signal: int, field: str) -> float:
            lo, hi, scale, offset = self.Q[signal].tolist()
            return quantize_scalar(lo, hi, scale, offset, float(f[F[field]]))

        hp, hv = sample(K.Q_HANDLE_POS, "HANDLE_POS"), sample(K.Q_HANDLE_VEL, "HANDLE_VEL")
        tp, tv = sample(K.Q_TOOL_POS, "TOOL_POS"), sample(K.Q_TOOL_VEL, "TOOL_VEL")
        if motion_within(hp, hv, tp, tv, *self.motion):
            return None
        return motion_reason(hp, hv, tp, tv, *self.motion)

    def _flush(self, i: int) -> None:
        n = int(self.F[i, F["TRACE_ROWS"]])
        chunks = self.chunks[i]
        if n and chunks is not None:
            chunks.append(self.TR[i, :n].copy())
        self.F[i, F["TRACE_ROWS"]] = 0.0

    def _end(self, i: int, done: Done, halted: str | None) -> None:
        self._flush(i)
        self.active[i] = False
        job, task, chunks = self.jobs[i], self.tasks[i], self.chunks[i]
        self.jobs[i] = self.tasks[i] = self.ops[i] = self.chunks[i] = None
        trace = None
        if self.F[i, F["RECORD_TRACE"]] and chunks is not None:
            trace = Trace.from_array(np.concatenate(chunks) if chunks else np.empty((0, K.NCOL)))
        assert task is not None
        done(job, task, halted, float(self.F[i, F["CYCLE"]]) * self.period, trace)

