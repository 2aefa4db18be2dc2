"""The study on the bench: a person on the real handle, one session per participant.

``dyrac experiment --bench --interface socketcan --channel can0 --participant 7``
runs participant 7's plan on the bus: the handle device and the Dyrac ECU
(or ``dyrac sim-ecu`` nodes) answer there, the loop runs in real time.
Before every block the console names the block and asks the participant to
bring the handle to zero and press Enter when ready (the paper's key press
before the first trial of a block; ``s`` skips the block, ``q`` ends the
session). The block then runs exactly as in simulation
(:class:`dyrac.experiment.domain.task.BlockTask` as a listener of the loop): it waits for
the handle at zero, runs the trials, computes each measure on the fly and
shows the result after each trial (the Rerun task view with ``--viewer`` or
``--connect``, and the console).

Writing. Trial rows are queued by the loop's thread and appended to
``trials.csv`` by a writer thread (file I/O never runs inside the 1 kHz
cycle); a block's row in ``blocks.csv`` follows when the block finished.
Ctrl-C halts the loop at once (devices disabled, soft tool), keeps the
trials done, and ends the session; run the same command again to go on
from the next trial of that block (for the precision task, from the first
trial of the unfinished pair: a counted trial is measured from the target
before it; the trial already written is not written again).
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, TextIO

from dyrac.hal.interrupts import Stop, stop_on_signals
from dyrac.harness.rig import BusRig
from dyrac.loop.runner import RunResult
from dyrac.loop.trace import CycleRow, Trace

from dyrac.experiment.domain.store import StudyDir, save_trace
from dyrac.experiment.domain.study_protocol import BlockSpec, StudyProtocol
from dyrac.experiment.domain.task import INSTRUCTIONS, BlockTask, TaskEvent, TrialRecord
from .study import StudyOptions, study_meta


@dataclass
class SessionSummary:
    blocks_run: int = 0
    blocks_skipped: int = 0
    trials: int = 0
    interrupted: bool = False
    signal: int | None = None  #: the signal that interrupted the session (SIGINT, SIGTERM)
    quit: bool = False
    #: the block whose run the loop halted, and why (``("P01 reference_b1_PR", reason)``); the
    #: session ended there and the block resumes in the next one
    halted: tuple[str, str] | None = None


class _TrialWriter:
    """Appends trial rows from a queue, off the loop's thread."""

    def __init__(self, store: StudyDir, participant: int, group: int, skip_upto: int = 0) -> None:
        self.store, self.participant, self.group = store, participant, group
        self.skip_upto = skip_upto  # trials already in trials.csv (a resumed block)
        self.q: queue.Queue[TrialRecord | None] = queue.Queue()
        self.written = 0
        self.error: BaseException | None = None
        self._th = threading.Thread(target=self._run, name="dyrac-trials", daemon=True)
        self._th.start()

    def __call__(self, ev: TaskEvent) -> None:
        if ev.kind == "result" and ev.record is not None and ev.record.trial > self.skip_upto:
            self.q.put(ev.record)

    def _run(self) -> None:
        while True:
            rec = self.q.get()
            if rec is None:
                return
            try:
                self.store.append_trials(self.participant, self.group, [rec])
                self.written += 1
            except BaseException as exc:  # reported by close()
                self.error = exc

    def close(self) -> None:
        self.q.put(None)
        self._th.join()
        if self.error is not None:
            raise RuntimeError(f"writing trials.csv failed: {self.error}") from self.error


def _run_block(rig: BusRig, cfg: dict[str, Any], task: BlockTask, mode: str, trace: Trace, stop: Stop,
               session: Any, participant: int) -> RunResult | None:
    """One block on the link; Ctrl-C / SIGTERM set ``stop`` (the loop halts into its safe state)."""
    if session is not None:
        from .display import TaskViewListener
        task.listeners.append(TaskViewListener(session.task, f"P{participant:02d}"))

    task.set_wall = rig.master.set_environment
    extra = [task] + ([session.listener] if session is not None else [])

    result = None
    try:
        # the block's own handlers: a signal sets the flag and the loop halts into its safe state
        with stop_on_signals() as flag:
            result = rig.run(cfg, task.max_duration(), mode=mode, trace=trace,
                             stop=lambda: task.done() or flag.is_set() or stop.is_set(), listeners=extra)
        if flag.is_set():
            stop.set(flag.signum)  # the session reports which signal
    finally:
        if session is not None:
            session.finish(result)
    return result


def block_prompt(spec: BlockSpec, first_trial: int) -> str:
    resume = f", from trial {first_trial}" if first_trial > 1 else ""
    n = f"{spec.trials} trials" if spec.task != "free" else f"{spec.duration:g} s"
    return (f"{spec.phase} block {spec.block}: {spec.condition} ({n}{resume}). "
            f"{INSTRUCTIONS[spec.task]}\nBring the handle to zero and press Enter when ready "
            f"(s: skip the block, q: quit): ")


