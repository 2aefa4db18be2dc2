"""One block with a synthetic participant on the in-process lockstep bench.

Each block runs on a fresh :class:`dyrac.harness.rig.SimRig` (the handle and the
actuator start at rest at the zero position, where the paper's participants
brought the handle before every block) with the block's impedance mode, the
participant's arm on the handle and the block's :class:`~dyrac.experiment.domain.task.BlockTask`
as one of the loop's listeners. Lockstep time makes a block a pure function
of (configuration, protocol, participant, seed, block): the same inputs give
the same trials, in any process, in any order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dyrac.dbc import Protocol
from dyrac.harness.parts import protocol_from
from dyrac.harness.rig import SimRig
from dyrac.loop.listener import LoopListener
from dyrac.loop.runner import RunResult
from dyrac.loop.trace import Trace

from dyrac.experiment.domain.study_protocol import PHASES, BlockSpec, StudyProtocol
from dyrac.experiment.domain.task import BlockTask, Listener, TrialRecord
from dyrac.experiment.participants.learning import Learner
from dyrac.experiment.participants.synthetic import Participant, SyntheticOperator, trial_rng


@dataclass
class BlockOutcome:
    records: list[TrialRecord]  #: the trials that ended (before the halt, for a halted block)
    result: RunResult
    trace: Trace | None
    period: float  #: s, the loop's cycle period (the DBC's SYNC cycle time)

    @property
    def halted(self) -> str | None:
        """Why the loop halted the block's run (its stop reason), or None: the script ended."""
        return self.result.stop_reason


class BlockFailed(RuntimeError):
    """A block's script failed (a bug) or did not end in the block's time."""


def run_block(cfg: dict[str, Any], protocol: StudyProtocol, spec: BlockSpec, person: Participant,
              seed: int, listeners: list[Listener] | None = None,
              record_trace: bool = True, telemetry: LoopListener | None = None,
              dbc: Protocol | None = None, learner: Learner | None = None) -> BlockOutcome:
    """Run ``spec`` with ``person`` in lockstep; the block's trial records and its trace.

    A run the loop halted (motion beyond the safety envelope, a fault) comes back with
    :attr:`BlockOutcome.halted`, its records those of the trials that ended before it.

    :param listeners: also told every task event (a task view, a console).
    :param telemetry: a listener of the loop beside the task (the Rerun consumer).
    :param dbc: the compiled DBC (compiled from ``cfg`` when not given).
    :param learner: the participant's learner (:mod:`dyrac.experiment.participants.learning`), carried
        from block to block: it plans every trial and learns from every result. Without
        one the participant does not learn.
    """
    phase_index = PHASES.index(spec.phase)
    dbc = dbc if dbc is not None else protocol_from(cfg)
    period = dbc.period
    op = SyntheticOperator(person, spec.task, cfg["handle"]["inertia"], period,
                           lambda trial: trial_rng(seed, person.number, phase_index, spec.block, trial),
                           learner)
    with SimRig(cfg, op.operator, protocol=dbc) as rig:
        task = BlockTask(spec, protocol, rig.master.set_environment,
                         listeners=[op.on_event, *(listeners or [])], observers=[op.observe])
        trace = Trace() if record_trace else None
        duration = task.max_duration()
        extra = [task] + ([telemetry] if telemetry is not None else [])
        result = rig.run(cfg, duration, mode=spec.mode, trace=trace, listeners=extra,
                           stop=task.done)
    if task.error is not None:
        raise BlockFailed(f"{spec.key}: {type(task.error).__name__}: {task.error}") from task.error
    if result.stop_reason is None and not task.done():
        raise BlockFailed(f"{spec.key}: the block did not finish in {duration:g} s")
    return BlockOutcome(task.records, result, trace, period)
