"""The compiled batch kernel: every lane's cycles in machine code, with Python only at events.

:mod:`dyrac.experiment.simulation.batch` drives it; this module holds the state layout
and the compiled cycle. What one call of :func:`advance` does, for every
active lane, cycle after cycle, is what
:class:`dyrac.harness.batch.BatchBench` does with numpy (and the bus path
with frames), in the same order:

1. the nodes' samples, each quantised to its DBC signal
   (:func:`dyrac.dbc.codec.quantize_scalar`);
2. the wall changes that are due, the start-up hold, the actuator's
   physics (:func:`dyrac.sim_ecu.model.actuator_substeps` with the set points
   of :func:`~dyrac.sim_ecu.model.mechanism_setpoints_scalar`), the handle
   (:func:`~dyrac.sim_ecu.model.handle_step`) pulled toward the participant's
   intent (a sum of :func:`~dyrac.sim_ecu.operators.min_jerk_segment`);
3. the controller (:func:`dyrac.loop.controller.teleop_step`), the lane's
   law (:func:`dyrac.loop.impedance.exponential_shape`,
   :func:`~dyrac.loop.impedance.peak_hold_speed`) and the limits
   (:func:`dyrac.loop.limits.limit_commands`), the commands quantised;
4. the cycle's row into the lane's trace buffer, and the block's script:
   the task's per-cycle checks and measures
   (:class:`~dyrac.experiment.domain.task.BlockTask`,
   :class:`~dyrac.experiment.domain.measures.PrecisionMeasure`,
   :class:`~dyrac.experiment.domain.measures.DynamicMeasure`) and the participant's
   eyes (:meth:`~dyrac.experiment.participants.synthetic.SyntheticOperator.observe`: the
   delayed, smoothed cursor and the folding of finished sub-movements).

**One text of every per-cycle rule.** Nothing above is rewritten here. The
physics, the controller, the law and the limits are compiled as they are
(what they call registered with Numba; ``travel_step``, which branches on
numpy arrays, by an ``overload`` with its float form), and so are the
per-cycle rules of the block's script
(:func:`~dyrac.experiment.domain.task.block_watch`), the measures
(:func:`~dyrac.experiment.domain.measures.precision_update`,
:func:`~dyrac.experiment.domain.measures.dynamic_update`) and the
participant's eyes and intent
(:func:`~dyrac.experiment.participants.synthetic.eyes_watch`,
:func:`~dyrac.experiment.participants.synthetic.intent_at`): plain functions
over state records, which the Python objects run; the kernel registers those
very function objects (``register_jitable``, :data:`SHARED_RULES`) and runs
them on the same records, held as one row per lane of numpy structured
arrays (:func:`record_dtype`). ``tests/test_one_text.py`` holds that
structure.

**Events.** Whenever the script or the participant has a *decision* due in
a cycle (a target appears, a trial ends, a sub-movement is to be planned,
the block ends), the kernel has done the cycle's bookkeeping up to it and
flags the lane (:data:`EV_HOOK`, the decision in ``DUE``); :func:`advance`
returns at the end of that cycle and Python carries the decision out with
the real objects (:meth:`~dyrac.experiment.domain.task.BlockTask.decide`,
:meth:`~dyrac.experiment.participants.synthetic.SyntheticOperator.decide`),
the records moved into them and back
(:mod:`dyrac.experiment.simulation.compiled`). Random draws,
learning and records stay in Python. A lane also returns for a full trace
buffer (:data:`EV_FLUSH`), a non-finite command (:data:`EV_FAIL`), motion
beyond the safety envelope (:data:`EV_HALT`, judged by
:func:`dyrac.loop.supervision.motion_within`, compiled) and its cycle cap
(:data:`EV_CAP`).

Why it exists: simulated studies, sweeps and fits run on it. A study's
parallelism is its participants (each learns from trial to trial), about 24
lanes, and at that width the numpy engine's per-cycle cost (the reference,
:mod:`dyrac.harness.batch`) is its few hundred array operations, each a fixed
microsecond or so. Compiled, a lane's cycle costs a fraction of a
microsecond and its arithmetic is the bus path's own: numba compiles
without fast-math, so the operations are the same IEEE operations in the
same order (no fused multiply-adds, no reassociation) and ``math.exp`` is
the C library's, as in Python.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, cast

import numba
import numpy as np
from numba.extending import overload, register_jitable

from dyrac.dbc.codec import quantize_scalar
from dyrac.loop.controller import teleop_step
from dyrac.loop.impedance import exponential_shape, peak_hold_speed
from dyrac.loop.limits import _clamp, limit_commands
from dyrac.loop.supervision import motion_within
from dyrac.sim_ecu import model
from dyrac.sim_ecu.operators import min_jerk_segment

from dyrac.experiment.domain import measures, task
from dyrac.experiment.domain.task import IDLE, NOTHING, block_watch
from dyrac.experiment.participants import synthetic
from dyrac.experiment.participants.synthetic import eyes_watch, intent_at


# What the bench's functions call, compiled where they call it (Numba's overload of the function
# object itself: the functions are not copied, nor their names rebound)
for _fn in (model.butterworth_step, model.trapezoid_step, model.mechanism_impedance,
            model.travel_step_scalar):
    register_jitable(_fn)


@overload(model.travel_step)
def _travel_step_on_floats(p, y, yd, u):
    """``travel_step`` branches on numpy arrays; compiled, its arguments are floats: its float
    form (:func:`~dyrac.sim_ecu.model.travel_step_scalar`) is what it runs."""
    def on_floats(p, y, yd, u):
        return model.travel_step_scalar(p, y, yd, u)
    return on_floats


# the bench's functions the kernel calls, each compiled as it is
_setpoints = numba.njit(cache=True)(model.mechanism_setpoints_scalar)
_impedance = numba.njit(cache=True)(model.mechanism_impedance)
_substeps = numba.njit(cache=True)(model.actuator_substeps)
_handle = numba.njit(cache=True)(model.handle_step)
_quantize = numba.njit(cache=True)(quantize_scalar)
_teleop = numba.njit(cache=True)(teleop_step)
_shape = numba.njit(cache=True)(exponential_shape)
_held = numba.njit(cache=True)(peak_hold_speed)
_limit = numba.njit(cache=True)(limit_commands)
_clamp_c = numba.njit(cache=True)(_clamp)
_motion = numba.njit(cache=True)(motion_within)
#: the bench's functions the kernel compiles (their files' digest keeps its cache in step)
BENCH_FUNCTIONS = (model.butterworth_step, model.trapezoid_step, model.mechanism_impedance,
                   model.travel_step, model.travel_step_scalar, model.mechanism_setpoints_scalar,
                   model.actuator_substeps, model.handle_step, quantize_scalar, teleop_step,
                   exponential_shape, peak_hold_speed, limit_commands, _clamp, motion_within,
                   min_jerk_segment)

# the block's script and the measures: plain functions over state records, compiled where the
# kernel calls them (Numba's overload of the function object itself, so that the Python objects
# and the kernel run the one text)
SHARED_RULES = (task.dwell, task.block_watch, measures.precision_update, measures.dynamic_update,
                synthetic.intent_at, synthetic.fold_finished, synthetic.eyes_watch)
# (inlined where they are called: a call per lane and cycle would count the references of every
# array it passes, which costs more than the rule)
for _rule in SHARED_RULES:
    register_jitable(inline="always")(_rule)
register_jitable(min_jerk_segment)

_NUMPY_TYPES = {"float": "f8", "int": "i8", "bool": "?"}


def record_dtype(cls: type) -> np.dtype[np.void]:
    """The numpy structured dtype of a state record class (a dataclass of floats, ints and
    bools): the kernel holds one row of it per lane, field for field the record."""
    out = []
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        out.append((f.name, _NUMPY_TYPES[kind]))
    return np.dtype(out)


@numba.njit(cache=True)
def _exp(x: float) -> float:
    return math.exp(x)


@numba.njit(cache=True)
def _sqrt(x: float) -> float:
    return math.sqrt(x)


@numba.njit(cache=True)
def _min(a: float, b: float) -> float:
    return min(a, b)


@numba.njit(cache=True)
def _max(a: float, b: float) -> float:
    return max(a, b)


@numba.njit(cache=True)
def _abs(a: float) -> float:
    return abs(a)


def _names(text: str) -> list[str]:
    return text.split()


#: per-lane state, one float64 column each (``F[lane, name]``)
FIELDS = _names("""
    CYCLE MOTOR_POS MOTOR_VEL STIFF_POS STIFF_VEL DAMPER_POS DAMPER_VEL TOOL_POS TOOL_VEL WALL_POS
    WALL_ON HANDLE_POS HANDLE_VEL HANDLE_TORQUE INTENT_POS INTENT_VEL ARM_K ARM_B CMD_TORQUE CMD_POS
    CMD_K CMD_B HELD_POS HANDLE_VEL_FILT MOTOR_VEL_FILT MOTOR_POS_PREV LAW_SPEED LAST_POS_SET
    LAW_KIND LAW_K LAW_B LAW_K_MIN LAW_K_MAX LAW_D_MIN LAW_D_MAX LAW_RATE LAW_V_MIN LAW_INERTIA
    LAW_B_MAX LAW_DECAY LIMIT_K_MIN LIMIT_K_MAX LIMIT_B_MAX STIFF_COARSE0 STIFF_COARSE1
    STIFF_COARSE2 STIFF_COARSE3 STIFF_COARSE4 STIFF_COARSE5 STIFF_FINE0 STIFF_FINE1 STIFF_FINE2
    STIFF_FINE3 STIFF_FINE4 STIFF_FINE5 CYCLE_CAP WALL_CHANGES TRACE_ROWS RECORD_TRACE
