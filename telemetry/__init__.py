"""Rerun telemetry of the bench: live viewer, recordings, the passive bus monitor.

How the pieces fit (the loop never calls Rerun)::

    TeleopLoop --on_cycle(row), on_node_state(...)--> LoopTelemetry (a loop listener)
                                                          | rows and state changes in lists,
                                                          | taken every `interval` s wall
                                                          v
                                   its own thread  --send_columns-->  Rerun (.rrd file, live viewer)
                                   + endpoint counters, clock wake times, TaskView events

* :mod:`dyrac.telemetry.session`: what ``dyrac sim`` and ``dyrac run`` use: the
  options, then a recording and its consumer for one run;
* :mod:`dyrac.telemetry.recording`: opening a recording with its sinks (``--rrd``,
  ``--viewer``, ``--connect``);
* :mod:`dyrac.telemetry.blueprint`: the default layouts;
* :mod:`dyrac.telemetry.consumer`: :class:`LoopTelemetry`, the consumer of a running loop;
* :mod:`dyrac.telemetry.taskview`: :class:`TaskView`, the participant's screen
  (cursor, target ring or box, instruction and result lines) that a task
  runner drives;
* :mod:`dyrac.telemetry.monitor`: :class:`BusMonitor`, the passive decoder of a
  live bus or a frame log;
* :mod:`dyrac.telemetry.paths`: the entity paths and the timeline, in one place;
* :mod:`dyrac.telemetry.readback`: reading a recording back with the Rerun SDK.

Rerun is imported by these modules only, and only when telemetry is asked
for (importing this package or :mod:`dyrac.telemetry.options` does not import
it); nothing in ``hal``, ``dbc``, ``sim_ecu`` or ``loop`` depends on it.
"""

from __future__ import annotations


class TelemetryError(RuntimeError):
    """Telemetry cannot start as asked (one-line message)."""


__all__ = ["TelemetryError"]
