"""The paper's experiment on the bench: tasks, measures, protocol, synthetic participants, analysis.

The study compares precision and dynamic tasks under high (H), low (L) and
self-adapting (A) tool impedance. This package makes it runnable end to end,
in five sub-packages, each importing only the ones listed before it
(``tests/test_structure.py`` holds them to that):

* :mod:`dyrac.experiment.domain`: the study itself, with no participant in it:
  the protocol (:mod:`~dyrac.experiment.domain.study_protocol` and
  ``study_protocol.toml``: conditions, phases, the Latin-square and group
  orders, target positions, task timing), the measures
  (:mod:`~dyrac.experiment.domain.measures`: travel time, ITAE, maximum output
  velocity and gain, one update per loop cycle), one block inside the 1 kHz
  loop (:mod:`~dyrac.experiment.domain.task`: the participant's screen as
  events, the wall, the trial records), the paper's results as data
  (:mod:`~dyrac.experiment.domain.paper`) and the results store
  (:mod:`~dyrac.experiment.domain.store`: ``trials.csv``, traces, state);
* :mod:`dyrac.experiment.participants`: the synthetic participants
  (:mod:`~dyrac.experiment.participants.synthetic`: arm impedance, intent,
  reaction and visual delays, closed-loop reaching, strikes; their fitted
  values in ``participant_fit.toml``) and how they learn
  (:mod:`~dyrac.experiment.participants.learning`);
* :mod:`dyrac.experiment.simulation`: blocks with synthetic participants in
  lockstep simulation, on the bus path
  (:mod:`~dyrac.experiment.simulation.lockstep`) and on the batch engines
  (:mod:`~dyrac.experiment.simulation.batch`; the compiled one is
  :mod:`~dyrac.experiment.simulation.kernel`, driven by
  :mod:`~dyrac.experiment.simulation.compiled`);
* :mod:`dyrac.experiment.analysis`: the paper's statistics, tables and plots
  of a study's store (:mod:`~dyrac.experiment.analysis.report`);
* :mod:`dyrac.experiment.runs`: what a command runs: whole studies, resumable
  and in parallel (:mod:`~dyrac.experiment.runs.study`), the same blocks on
  the bench with a person (:mod:`~dyrac.experiment.runs.lab_session`, its
  screen in :mod:`~dyrac.experiment.runs.display`), law sweeps
  (:mod:`~dyrac.experiment.runs.sweep`, where their work runs:
  :mod:`~dyrac.experiment.runs.cluster`) and the participants' fit
  (:mod:`~dyrac.experiment.runs.fit`).

Command line: ``dyrac experiment``, ``dyrac analyze``, ``dyrac sweep`` and ``dyrac fit``.
"""