""")
#: bench-wide constants (``G[name]``)
GLOBALS = _names("""
    PERIOD ENABLE_SYNC FIRST_APPLIED SAFE_K SAFE_B HANDLE_INERTIA HANDLE_TORQUE_LIMIT CM_KP CM_KI C1
    C2 LOWPASS ALPHA JOINT_MIN JOINT_MAX MAX_STEP TORQUE_CMD_LIMIT INERTIA WALL_K WALL_B MECH_K_MIN
    MECH_K_MAX MECH_B_MAX SUBSTEPS CONTACT_MARGIN H_COARSE H_FINE JOINT_COARSE0 JOINT_COARSE1
    JOINT_COARSE2 JOINT_COARSE3 JOINT_COARSE4 JOINT_COARSE5 JOINT_FINE0 JOINT_FINE1 JOINT_FINE2
    JOINT_FINE3 JOINT_FINE4 JOINT_FINE5 POSITION_LIMIT VELOCITY_LIMIT TRACKING_ERROR HALT_K HALT_B
""")
#: the signals values cross the bus in (``Q[name] = (minimum, maximum, scale, offset)``)
SIGNALS = _names("""
    HANDLE_POS HANDLE_VEL HANDLE_TORQUE MOTOR TOOL_POS TOOL_VEL SPRING K B POS_SET K_SET B_SET
    TORQUE_CMD
