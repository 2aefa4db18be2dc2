"""The paper's experiment on the bench: tasks, measures, protocol, synthetic participants, analysis.

The study compares precision and dynamic tasks under high (H), low (L) and
self-adapting (A) tool impedance. This package makes it runnable end to end:

* :mod:`dyrac.experiment.measures`: travel time, ITAE, maximum output velocity and
  gain, computed on the fly (one update per loop cycle);
* :mod:`dyrac.experiment.study_protocol` (and ``study_protocol.toml``): conditions, phases,
  the Latin-square and group orders, target positions, task timing;
* :mod:`dyrac.experiment.task`: one block inside the 1 kHz loop (a loop
  listener): the participant's screen as events, the wall, the
  measures, the trial records;
* :mod:`dyrac.experiment.operators`: synthetic participants (arm impedance,
  intent, reaction and visual delays, closed-loop reaching, strikes);
* :mod:`dyrac.experiment.simulate` and :mod:`dyrac.experiment.study`: blocks and whole
  studies in lockstep simulation, resumable and in parallel;
* :mod:`dyrac.experiment.lab_session`: the same blocks on the bench, with a person;
* :mod:`dyrac.experiment.store`: the study directory (``trials.csv``, traces, state);
* :mod:`dyrac.experiment.analysis`: the paper's statistics, tables and plots;
* :mod:`dyrac.experiment.display`: the screen in the Rerun task view or a console.

Command line: ``dyrac experiment`` and ``dyrac analyze``.
"""
