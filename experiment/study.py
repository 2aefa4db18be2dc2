"""The whole study in simulation: every participant's blocks, resumable, in parallel.

:func:`run_simulated_study` runs the plan (participants x their blocks, in
the protocol's order) with synthetic participants
(:mod:`dyrac.experiment.operators`), writes the study directory
(:mod:`dyrac.experiment.store`) as blocks finish and skips what a previous run of
the same study in the same directory already finished.

Randomness. Participant p is drawn from ``(seed, p)``; every trial's scatter
comes from ``(seed, p, phase, block, trial)``; the bench is lockstep. A
block is therefore the same whatever ran before it, in whichever process:
``jobs > 1`` runs blocks in worker processes and writes their results in
plan order, so the files are the same as with one process.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from .operators import POPULATION, Participant
from .study_protocol import PHASES, BlockSpec, StudyProtocol
from .simulate import run_block
from .store import StudyDir, save_trace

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

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def study_meta(cfg: dict[str, Any], protocol: StudyProtocol, options: StudyOptions,
               source: str) -> dict[str, Any]:
    """What ``study.json`` records; a resumed study must match it (participants aside)."""
    return {"version": 1, "source": source, "seed": options.seed, "phases": list(options.phases),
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


def _clock(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _work(args: tuple) -> tuple[list, float, float]:
    """One block in a worker process (or in this one): records, bench time, wall time."""
    cfg, raw, spec, person, seed, trace_path = args
    protocol = StudyProtocol(raw)
    t0 = time.perf_counter()
    out = run_block(cfg, protocol, spec, person, seed, record_trace=trace_path is not None)
    if trace_path is not None and out.trace is not None and out.records:
        save_trace(Path(trace_path), out.trace, out.records, cfg_period(cfg))
    return out.records, out.result.sim_time_s, time.perf_counter() - t0


def cfg_period(cfg: dict[str, Any]) -> float:
    from dyrac.harness.parts import protocol_from
    return protocol_from(cfg).SYNC.cycle_time_s


def run_simulated_study(out: str | Path, cfg: dict[str, Any], protocol: StudyProtocol,
                        options: StudyOptions, progress: bool | TextIO = True,
                        telemetry: Callable[[int, BlockSpec], Any] | None = None) -> StudySummary:
    """Run (or resume) the study in ``out``; see the module docstring.

    :param progress: True for the stderr progress line, a stream for it elsewhere, False for none.
    :param telemetry: ``(participant, block) -> session`` with ``attach(loop)``, ``task``
        (a task view) and ``finish(result)`` (``telemetry.session.RunTelemetry``); one
        process only.
    """
    if options.jobs < 1:
        raise ValueError("jobs must be at least 1")
    if telemetry is not None and options.jobs != 1:
        raise ValueError("telemetry needs one process (jobs 1)")
    with StudyDir(out) as store:
        store.open(study_meta(cfg, protocol, options, "sim"))
        return _run_study(store, cfg, protocol, options, progress, telemetry)


def _run_study(store: StudyDir, cfg: dict[str, Any], protocol: StudyProtocol, options: StudyOptions,
               progress: bool | TextIO,
               telemetry: Callable[[int, BlockSpec], Any] | None) -> StudySummary:
    done = store.done_blocks()
    people = {p: Participant.draw(p, options.seed) for p in options.participants}
    store.write_participants([people[p].as_dict() for p in options.participants])
    todo: list[tuple[int, int, BlockSpec]] = []
    summary = StudySummary()
    for p in options.participants:
        g = protocol.group_of(p)
        for spec in protocol.blocks(p, options.phases, options.trials_per_block):
            if (p, spec.phase, spec.block) in done:
                summary.blocks_skipped += 1
            else:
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

    def record(p: int, g: int, spec: BlockSpec, records: list, sim: float, wall: float) -> None:
        store.append_trials(p, g, records)
        store.block_done(p, g, spec.phase, spec.block, spec.condition, len(records), sim, wall, "sim")
        summary.blocks_run += 1
        summary.trials += len(records)
        summary.sim_time_s += sim
        summary.per_block.append((f"P{p:02d} {spec.key}", sim, wall))
        if bar is not None:
            bar.update(f"P{p:02d} {spec.key}", sim, block_estimate(spec, protocol))

    try:
        if options.jobs == 1:
            for p, g, spec in todo:
                if telemetry is None:
                    records, sim, wall = _work(args_of(p, spec))
                else:
                    records, sim, wall = _run_with_telemetry(cfg, protocol, spec, people[p], options,
                                                             telemetry(p, spec), args_of(p, spec)[-1])
                record(p, g, spec, records, sim, wall)
        else:
            # in plan order, so the files come out as with one process; on any error or an
            # interruption the workers are terminated at once (finished blocks are on disk)
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(options.jobs) as pool:
                results = pool.imap(_work, [args_of(p, spec) for p, _, spec in todo], chunksize=1)
                for (p, g, spec), (records, sim, wall) in zip(todo, results):
                    record(p, g, spec, records, sim, wall)
    except KeyboardInterrupt:
        summary.interrupted = True
    summary.wall_time_s = time.perf_counter() - wall0
    return summary


def _run_with_telemetry(cfg: dict[str, Any], protocol: StudyProtocol, spec: BlockSpec, person: Participant,
                        options: StudyOptions, session: Any,
                        trace_path: str | None) -> tuple[list, float, float]:
    from .display import TaskViewListener

    t0 = time.perf_counter()
    result = None
    try:
        out = run_block(cfg, protocol, spec, person, options.seed,
                        listeners=[TaskViewListener(session.task, f"P{person.number:02d}")],
                        record_trace=True, observer=session.attach)
        result = out.result
    finally:
        session.finish(result)
    if trace_path is not None and out.trace is not None and out.records:
        save_trace(Path(trace_path), out.trace, out.records, cfg_period(cfg))
    return out.records, out.result.sim_time_s, time.perf_counter() - t0