""")

F_ = {n: i for i, n in enumerate(FIELDS)}
G_ = {n: i for i, n in enumerate(GLOBALS)}
Q_ = {n: i for i, n in enumerate(SIGNALS)}
NF, NG, NQ = len(FIELDS), len(GLOBALS), len(SIGNALS)
# the columns by name, as the compiled code reads them (numba takes module-level ints as constants);
# written out so that a reader and a type checker see every name, and held to the lists above
(F_CYCLE, F_MOTOR_POS, F_MOTOR_VEL, F_STIFF_POS, F_STIFF_VEL, F_DAMPER_POS, F_DAMPER_VEL,
 F_TOOL_POS, F_TOOL_VEL, F_WALL_POS, F_WALL_ON, F_HANDLE_POS, F_HANDLE_VEL, F_HANDLE_TORQUE,
 F_INTENT_POS, F_INTENT_VEL, F_ARM_K, F_ARM_B, F_CMD_TORQUE, F_CMD_POS, F_CMD_K, F_CMD_B, F_HELD_POS,
 F_HANDLE_VEL_FILT, F_MOTOR_VEL_FILT, F_MOTOR_POS_PREV, F_LAW_SPEED, F_LAST_POS_SET, F_LAW_KIND,
 F_LAW_K, F_LAW_B, F_LAW_K_MIN, F_LAW_K_MAX, F_LAW_D_MIN, F_LAW_D_MAX, F_LAW_RATE, F_LAW_V_MIN,
 F_LAW_INERTIA, F_LAW_B_MAX, F_LAW_DECAY, F_LIMIT_K_MIN, F_LIMIT_K_MAX, F_LIMIT_B_MAX,
 F_STIFF_COARSE0, F_STIFF_COARSE1, F_STIFF_COARSE2, F_STIFF_COARSE3, F_STIFF_COARSE4,
 F_STIFF_COARSE5, F_STIFF_FINE0, F_STIFF_FINE1, F_STIFF_FINE2, F_STIFF_FINE3, F_STIFF_FINE4,
 F_STIFF_FINE5, F_CYCLE_CAP, F_WALL_CHANGES, F_TRACE_ROWS, F_RECORD_TRACE) = range(NF)
(G_PERIOD, G_ENABLE_SYNC, G_FIRST_APPLIED, G_SAFE_K, G_SAFE_B, G_HANDLE_INERTIA,
 G_HANDLE_TORQUE_LIMIT, G_CM_KP, G_CM_KI, G_C1, G_C2, G_LOWPASS, G_ALPHA, G_JOINT_MIN, G_JOINT_MAX,
 G_MAX_STEP, G_TORQUE_CMD_LIMIT, G_INERTIA, G_WALL_K, G_WALL_B, G_MECH_K_MIN, G_MECH_K_MAX,
 G_MECH_B_MAX, G_SUBSTEPS, G_CONTACT_MARGIN, G_H_COARSE, G_H_FINE, G_JOINT_COARSE0, G_JOINT_COARSE1,
 G_JOINT_COARSE2, G_JOINT_COARSE3, G_JOINT_COARSE4, G_JOINT_COARSE5, G_JOINT_FINE0, G_JOINT_FINE1,
 G_JOINT_FINE2, G_JOINT_FINE3, G_JOINT_FINE4, G_JOINT_FINE5, G_POSITION_LIMIT, G_VELOCITY_LIMIT,
 G_TRACKING_ERROR, G_HALT_K, G_HALT_B) = range(NG)
(Q_HANDLE_POS, Q_HANDLE_VEL, Q_HANDLE_TORQUE, Q_MOTOR, Q_TOOL_POS, Q_TOOL_VEL, Q_SPRING, Q_K, Q_B,
 Q_POS_SET, Q_K_SET, Q_B_SET, Q_TORQUE_CMD) = range(NQ)
if any(globals()[f"{p}_{n}"] != i for p, d in (("F", F_), ("G", G_), ("Q", Q_)) for n, i in d.items()):
    raise RuntimeError("a column constant of the batch kernel is out of step with its list")

NCOL = 17  #: the trace's columns (:data:`dyrac.loop.row.COLUMNS`)
LAW_KINDS = {"fixed": 0, "exponential": 1, "peak_hold": 2}

EV_HOOK = 1  #: the script or the participant decides something in this cycle: Python runs it
EV_CAP = 2  #: the lane reached its cycle cap
EV_FAIL = 4  #: a command was not finite
EV_FLUSH = 8  #: the lane's trace buffer is full
EV_HALT = 16  #: the cycle's measurements left the safety envelope's motion figures: the lane halts


@numba.njit(cache=True)
def advance(F, G, Q, BLOCK, PM, DM, EYE, DUE, SEG, DL, ENVQ, ROW, TR, EV, active, max_cycles):  # noqa: C901
    """Run every active lane until a lane flags an event (the end of that cycle) or
    ``max_cycles`` have run; returns the cycles run."""
    W = F.shape[0]
    chunk = TR.shape[1]
    period = G[G_PERIOD]
    ran = 0
    for _c in range(max_cycles):
        flagged = False
        for i in range(W):
            if not active[i]:
                continue
            k = F[i, F_CYCLE]
            t = k * period
            # 1. the samples, as the frames carry them
            hp = _quantize(Q[Q_HANDLE_POS, 0], Q[Q_HANDLE_POS, 1], Q[Q_HANDLE_POS, 2], Q[Q_HANDLE_POS, 3], F[i, F_HANDLE_POS])
            hv = _quantize(Q[Q_HANDLE_VEL, 0], Q[Q_HANDLE_VEL, 1], Q[Q_HANDLE_VEL, 2], Q[Q_HANDLE_VEL, 3], F[i, F_HANDLE_VEL])
            ht = _quantize(Q[Q_HANDLE_TORQUE, 0], Q[Q_HANDLE_TORQUE, 1], Q[Q_HANDLE_TORQUE, 2], Q[Q_HANDLE_TORQUE, 3], F[i, F_HANDLE_TORQUE])
            qy, qyd, x, v = F[i, F_MOTOR_POS], F[i, F_MOTOR_VEL], F[i, F_TOOL_POS], F[i, F_TOOL_VEL]
            mp = _quantize(Q[Q_MOTOR, 0], Q[Q_MOTOR, 1], Q[Q_MOTOR, 2], Q[Q_MOTOR, 3], qy)
            tp = _quantize(Q[Q_TOOL_POS, 0], Q[Q_TOOL_POS, 1], Q[Q_TOOL_POS, 2], Q[Q_TOOL_POS, 3], x)
            tv = _quantize(Q[Q_TOOL_VEL, 0], Q[Q_TOOL_VEL, 1], Q[Q_TOOL_VEL, 2], Q[Q_TOOL_VEL, 3], v)
            ka, ba = _impedance(F[i, F_STIFF_POS], F[i, F_DAMPER_POS], G[G_MECH_K_MIN], G[G_MECH_K_MAX], G[G_MECH_B_MAX])
            spring = ka * (qy - x) + ba * (qyd - v)
            sp = _quantize(Q[Q_SPRING, 0], Q[Q_SPRING, 1], Q[Q_SPRING, 2], Q[Q_SPRING, 3], spring)
            kk = _quantize(Q[Q_K, 0], Q[Q_K, 1], Q[Q_K, 2], Q[Q_K, 3], ka)
            bb = _quantize(Q[Q_B, 0], Q[Q_B, 1], Q[Q_B, 2], Q[Q_B, 3], ba)

            # 2. the nodes apply what arrived before this SYNC and advance one period
            while F[i, F_WALL_CHANGES] > 0 and ENVQ[i, 0, 0] <= k:
                F[i, F_WALL_POS] = ENVQ[i, 0, 1]
                F[i, F_WALL_ON] = ENVQ[i, 0, 2]
                n_env = int(F[i, F_WALL_CHANGES])
                for j in range(n_env - 1):
                    ENVQ[i, j, 0] = ENVQ[i, j + 1, 0]
                    ENVQ[i, j, 1] = ENVQ[i, j + 1, 1]
                    ENVQ[i, j, 2] = ENVQ[i, j + 1, 2]
                F[i, F_WALL_CHANGES] = n_env - 1
            if k == 1.0 or k == G[G_ENABLE_SYNC]:
                F[i, F_HELD_POS] = qy
            if k >= G[G_FIRST_APPLIED]:
                q_in, k_in, b_in, tau = F[i, F_CMD_POS], F[i, F_CMD_K], F[i, F_CMD_B], F[i, F_CMD_TORQUE]
            else:
                q_in, k_in, b_in, tau = F[i, F_HELD_POS], G[G_SAFE_K], G[G_SAFE_B], 0.0
            wall_on = F[i, F_WALL_ON] != 0.0
            xw = F[i, F_WALL_POS]
            s_set, d_set = _setpoints(k_in, b_in, G[G_MECH_K_MIN], G[G_MECH_K_MAX], G[G_MECH_B_MAX])
            if wall_on and x + abs(v) * period > xw - G[G_CONTACT_MARGIN]:
                jp = (G[G_JOINT_FINE0], G[G_JOINT_FINE1], G[G_JOINT_FINE2], G[G_JOINT_FINE3], G[G_JOINT_FINE4], G[G_JOINT_FINE5])
                kp = (F[i, F_STIFF_FINE0], F[i, F_STIFF_FINE1], F[i, F_STIFF_FINE2], F[i, F_STIFF_FINE3], F[i, F_STIFF_FINE4], F[i, F_STIFF_FINE5])
                h, nsub = G[G_H_FINE], int(G[G_SUBSTEPS])
            else:
                jp = (G[G_JOINT_COARSE0], G[G_JOINT_COARSE1], G[G_JOINT_COARSE2], G[G_JOINT_COARSE3], G[G_JOINT_COARSE4], G[G_JOINT_COARSE5])
                kp = (F[i, F_STIFF_COARSE0], F[i, F_STIFF_COARSE1], F[i, F_STIFF_COARSE2], F[i, F_STIFF_COARSE3], F[i, F_STIFF_COARSE4], F[i, F_STIFF_COARSE5])
                h, nsub = G[G_H_COARSE], 1
            out = _substeps(jp, kp, kp, h, nsub, G[G_INERTIA], G[G_WALL_K], G[G_WALL_B], wall_on, xw,
                            G[G_MECH_K_MIN], G[G_MECH_K_MAX], G[G_MECH_B_MAX], qy, qyd, F[i, F_STIFF_POS], F[i, F_STIFF_VEL],
                            F[i, F_DAMPER_POS], F[i, F_DAMPER_VEL], x, v, q_in, s_set, d_set)
            F[i, F_MOTOR_POS], F[i, F_MOTOR_VEL], F[i, F_STIFF_POS], F[i, F_STIFF_VEL] = out[0], out[1], out[2], out[3]
            F[i, F_DAMPER_POS], F[i, F_DAMPER_VEL], F[i, F_TOOL_POS], F[i, F_TOOL_VEL] = out[4], out[5], out[6], out[7]
            lim = G[G_HANDLE_TORQUE_LIMIT]
            tau = min(max(tau, -lim), lim)
            x1, v1 = intent_at(EYE[i], SEG[i], t + period)
            F[i, F_HANDLE_TORQUE] = tau
            F[i, F_HANDLE_POS], F[i, F_HANDLE_VEL] = _handle(F[i, F_HANDLE_POS], F[i, F_HANDLE_VEL], G[G_HANDLE_INERTIA], tau, F[i, F_INTENT_POS],
                                             F[i, F_INTENT_VEL], x1, v1, F[i, F_ARM_K], F[i, F_ARM_B], period)
            F[i, F_INTENT_POS], F[i, F_INTENT_VEL] = x1, v1

            # 3. the controller, the lane's law, the limits
            kind = int(F[i, F_LAW_KIND])
            if k == 0.0:
                F[i, F_HANDLE_VEL_FILT], F[i, F_MOTOR_VEL_FILT], F[i, F_MOTOR_POS_PREV] = hv, 0.0, mp
                F[i, F_LAW_SPEED] = abs(hv) if kind == 2 else 0.0
                if math.isfinite(mp):
                    F[i, F_LAST_POS_SET] = _clamp_c(mp, G[G_JOINT_MIN], G[G_JOINT_MAX])
            vm, vs, torque, q_set = _teleop(F[i, F_HANDLE_VEL_FILT], F[i, F_MOTOR_VEL_FILT], F[i, F_MOTOR_POS_PREV], hp, hv, mp, sp,
                                            period, G[G_LOWPASS] != 0.0, G[G_ALPHA], G[G_CM_KP],
                                            G[G_CM_KI], G[G_C1], G[G_C2])
            if kind == 0:
                k_c, b_c = F[i, F_LAW_K], F[i, F_LAW_B]
            else:
                speed = abs(vm)
                if kind == 2:
                    speed = _held(_max, _abs, F[i, F_LAW_SPEED], vm, F[i, F_LAW_DECAY])
                    F[i, F_LAW_SPEED] = speed
                k_c, b_c = _shape(_exp, _sqrt, _min, speed, F[i, F_LAW_K_MIN], F[i, F_LAW_K_MAX],
                                  F[i, F_LAW_D_MIN], F[i, F_LAW_D_MAX], F[i, F_LAW_RATE], F[i, F_LAW_V_MIN],
                                  F[i, F_LAW_INERTIA], F[i, F_LAW_B_MAX])
            F[i, F_HANDLE_VEL_FILT], F[i, F_MOTOR_VEL_FILT], F[i, F_MOTOR_POS_PREV] = vm, vs, mp
            finite = (math.isfinite(torque) and math.isfinite(q_set) and math.isfinite(k_c)
                      and math.isfinite(b_c))
            tau_s, q_s, k_s, b_s = _limit(_clamp_c, torque, q_set, k_c, b_c, F[i, F_LAST_POS_SET],
                                          G[G_MAX_STEP], G[G_JOINT_MIN], G[G_JOINT_MAX], G[G_TORQUE_CMD_LIMIT],
                                          F[i, F_LIMIT_K_MIN], F[i, F_LIMIT_K_MAX], F[i, F_LIMIT_B_MAX])
            if finite:
                F[i, F_LAST_POS_SET] = q_s
            else:
                tau_s, q_s, k_s, b_s = 0.0, 0.0, 0.0, 0.0
            F[i, F_CMD_TORQUE] = _quantize(Q[Q_TORQUE_CMD, 0], Q[Q_TORQUE_CMD, 1], Q[Q_TORQUE_CMD, 2], Q[Q_TORQUE_CMD, 3], tau_s)
            F[i, F_CMD_POS] = _quantize(Q[Q_POS_SET, 0], Q[Q_POS_SET, 1], Q[Q_POS_SET, 2], Q[Q_POS_SET, 3], q_s)
            F[i, F_CMD_K] = _quantize(Q[Q_K_SET, 0], Q[Q_K_SET, 1], Q[Q_K_SET, 2], Q[Q_K_SET, 3], k_s)
            F[i, F_CMD_B] = _quantize(Q[Q_B_SET, 0], Q[Q_B_SET, 1], Q[Q_B_SET, 2], Q[Q_B_SET, 3], b_s)
            # supervision, the loop's rule on the same measurements, from the SYNC the nodes enable on
            halt = finite and k >= G[G_ENABLE_SYNC] and not _motion(hp, hv, tp, tv, G[G_POSITION_LIMIT], G[G_VELOCITY_LIMIT],
                                                               G[G_TRACKING_ERROR])
            if halt:  # the halting cycle's row holds the halt commands, as the loop's does
                tau_s, q_s, k_s, b_s = 0.0, mp, G[G_HALT_K], G[G_HALT_B]

            # 4. the row, the trace, the script
            row = ROW[i]
            row[0], row[1], row[2], row[3], row[4], row[5] = t, k, hp, hv, tau_s, ht
            row[6], row[7], row[8], row[9], row[10], row[11] = q_s, mp, tp, tv, k_s, kk
            row[12], row[13], row[14], row[15], row[16] = b_s, bb, sp, abs(vm), 0.0
            if F[i, F_RECORD_TRACE] != 0.0:
                n_rows = int(F[i, F_TRACE_ROWS])
                for j in range(NCOL):
                    TR[i, n_rows, j] = row[j]
                F[i, F_TRACE_ROWS] = n_rows + 1
                if n_rows + 1 == chunk:
                    EV[i] |= EV_FLUSH
            F[i, F_CYCLE] = k + 1.0
            if not finite:
                EV[i] |= EV_FAIL
                flagged = True
                continue
            if halt:
                EV[i] |= EV_HALT
                flagged = True
                continue
            if _script(BLOCK, PM, DM, EYE, DUE, SEG, DL, i, t, hp, hv, tp, tv):
                EV[i] |= EV_HOOK
            elif k + 1.0 >= F[i, F_CYCLE_CAP]:
                EV[i] |= EV_CAP
            if EV[i] != 0:
                flagged = True
        ran += 1
        if flagged:
            break
    return ran


@numba.njit(cache=True, inline="always")
def _script(BLOCK, PM, DM, EYE, DUE, SEG, DL, i, t, hp, hv, tp, tv):
    """The block's script and the participant's eyes for one cycle of lane ``i``, up to their
    next decision. Returns True when the cycle holds one, for Python to run: the script's
    (``DUE[i, 0]``; the eyes then not run) or the eyes' (``DUE[i, 1]``)."""
    due = block_watch(BLOCK[i], PM[i], DM[i], t, hp, hv, tp, tv)
    if due == IDLE:
        return False
    DUE[i, 0], DUE[i, 1] = due, 0
    if due != NOTHING:
        return True
    seen = eyes_watch(EYE[i], DL[i], SEG[i], t, tp)
    DUE[i, 1] = seen
    return seen != 0


