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
    K QY QYD SY SYD DY DYD X V WPOS WEN
    HX HV HTAU REFX REFV KOP BOP
    CTAU CQ CK CB HOLD
    HVF MVF MPP LAWS LAST
    LKIND LK LB LKMIN LKMAX LDMIN LDMAX LRATE LVMIN LINER LBMAX LDECAY
    KLO KHI BHI
    SC0 SC1 SC2 SC3 SC4 SC5 SF0 SF1 SF2 SF3 SF4 SF5
    CYCLES ENVN TROWS TREC
""")
#: bench-wide constants (``G[name]``)
GLOBALS = _names("""
    PERIOD ENABLE FIRST SAFEK SAFEB HJ HTLIM KP KI C1 C2 LOWPASS ALPHA
    JMIN JMAX MAXSTEP HT M KW BW MKMIN MKMAX MBMAX SUB MARGIN HC HF
    JC0 JC1 JC2 JC3 JC4 JC5 JF0 JF1 JF2 JF3 JF4 JF5
    PLIM VLIM TERR HALTK HALTB
""")
#: the signals values cross the bus in (``Q[name] = (minimum, maximum, scale, offset)``)
SIGNALS = _names("HPOS HVEL HTAUS MOTOR TOOL TOOLV SPRING KS BS POSSET KSET BSET TAUCMD")

F_ = {n: i for i, n in enumerate(FIELDS)}
G_ = {n: i for i, n in enumerate(GLOBALS)}
Q_ = {n: i for i, n in enumerate(SIGNALS)}
NF, NG, NQ = len(FIELDS), len(GLOBALS), len(SIGNALS)
# the columns by name, as the compiled code reads them (numba takes module-level ints as constants);
# written out so that a reader and a type checker see every name, and held to the lists above
(F_K, F_QY, F_QYD, F_SY, F_SYD, F_DY, F_DYD, F_X, F_V, F_WPOS, F_WEN, F_HX, F_HV, F_HTAU, F_REFX,
 F_REFV, F_KOP, F_BOP, F_CTAU, F_CQ, F_CK, F_CB, F_HOLD, F_HVF, F_MVF, F_MPP, F_LAWS, F_LAST,
 F_LKIND, F_LK, F_LB, F_LKMIN, F_LKMAX, F_LDMIN, F_LDMAX, F_LRATE, F_LVMIN, F_LINER, F_LBMAX,
 F_LDECAY, F_KLO, F_KHI, F_BHI, F_SC0, F_SC1, F_SC2, F_SC3, F_SC4, F_SC5, F_SF0, F_SF1, F_SF2,
 F_SF3, F_SF4, F_SF5, F_CYCLES, F_ENVN, F_TROWS, F_TREC) = range(NF)
(G_PERIOD, G_ENABLE, G_FIRST, G_SAFEK, G_SAFEB, G_HJ, G_HTLIM, G_KP, G_KI, G_C1, G_C2, G_LOWPASS,
 G_ALPHA, G_JMIN, G_JMAX, G_MAXSTEP, G_HT, G_M, G_KW, G_BW, G_MKMIN, G_MKMAX, G_MBMAX, G_SUB,
 G_MARGIN, G_HC, G_HF, G_JC0, G_JC1, G_JC2, G_JC3, G_JC4, G_JC5, G_JF0, G_JF1, G_JF2, G_JF3, G_JF4,
 G_JF5, G_PLIM, G_VLIM, G_TERR, G_HALTK, G_HALTB) = range(NG)
(Q_HPOS, Q_HVEL, Q_HTAUS, Q_MOTOR, Q_TOOL, Q_TOOLV, Q_SPRING, Q_KS, Q_BS, Q_POSSET, Q_KSET, Q_BSET,
 Q_TAUCMD) = range(NQ)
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
            k = F[i, F_K]
            t = k * period
            # 1. the samples, as the frames carry them
            hp = _quantize(Q[Q_HPOS, 0], Q[Q_HPOS, 1], Q[Q_HPOS, 2], Q[Q_HPOS, 3], F[i, F_HX])
            hv = _quantize(Q[Q_HVEL, 0], Q[Q_HVEL, 1], Q[Q_HVEL, 2], Q[Q_HVEL, 3], F[i, F_HV])
            ht = _quantize(Q[Q_HTAUS, 0], Q[Q_HTAUS, 1], Q[Q_HTAUS, 2], Q[Q_HTAUS, 3], F[i, F_HTAU])
            qy, qyd, x, v = F[i, F_QY], F[i, F_QYD], F[i, F_X], F[i, F_V]
            mp = _quantize(Q[Q_MOTOR, 0], Q[Q_MOTOR, 1], Q[Q_MOTOR, 2], Q[Q_MOTOR, 3], qy)
            tp = _quantize(Q[Q_TOOL, 0], Q[Q_TOOL, 1], Q[Q_TOOL, 2], Q[Q_TOOL, 3], x)
            tv = _quantize(Q[Q_TOOLV, 0], Q[Q_TOOLV, 1], Q[Q_TOOLV, 2], Q[Q_TOOLV, 3], v)
            ka, ba = _impedance(F[i, F_SY], F[i, F_DY], G[G_MKMIN], G[G_MKMAX], G[G_MBMAX])
            spring = ka * (qy - x) + ba * (qyd - v)
            sp = _quantize(Q[Q_SPRING, 0], Q[Q_SPRING, 1], Q[Q_SPRING, 2], Q[Q_SPRING, 3], spring)
            kk = _quantize(Q[Q_KS, 0], Q[Q_KS, 1], Q[Q_KS, 2], Q[Q_KS, 3], ka)
            bb = _quantize(Q[Q_BS, 0], Q[Q_BS, 1], Q[Q_BS, 2], Q[Q_BS, 3], ba)

            # 2. the nodes apply what arrived before this SYNC and advance one period
            while F[i, F_ENVN] > 0 and ENVQ[i, 0, 0] <= k:
                F[i, F_WPOS] = ENVQ[i, 0, 1]
                F[i, F_WEN] = ENVQ[i, 0, 2]
                n_env = int(F[i, F_ENVN])
                for j in range(n_env - 1):
                    ENVQ[i, j, 0] = ENVQ[i, j + 1, 0]
                    ENVQ[i, j, 1] = ENVQ[i, j + 1, 1]
                    ENVQ[i, j, 2] = ENVQ[i, j + 1, 2]
                F[i, F_ENVN] = n_env - 1
            if k == 1.0 or k == G[G_ENABLE]:
                F[i, F_HOLD] = qy
            if k >= G[G_FIRST]:
                q_in, k_in, b_in, tau = F[i, F_CQ], F[i, F_CK], F[i, F_CB], F[i, F_CTAU]
            else:
                q_in, k_in, b_in, tau = F[i, F_HOLD], G[G_SAFEK], G[G_SAFEB], 0.0
            wall_on = F[i, F_WEN] != 0.0
            xw = F[i, F_WPOS]
            s_set, d_set = _setpoints(k_in, b_in, G[G_MKMIN], G[G_MKMAX], G[G_MBMAX])
            if wall_on and x + abs(v) * period > xw - G[G_MARGIN]:
                jp = (G[G_JF0], G[G_JF1], G[G_JF2], G[G_JF3], G[G_JF4], G[G_JF5])
                kp = (F[i, F_SF0], F[i, F_SF1], F[i, F_SF2], F[i, F_SF3], F[i, F_SF4], F[i, F_SF5])
                h, nsub = G[G_HF], int(G[G_SUB])
            else:
                jp = (G[G_JC0], G[G_JC1], G[G_JC2], G[G_JC3], G[G_JC4], G[G_JC5])
                kp = (F[i, F_SC0], F[i, F_SC1], F[i, F_SC2], F[i, F_SC3], F[i, F_SC4], F[i, F_SC5])
                h, nsub = G[G_HC], 1
            out = _substeps(jp, kp, kp, h, nsub, G[G_M], G[G_KW], G[G_BW], wall_on, xw,
                            G[G_MKMIN], G[G_MKMAX], G[G_MBMAX], qy, qyd, F[i, F_SY], F[i, F_SYD],
                            F[i, F_DY], F[i, F_DYD], x, v, q_in, s_set, d_set)
            F[i, F_QY], F[i, F_QYD], F[i, F_SY], F[i, F_SYD] = out[0], out[1], out[2], out[3]
            F[i, F_DY], F[i, F_DYD], F[i, F_X], F[i, F_V] = out[4], out[5], out[6], out[7]
            lim = G[G_HTLIM]
            tau = min(max(tau, -lim), lim)
            x1, v1 = intent_at(EYE[i], SEG[i], t + period)
            F[i, F_HTAU] = tau
            F[i, F_HX], F[i, F_HV] = _handle(F[i, F_HX], F[i, F_HV], G[G_HJ], tau, F[i, F_REFX],
                                             F[i, F_REFV], x1, v1, F[i, F_KOP], F[i, F_BOP], period)
            F[i, F_REFX], F[i, F_REFV] = x1, v1

            # 3. the controller, the lane's law, the limits
            kind = int(F[i, F_LKIND])
            if k == 0.0:
                F[i, F_HVF], F[i, F_MVF], F[i, F_MPP] = hv, 0.0, mp
                F[i, F_LAWS] = abs(hv) if kind == 2 else 0.0
                if math.isfinite(mp):
                    F[i, F_LAST] = _clamp_c(mp, G[G_JMIN], G[G_JMAX])
            vm, vs, torque, q_set = _teleop(F[i, F_HVF], F[i, F_MVF], F[i, F_MPP], hp, hv, mp, sp,
                                            period, G[G_LOWPASS] != 0.0, G[G_ALPHA], G[G_KP],
                                            G[G_KI], G[G_C1], G[G_C2])
            if kind == 0:
                k_c, b_c = F[i, F_LK], F[i, F_LB]
            else:
                speed = abs(vm)
                if kind == 2:
                    speed = _held(_max, _abs, F[i, F_LAWS], vm, F[i, F_LDECAY])
                    F[i, F_LAWS] = speed
                k_c, b_c = _shape(_exp, _sqrt, _min, speed, F[i, F_LKMIN], F[i, F_LKMAX],
                                  F[i, F_LDMIN], F[i, F_LDMAX], F[i, F_LRATE], F[i, F_LVMIN],
                                  F[i, F_LINER], F[i, F_LBMAX])
            F[i, F_HVF], F[i, F_MVF], F[i, F_MPP] = vm, vs, mp
            finite = (math.isfinite(torque) and math.isfinite(q_set) and math.isfinite(k_c)
                      and math.isfinite(b_c))
            tau_s, q_s, k_s, b_s = _limit(_clamp_c, torque, q_set, k_c, b_c, F[i, F_LAST],
                                          G[G_MAXSTEP], G[G_JMIN], G[G_JMAX], G[G_HT],
                                          F[i, F_KLO], F[i, F_KHI], F[i, F_BHI])
            if finite:
                F[i, F_LAST] = q_s
            else:
                tau_s, q_s, k_s, b_s = 0.0, 0.0, 0.0, 0.0
            F[i, F_CTAU] = _quantize(Q[Q_TAUCMD, 0], Q[Q_TAUCMD, 1], Q[Q_TAUCMD, 2], Q[Q_TAUCMD, 3], tau_s)
            F[i, F_CQ] = _quantize(Q[Q_POSSET, 0], Q[Q_POSSET, 1], Q[Q_POSSET, 2], Q[Q_POSSET, 3], q_s)
            F[i, F_CK] = _quantize(Q[Q_KSET, 0], Q[Q_KSET, 1], Q[Q_KSET, 2], Q[Q_KSET, 3], k_s)
            F[i, F_CB] = _quantize(Q[Q_BSET, 0], Q[Q_BSET, 1], Q[Q_BSET, 2], Q[Q_BSET, 3], b_s)
            # supervision, the loop's rule on the same measurements, from the SYNC the nodes enable on
            halt = finite and k >= G[G_ENABLE] and not _motion(hp, hv, tp, tv, G[G_PLIM], G[G_VLIM],
                                                               G[G_TERR])
            if halt:  # the halting cycle's row holds the halt commands, as the loop's does
                tau_s, q_s, k_s, b_s = 0.0, mp, G[G_HALTK], G[G_HALTB]

            # 4. the row, the trace, the script
            row = ROW[i]
            row[0], row[1], row[2], row[3], row[4], row[5] = t, k, hp, hv, tau_s, ht
            row[6], row[7], row[8], row[9], row[10], row[11] = q_s, mp, tp, tv, k_s, kk
            row[12], row[13], row[14], row[15], row[16] = b_s, bb, sp, abs(vm), 0.0
            if F[i, F_TREC] != 0.0:
                n_rows = int(F[i, F_TROWS])
                for j in range(NCOL):
                    TR[i, n_rows, j] = row[j]
                F[i, F_TROWS] = n_rows + 1
                if n_rows + 1 == chunk:
                    EV[i] |= EV_FLUSH
            F[i, F_K] = k + 1.0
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
            elif k + 1.0 >= F[i, F_CYCLES]:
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
