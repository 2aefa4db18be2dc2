"""The whole study in simulation: every participant's blocks, resumable, in parallel.

:func:`run_simulated_study` runs the plan (participants x their blocks, in
the protocol's order) with synthetic participants
(:mod:`dyrac.experiment.participants.synthetic`), writes the study directory
(:mod:`dyrac.experiment.domain.store`) as blocks finish and skips what a previous run of
the same study in the same directory already finished.

Randomness. Participant p is drawn from ``(seed, p)``; every trial's scatter
comes from ``(seed, p, phase, block, trial)``; the bench is lockstep.

Learning. A participant learns from every trial's displayed result
(:mod:`dyrac.experiment.participants.learning`), so a block depends on the participant's
earlier blocks: each participant's blocks run in order, in one process, with
one learner carried from block to block. The learner is a pure function of
the earlier trial records, so a resumed study rebuilds it from
``trials.csv`` (:meth:`~dyrac.experiment.participants.learning.Learner.replay`) and goes
on as an uninterrupted run would. ``jobs > 1`` runs participants in worker
processes and writes their blocks in plan order, so the files are the same
as with one process.

Halts. A block whose run the loop halts (motion beyond the safety envelope;
the batch engines apply the bus path's rule, :mod:`dyrac.loop.supervision`)
is recorded in ``blocks.csv`` with its reason in ``halted`` and none of its
trials in ``trials.csv``; its participant's later blocks are not run (they
would learn from a block that did not run as planned), on resume neither.
The summary names every halted block (:attr:`StudySummary.halted`).
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, TextIO

from dyrac.experiment.domain.store import StudyDir, read_trials, save_trace
from dyrac.experiment.domain.study_protocol import PHASES, BlockSpec, StudyProtocol
from dyrac.experiment.participants.synthetic import POPULATION, Participant
from dyrac.experiment.simulation.lockstep import run_block

#: rough bench seconds per trial, for the progress bar's estimate before the first blocks
_EST_TRIAL = {"precision": 2.0, "dynamic": 2.3, "free": 0.0}


@dataclass(frozen=True)
class StudyOptions:
    participants: tuple[int, ...] = tuple(range(1, 25))
    seed: int = 1
    phases: tuple[str, ...] = PHASES
    trials_per_block: int | None = None  #: only the first N trials of each block
    traces: bool = True  #: write each block's trace
    jobs: int = 1  #: worker processes
    engine: str = "batch"  #: "batch" (the batch simulator) or "bus" (the in-process bus)
    batch_width: int = 64  #: lanes per batch (engine "batch")


@dataclass
class StudySummary:
    blocks_run: int = 0
    blocks_skipped: int = 0
    trials: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    per_block: list[tuple[str, float, float]] = field(default_factory=list)
    #: a KeyboardInterrupt (Ctrl-C, or a signal handler raising it) ended the run early;
    #: the blocks finished are on disk, the one running is run again on resume
    interrupted: bool = False
    #: every block of the study (this run's and earlier runs') whose run halted:
    #: (``P01 reference_b1_PR``, the halt reason), in plan order
    halted: list[tuple[str, str]] = field(default_factory=list)
    blocks_not_run: int = 0  #: later blocks of the halted blocks' participants, not run

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def study_meta(cfg: dict[str, Any], protocol: StudyProtocol, options: StudyOptions,
               source: str) -> dict[str, Any]:
    """What ``study.json`` records; a resumed study must match it (participants aside).

    Keyed on content, not names: the protocol's and the configuration's contents, and the
    protocol identity of the DBC the configuration names (its version and wire-layout hash), so a
    DBC edited between two runs is refused on resume even under the same path.
    """
    from dyrac.harness.parts import protocol_from

    return {"version": 1, "source": source, "seed": options.seed, "phases": list(options.phases),
            "dbc_identity": str(protocol_from(cfg).identity),
            "trials_per_block": options.trials_per_block, "traces": options.traces,
            "protocol": protocol.raw, "config": cfg,
            "population": {k: list(v) for k, v in POPULATION.items()},
            "participants": list(options.participants)}


def block_estimate(spec: BlockSpec, protocol: StudyProtocol) -> float:
    """Rough bench seconds of a block (for progress before measured ones come in)."""
    if spec.task == "free":
        return spec.duration + protocol.precision["lead_in"]
    return protocol.precision["lead_in"] + spec.trials * _EST_TRIAL[spec.task]


class Progress:
    """One line on stderr: blocks done, bench time, speed, time left.

    On a terminal the line is redrawn in place; otherwise a line is printed
    at most every ``every`` s of wall time and at the end.
    """

    def __init__(self, total_blocks: int, total_estimate: float, stream: TextIO | None = None,
                 every: float = 10.0) -> None:
        self.total = total_blocks
        self.estimate = total_estimate
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every
        self.done = 0
        self.sim_done = 0.0
        self.est_done = 0.0
        self.t0 = time.perf_counter()
        self._last = -1e9

    def update(self, label: str, sim_time: float, estimate: float) -> None:
        self.done += 1
        self.sim_done += sim_time
        self.est_done += estimate
        now = time.perf_counter()
        if not self.tty and now - self._last < self.every and self.done < self.total:
            return
        self._last = now
        wall = now - self.t0
        frac = self.est_done / self.estimate if self.estimate > 0 else self.done / max(1, self.total)
        left = wall * (1 - frac) / frac if frac > 0 else float("nan")
        width = 24
        fill = int(round(width * min(1.0, frac)))
        speed = self.sim_done / wall if wall > 0 else 0.0
        line = (f"[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} blocks  {label:<26} "
                f"bench {self.sim_done:7.0f} s  {speed:5.1f}x  left {_clock(left)}")
        if self.tty:
            self.stream.write("\r" + line)
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def drop(self, blocks: int, estimate: float) -> None:
        """``blocks`` of the plan will not run (their participant's block halted): out of the total."""
        self.total -= blocks
        self.estimate -= estimate


def _clock(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _work(args: tuple, learner: Any = None) -> tuple[list, float, float, str | None]:
    """One block in a worker process (or in this one): records, bench time, wall time, the
    halt reason (None: the block ran to its end)."""
    cfg, raw, spec, person, seed, trace_path = args
    protocol = StudyProtocol(raw)
    t0 = time.perf_counter()
    out = run_block(cfg, protocol, spec, person, seed, record_trace=trace_path is not None,
                    dbc=_compiled_dbc(cfg), learner=learner)
    if trace_path is not None and out.trace is not None and out.records and out.halted is None:
        save_trace(Path(trace_path), out.trace, out.records, out.period)
    return out.records, out.result.sim_time_s, time.perf_counter() - t0, out.halted


def _work_batch(args: tuple, on_block: Callable[[int, list, float, str | None], None] | None = None
                ) -> list[tuple[int, list, float, float, str | None]]:
    """Participants' blocks on the batch simulator (in a worker process or in this one).

    ``args``: (cfg, protocol, chains, width); a chain is one participant's remaining blocks
    in order, with its learner: [(index, spec, person, seed, trace path, learner), ...].
    The chains run side by side, each chain's blocks one after the other; a chain ends with
    a block that halted. Returns (index, records, bench time, wall time, halt reason) per
    block run, in the order given; a block's wall time is its share of the whole by bench
    time (the blocks ran together). In this process, ``on_block(index, records, bench time,
    halt reason)`` is also told of every block as it ends.
    """
    from dyrac.experiment.simulation.batch import BlockJob, run_chains

    cfg, raw, chains, width = args
    protocol = StudyProtocol(raw)
    period = _compiled_dbc(cfg).period
    t0 = time.perf_counter()
    paths = {}
    jobs: list[list[Any]] = []
    for chain in chains:
        jobs.append([])
        for index, spec, person, seed, trace_path, learner in chain:
            jobs[-1].append(BlockJob(spec, person, seed, key=index, record_trace=trace_path is not None,
                                     learner=learner))
            paths[index] = trace_path
    got: dict[int, tuple[list, float, str | None]] = {}

    def done(run: Any) -> None:
        path = paths[run.job.key]
        if path is not None and run.trace is not None and run.records and run.halted is None:
            save_trace(Path(path), run.trace, run.records, period)
        run.trace = None  # written: a study's traces would not fit in memory together
        got[run.job.key] = (run.records, run.sim_time_s, run.halted)
        if on_block is not None:
            on_block(run.job.key, run.records, run.sim_time_s, run.halted)

    run_chains(cfg, protocol, jobs, width=width, on_done=done)
    wall = time.perf_counter() - t0
    total = sum(sim for _, sim, _ in got.values()) or 1.0
    return [(i, got[i][0], got[i][1], wall * got[i][1] / total, got[i][2])
            for chain in chains for i, *_ in chain if i in got]


def _work_participant(job: tuple) -> list[tuple[list, float, float, str | None]]:
    """One participant's remaining blocks, in order, with its learner (a worker process), up
    to the first that halted."""
    learner, blocks = job
    out = []
    for args in blocks:
        out.append(_work(args, learner))
        if out[-1][3] is not None:
            break
    return out


def _learners(store: StudyDir, people: dict[int, Participant], protocol: StudyProtocol,
              options: StudyOptions, done: set) -> dict[int, Any]:
    """Every participant's learner as its finished blocks left it (replayed from trials.csv)."""
    learners = {p: people[p].learner(options.seed) for p in options.participants}
    path = store.trials_path
    if not done or not path.exists():
        return learners
    rows = read_trials(path)
    by_block: dict[tuple[int, str, int], list] = {}
    for r in rows:
        by_block.setdefault((r["participant"], r["phase"], r["block"]), []).append(SimpleNamespace(**r))
    for p in options.participants:
        for spec in protocol.blocks(p, options.phases, options.trials_per_block):
            if (p, spec.phase, spec.block) in done:
                recs = sorted(by_block.get((p, spec.phase, spec.block), []), key=lambda r: r.trial)
                learners[p].replay(recs)
    return learners


_DBC: dict[str, Any] = {}  # the compiled DBC of this process, by the configuration's DBC path


def _compiled_dbc(cfg: dict[str, Any]) -> Any:
    """The DBC compiled once per process (a worker process compiles its own, once)."""
    from dyrac.harness.parts import protocol_from

    key = str(cfg["bus"]["dbc"] or "")
    if key not in _DBC:
        _DBC[key] = protocol_from(cfg)
    return _DBC[key]


def run_simulated_study(out: str | Path, cfg: dict[str, Any], protocol: StudyProtocol,
                        options: StudyOptions, progress: bool | TextIO = True,
                        telemetry: Callable[[int, BlockSpec], Any] | None = None) -> StudySummary:
    """Run (or resume) the study in ``out``; see the module docstring.

    :param progress: True for the stderr progress line, a stream for it elsewhere, False for none.
    :param telemetry: ``(participant, block) -> session`` with ``listener`` (a loop listener), ``task``
        (a task view) and ``finish(result)`` (``telemetry.session.RunTelemetry``); one
        process only.
    """
    if options.jobs < 1:
        raise ValueError("jobs must be at least 1")
    if options.engine not in ("batch", "bus"):
        raise ValueError(f"engine must be batch or bus, got {options.engine!r}")
    if telemetry is not None and options.jobs != 1:
        raise ValueError("telemetry needs one process (jobs 1)")
    with StudyDir(out) as store:
        store.open(study_meta(cfg, protocol, options, "sim"))
        return _run_study(store, cfg, protocol, options, progress, telemetry)


def _run_study(store: StudyDir, cfg: dict[str, Any], protocol: StudyProtocol, options: StudyOptions,
               progress: bool | TextIO,
               telemetry: Callable[[int, BlockSpec], Any] | None) -> StudySummary:
    done = store.done_blocks()
    halted_before = {p for p, _, _ in store.halted_blocks()}
    people = {p: Participant.draw(p, options.seed) for p in options.participants}
    store.write_participants([people[p].as_dict() for p in options.participants])
    todo: list[tuple[int, int, BlockSpec]] = []
    summary = StudySummary()
    for p in options.participants:
        g = protocol.group_of(p)
        for spec in protocol.blocks(p, options.phases, options.trials_per_block):
            if (p, spec.phase, spec.block) in done:
                summary.blocks_skipped += 1
            elif p not in halted_before:  # a participant whose block halted goes no further
                todo.append((p, g, spec))
    bar = None
    if progress and todo:
        stream = progress if not isinstance(progress, bool) else None
        bar = Progress(len(todo), sum(block_estimate(s, protocol) for _, _, s in todo), stream)
    wall0 = time.perf_counter()

    def args_of(p: int, spec: BlockSpec) -> tuple:
        path = None
        if options.traces and spec.task != "free":
            path = str(store.trace_path(p, spec.key))
        return (cfg, protocol.raw, spec, people[p], options.seed, path)

    def record(p: int, g: int, spec: BlockSpec, records: list, sim: float, wall: float,
               halted: str | None = None) -> None:
        if halted is not None:
            records = []  # a halted block's trials are not data
        store.append_trials(p, g, records)
        store.block_done(p, g, spec.phase, spec.block, spec.condition, len(records), sim, wall, "sim",
                         halted)
        summary.blocks_run += 1
        summary.trials += len(records)
        summary.sim_time_s += sim
        summary.per_block.append((f"P{p:02d} {spec.key}", sim, wall))
        if bar is not None:
            if halted is not None:  # the participant's later blocks will not run: the bar ends without them
                at = next(i for i, (q, _, s) in enumerate(todo) if q == p and s.key == spec.key)
                rest = [s for q, _, s in todo[at + 1:] if q == p]
                bar.drop(len(rest), sum(block_estimate(s, protocol) for s in rest))
            bar.update(f"P{p:02d} {spec.key}", sim, block_estimate(spec, protocol))

    learners = _learners(store, people, protocol, options, done)
    try:
        if options.engine == "batch" and telemetry is None:
            # each participant a chain of blocks (it learns from block to block), the chains side
            # by side in batches of batch_width participants, each batch a task for a process;
            # written in plan order as batches finish
            per: dict[int, list[int]] = {}
            for i, (p, _, _) in enumerate(todo):
                per.setdefault(p, []).append(i)
            chains = []
            for p, idx in per.items():
                chains.append([(i, todo[i][2], people[p], options.seed, args_of(p, todo[i][2])[-1],
                                learners[p]) for i in idx])
            # as many batches as processes (at least), none wider than batch_width
            n = max(options.jobs, -(-len(chains) // options.batch_width))
            groups = [chains[k * len(chains) // n:(k + 1) * len(chains) // n] for k in range(n)]
            tasks = [(cfg, protocol.raw, g, options.batch_width) for g in groups if g]

            def take(out: list) -> None:
                for i, records, sim, wall, halted in out:
                    p, g, spec = todo[i]
                    record(p, g, spec, records, sim, wall, halted)

            if options.jobs == 1:
                # in this process: each block written as soon as every block before it in
                # the plan is (one participant's blocks end in plan order)
                pending: dict[int, tuple[list, float, float, str | None] | None] = {}
                nxt = [0]  # the next block of the plan to write
                last = [time.perf_counter()]

                def on_block(i: int, records: list, sim: float, halted: str | None) -> None:
                    now = time.perf_counter()
                    pending[i] = (records, sim, now - last[0], halted)
                    last[0] = now
                    if halted is not None:  # the participant's later blocks will not come
                        pending.update((j, None) for j in per[todo[i][0]] if j > i)
                    while nxt[0] in pending:
                        j = nxt[0]
                        got = pending.pop(j)
                        nxt[0] += 1
                        if got is not None:
                            p, g, spec = todo[j]
                            record(p, g, spec, *got)

                for t in tasks:
                    _work_batch(t, on_block)
            else:
                ctx = multiprocessing.get_context("spawn")
                with ctx.Pool(min(options.jobs, len(tasks))) as pool:  # never more workers than work
                    for out in pool.imap(_work_batch, tasks, chunksize=1):
                        take(out)
        elif options.jobs == 1:
            stopped: set[int] = set()  # participants whose block halted in this run
            for p, g, spec in todo:
                if p in stopped:
                    continue
                if telemetry is None:
                    one = _work(args_of(p, spec), learners[p])
                else:
                    one = _run_with_telemetry(cfg, protocol, spec, people[p], options, telemetry(p, spec),
                                              args_of(p, spec)[-1], learners[p])
                record(p, g, spec, *one)
                if one[3] is not None:
                    stopped.add(p)
        else:
            # one participant per worker task (its blocks depend on each other); written in plan
            # order, so the files come out as with one process; on any error or an interruption
            # the workers are terminated at once (finished participants are on disk)
            blocks_of: dict[int, list[tuple[int, BlockSpec]]] = {}
            for p, g, spec in todo:
                blocks_of.setdefault(p, []).append((g, spec))
            jobs = [(learners[p], [args_of(p, spec) for _, spec in blocks]) for p, blocks in blocks_of.items()]
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(options.jobs, len(jobs))) as pool:  # never more workers than participants
                results = pool.imap(_work_participant, jobs, chunksize=1)
                for (p, blocks), outs in zip(blocks_of.items(), results):
                    for (g, spec), one in zip(blocks, outs):  # up to a halted block
                        record(p, g, spec, *one)
    except KeyboardInterrupt:
        summary.interrupted = True
        # the signal may land between a block's row reaching the disk and its count here: the
        # summary counts what is on disk
        summary.blocks_run, summary.trials, summary.sim_time_s = store.blocks_since(done)
    summary.wall_time_s = time.perf_counter() - wall0
    halted = store.halted_blocks()
    finished, stopped = store.done_blocks(), {p for p, _, _ in halted}
    for p in options.participants:
        for spec in protocol.blocks(p, options.phases, options.trials_per_block):
            key = (p, spec.phase, spec.block)
            if key in halted:
                summary.halted.append((f"P{p:02d} {spec.key}", halted[key]))
            elif p in stopped and key not in finished:
                summary.blocks_not_run += 1
    return summary


def _run_with_telemetry(cfg: dict[str, Any], protocol: StudyProtocol, spec: BlockSpec, person: Participant,
                        options: StudyOptions, session: Any,
                        trace_path: str | None, learner: Any = None) -> tuple[list, float, float, str | None]:
    from .display import TaskViewListener

    t0 = time.perf_counter()
    result = None
    try:
        out = run_block(cfg, protocol, spec, person, options.seed,
                        listeners=[TaskViewListener(session.task, f"P{person.number:02d}")],
                        record_trace=True, telemetry=session.listener, dbc=_compiled_dbc(cfg),
                        learner=learner)
        result = out.result
    finally:
        session.finish(result)
    if trace_path is not None and out.trace is not None and out.records and out.halted is None:
        save_trace(Path(trace_path), out.trace, out.records, out.period)
    return out.records, out.result.sim_time_s, time.perf_counter() - t0, out.halted