def _refresh_cache() -> None:
    """Drop the compiled kernel from Numba's cache when a file it compiles in has changed.

    Numba checks a cached function against its own file only; :func:`advance` inlines
    functions from other files (the physics, the controller, the law, the clamps), so a change
    there would otherwise leave a stale kernel in the cache. The digest of every such file is
    kept beside the cache; when it differs, every cached function of this module is flushed.
    """
    import hashlib
    import sys
    from pathlib import Path

    names = sorted({fn.__module__ for fn in (*SHARED_RULES, *BENCH_FUNCTIONS)}) + [__name__]
    mods = [sys.modules[name] for name in names]
    h = hashlib.sha256()
    for m in mods:
        h.update(Path(str(m.__file__)).read_bytes())
    digest = h.hexdigest()
    try:
        stamp = Path(cast(Any, advance)._cache._cache_path) / "batch_kernel.sources"  # numba's cache folder
        if stamp.exists() and stamp.read_text() == digest:
            return
        for obj in list(globals().values()):
            cache = getattr(obj, "_cache", None)
            if isinstance(obj, numba.core.registry.CPUDispatcher) and cache is not None \
                    and hasattr(cache, "flush"):
                cache.flush()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except (OSError, AttributeError):  # no cache to keep in step (read-only, or another Numba)
        pass


_refresh_cache()