def run_lab_session(out: str | Path, cfg: dict[str, Any], protocol: StudyProtocol, participant: int,
                      options: StudyOptions, prompt: Callable[[str], str] = input,
                      listeners: list[Callable[[TaskEvent], None]] | None = None,
                      observers: list[Callable[[CycleRow], None]] | None = None,
                      telemetry: Callable[[int, BlockSpec], Any] | None = None,
                      realtime: bool = True, console: TextIO | None = None) -> SessionSummary:
    """Run (or resume) ``participant``'s plan on the configured bus with a person.

    :param prompt: asks before each block (``input``; tests pass a fake).
    :param listeners: more task-event listeners (a console, a task view).
    :param observers: called with every cycle's row (tests put a synthetic
        operator's eyes here).
    :param telemetry: ``(participant, block) -> session`` as in
        :func:`dyrac.experiment.runs.study.run_simulated_study`.
    :param realtime: False runs the loop in lockstep (against simulated nodes).
    """
    out_stream = console or sys.stdout
    store = StudyDir(out)
    meta = study_meta(cfg, protocol, options, "bench")
    meta["participants"] = [participant]
    with store:
        store.open(meta, keep_partial=True)
        done = store.done_blocks()
        group = protocol.group_of(participant)
        summary = SessionSummary()
        # one connection for the whole session: the frames' rolling counters run on from
        # block to block (see dyrac.harness.rig.BusRig)
        with BusRig(cfg, realtime) as rig:
            _session(rig, store, cfg, protocol, participant, group, options, prompt, listeners,
                     observers, telemetry, done, summary, out_stream)
    return summary


def _session(rig: BusRig, store: StudyDir, cfg: dict[str, Any], protocol: StudyProtocol,
             participant: int, group: int, options: StudyOptions, prompt: Callable[[str], str],
             listeners: list[Callable[[TaskEvent], None]] | None,
             observers: list[Callable[[CycleRow], None]] | None,
             telemetry: Callable[[int, BlockSpec], Any] | None, done: set,
             summary: SessionSummary, out_stream: TextIO) -> None:
    stop = Stop()
    for spec in protocol.blocks(participant, options.phases, options.trials_per_block):
        if (participant, spec.phase, spec.block) in done:
            summary.blocks_skipped += 1
            continue
        written = store.trials_of(participant, spec.phase, spec.block)
        last = max(written, default=0)
        first = last + 1
        if spec.task == "precision" and first % 2 == 0:
            first -= 1  # a counted trial is measured from its pair's first target: redo that one
        if spec.task != "free" and last >= spec.trials:
            store.block_done(participant, group, spec.phase, spec.block, spec.condition,
                             len(written), 0.0, 0.0, "bench")
            continue
        answer = prompt(block_prompt(spec, first)).strip().lower()
        if answer.startswith("q"):
            summary.quit = True
            break
        if answer.startswith("s"):
            print(f"  skipped {spec.key}", file=out_stream, flush=True)
            continue
        writer = _TrialWriter(store, participant, group, skip_upto=last)
        task = BlockTask(spec, protocol, lambda pos, on: None,
                         listeners=[writer, *(listeners or [])], observers=list(observers or []),
                         first_trial=first)
        session = telemetry(participant, spec) if telemetry is not None else None
        t0 = time.perf_counter()
        trace = Trace()
        try:
            result = _run_block(rig, cfg, task, spec.mode, trace, stop, session, participant)
        finally:
            writer.close()
        summary.trials += writer.written
        if options.traces and task.records and result is not None:
            name = f"{spec.key}_from{first}" if first > 1 else spec.key
            save_trace(store.trace_path(participant, name), trace, task.records, rig.master.period)
        if task.error is not None:
            raise RuntimeError(f"{spec.key}: the task failed: {task.error}") from task.error
        if stop.is_set():
            summary.interrupted = True
            summary.signal = stop.signum
            print(f"  interrupted in {spec.key}: {writer.written} trials kept; run again to go on",
                  file=out_stream, flush=True)
            break
        if result is not None and result.stop_reason:
            # the loop halted into its safe state (motion beyond the envelope, a node's fault, ...):
            # the session ends there, as after Ctrl-C, with the reason; the block resumes next time
            summary.halted = (f"P{participant:02d} {spec.key}", result.stop_reason)
            print(f"  {spec.key} halted: {result.stop_reason}; {writer.written} trials kept; "
                  "run again to go on", file=out_stream, flush=True)
            break
        if task.done():
            store.block_done(participant, group, spec.phase, spec.block, spec.condition,
                             len(set(written) | {r.trial for r in task.records}),
                             result.sim_time_s if result else 0.0,
                             time.perf_counter() - t0, "bench")
            summary.blocks_run += 1
