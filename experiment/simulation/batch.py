"""Blocks of the study on the batch engines (compiled, and the numpy reference :mod:`dyrac.harness.batch`).

:func:`run_blocks` runs many blocks at once, each a lane of a
:class:`~dyrac.harness.batch.BatchBench`, with exactly what
:func:`dyrac.experiment.simulation.lockstep.run_block` puts on the in-process bus: the
block's law, a :class:`~dyrac.experiment.participants.synthetic.SyntheticOperator` on the
handle, the block's :class:`~dyrac.experiment.domain.task.BlockTask` as the lane's
``on_cycle`` hook with the lane's wall switch. Participants, tasks and
measures are the same objects, unchanged; each block is still a pure
function of (configuration, protocol, participant, seed, block), so its
trials are those of the bus path (``tests/test_batch.py`` compares them).

The lane ends with the cycle in which the block's script ended; the bus
path sends twenty more halt cycles, which are traced there but belong to no
trial.

Two engines run the lanes, with the same results (``tests/test_batch.py``),
each for one reason:

* ``compiled`` (what studies, sweeps and fits run on):
  :mod:`dyrac.experiment.simulation.kernel`, every lane's cycles in compiled code,
  the task and participant objects called only in the cycles where they
  decide something; a study's lanes are its learning participants, and only
  compiled lanes make so few of them fast;
* ``numpy`` (the compiled engine's reference):
  :class:`~dyrac.harness.batch.BatchBench`, the objects' hooks every cycle;
  the tests hold the compiled engine to it, bit for bit, where the bus path
  would take too long. No command runs on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable

from dyrac.harness.batch import BatchBench, Lane, LaneResult, cached_protocol
from dyrac.harness.parts import law_from, limiter_from
from dyrac.loop.trace import Trace

from dyrac.experiment.domain.study_protocol import PHASES, BlockSpec, StudyProtocol
from dyrac.experiment.domain.task import BlockTask, TrialRecord
from dyrac.experiment.participants.synthetic import Participant, SyntheticOperator, trial_rng
from .lockstep import BlockFailed

#: lanes per batch: wide enough that the per-cycle array work is small per lane
DEFAULT_WIDTH = 64
ENGINES = ("compiled", "numpy")  #: the first is the default: what the study runs on


@dataclass
class BlockJob:
    """One block to simulate; ``key`` comes back with its result."""

    spec: BlockSpec
    person: Participant
    seed: int
    key: Any = None
    cfg: dict[str, Any] | None = None  #: this block's configuration (default: the batch's)
    record_trace: bool | None = None  #: keep this block's trace (default: ``run_blocks``'s)
    learner: Any = None  #: the participant's learner (:mod:`dyrac.experiment.participants.learning`), or None


@dataclass
class BlockRun:
    job: BlockJob
    records: list[TrialRecord]  #: the trials that ended (before the halt, for a halted block)
    sim_time_s: float
    trace: Trace | None
    #: why the block's run halted (the bus path's stop reason: motion beyond the safety
    #: envelope, a non-finite command); None for a block whose script ended
    halted: str | None = None


def _lane(cfg: dict[str, Any], protocol: StudyProtocol, job: BlockJob, period: float,
          record_trace: bool) -> tuple[Lane, BlockTask]:
    spec, person = job.spec, job.person
    c = job.cfg or cfg
    phase_index = PHASES.index(spec.phase)
    seed, number, block = job.seed, person.number, spec.block
    op = SyntheticOperator(person, spec.task, c["handle"]["inertia"], period,
                           lambda trial: trial_rng(seed, number, phase_index, block, trial), job.learner)
    walls: list[Callable[[float, bool], None]] = []

    def set_wall(pos: float, enabled: bool) -> None:
        walls[0](pos, enabled)

    task = BlockTask(spec, protocol, set_wall, listeners=[op.on_event], observers=[op.observe])
    env = c["environment"]
    lane = Lane(law_from(c, spec.mode), op.operator, max(1, round(task.max_duration() / period)),
                on_cycle=task.on_cycle, on_start=lambda ctl: walls.append(ctl.set_environment),
                stop=task.done, limits=limiter_from(c, period).limits,
                stiffness_cutoff_hz=c["actuator"]["stiffness_cutoff_hz"],
                trace=Trace() if record_trace else None,
                wall=(env["wall_position"], env["wall_enabled"]), tag=(job, task))
    return lane, task


def run_blocks(cfg: dict[str, Any], protocol: StudyProtocol, jobs: Iterable[BlockJob],
               width: int = DEFAULT_WIDTH, record_trace: bool = True,
               on_done: Callable[[BlockRun], None] | None = None,
               engine: str | None = None) -> list[BlockRun]:
    """Run every block of ``jobs``, ``width`` at a time; results in the order they end.

    A block whose run halted comes back with :attr:`BlockRun.halted` set, its trials
    those that ended before the halt. Raises
    :class:`~dyrac.experiment.simulation.lockstep.BlockFailed` for a block whose script failed or did
    not end in its time (as :func:`~dyrac.experiment.simulation.lockstep.run_block`).
    """
    if _engine(engine) == "compiled":
        it = iter(jobs)
        return _compiled(cfg, protocol, lambda: next(it, None), None, width, record_trace, on_done)
    dbc = cached_protocol(cfg)
    period = dbc.period
    bench = BatchBench(cfg, width, dbc)
    out: list[BlockRun] = []

    def lanes() -> Iterable[Lane]:
        for job in jobs:
            keep = record_trace if job.record_trace is None else job.record_trace
            yield _lane(cfg, protocol, job, period, keep)[0]

    def done(res: LaneResult) -> None:
        job, task = res.lane.tag
        run = _finished(job, task, res)
        out.append(run)
        if on_done is not None:
            on_done(run)

    bench.run(lanes(), on_result=done)
    return out


def run_chains(cfg: dict[str, Any], protocol: StudyProtocol, chains: list[list[BlockJob]],
               width: int = DEFAULT_WIDTH, record_trace: bool = True,
               on_done: Callable[[BlockRun], None] | None = None,
               engine: str | None = None) -> list[BlockRun]:
    """Run chains of blocks: the blocks of a chain one after the other (a participant's, who
    learns from block to block), the chains side by side, up to ``width`` at once.

    A chain ends with a block that halted (:attr:`BlockRun.halted`): its later blocks are
    not run (they would build on a block that did not run as planned)."""
    from collections import deque

    width = max(1, min(width, len(chains)))
    ready = deque((c, 0) for c in range(len(chains)))
    if _engine(engine) == "compiled":
        job_chain: dict[int, tuple[int, int]] = {}

        def next_job() -> BlockJob | None:
            while ready:
                c, pos = ready.popleft()
                if pos < len(chains[c]):
                    job = chains[c][pos]
                    job_chain[id(job)] = (c, pos)
                    return job
            return None

        def after(run: BlockRun) -> None:
            c, pos = job_chain.pop(id(run.job))
            if run.halted is None:
                ready.append((c, pos + 1))

        return _compiled(cfg, protocol, next_job, after, width, record_trace, on_done)
    dbc = cached_protocol(cfg)
    period = dbc.period
    bench = BatchBench(cfg, width, dbc)
    where: dict[int, tuple[int, int]] = {}
    out: list[BlockRun] = []

    def next_lane() -> Lane | None:
        while ready:
            c, pos = ready.popleft()
            if pos < len(chains[c]):
                job = chains[c][pos]
                keep = record_trace if job.record_trace is None else job.record_trace
                lane = _lane(cfg, protocol, job, period, keep)[0]
                where[id(lane)] = (c, pos)
                return lane
        return None

    def done(res: LaneResult) -> None:
        job, task = res.lane.tag
        c, pos = where.pop(id(res.lane))
        run = _finished(job, task, res)
        out.append(run)
        if on_done is not None:
            on_done(run)
        if run.halted is None:
            ready.append((c, pos + 1))

    bench.run(next_lane, on_result=done)
    return out


def _finished(job: BlockJob, task: BlockTask, res: LaneResult) -> BlockRun:
    return _block_run(job, task, res.halted, res.sim_time_s, res.lane.trace)


def _block_run(job: BlockJob, task: BlockTask, halted: str | None, sim_time_s: float,
               trace: Trace | None) -> BlockRun:
    key = job.spec.key
    if task.error is not None:
        raise BlockFailed(f"{key}: {type(task.error).__name__}: {task.error}") from task.error
    if halted is None and not task.done():
        raise BlockFailed(f"{key}: the block did not finish in {sim_time_s:g} s")
    return BlockRun(job, task.records, sim_time_s, trace, halted)


def _engine(engine: str | None) -> str:
    engine = engine or ENGINES[0]
    if engine not in ENGINES:
        raise ValueError(f"unknown batch engine {engine!r} (choose from {', '.join(ENGINES)})")
    return engine


def _compiled(cfg: dict[str, Any], protocol: StudyProtocol, next_job: Callable[[], BlockJob | None],
              after: Callable[[BlockRun], None] | None, width: int, record_trace: bool,
              on_done: Callable[[BlockRun], None] | None) -> list[BlockRun]:
    from .compiled import CompiledBatch

    out: list[BlockRun] = []

    def done(job: BlockJob, task: BlockTask, halted: str | None, sim: float, trace: Trace | None) -> None:
        run = _block_run(job, task, halted, sim, trace)
        out.append(run)
        if on_done is not None:
            on_done(run)
        if after is not None:
            after(run)

    CompiledBatch(cfg, protocol, width, record_trace).run(next_job, done)
    return out
