"""One run's telemetry, as ``dyrac sim`` and ``dyrac run`` use it.

::

    tele = RunTelemetry.start(args, realtime=False)   # None without --rrd/--viewer/--connect
    bench.run(cfg, duration, listeners=[tele.listener])
    tele.finish(result)                               # last batch, end-of-run events, close

For ``dyrac sim``, :meth:`RunTelemetry.show_sim_task` puts on the task view
what the simulated operator does, until the task runner drives it: the
dynamic task's box at the wall (``--wall``), or the precision task's ring at
the target of the ``step`` and ``reach`` operators, with the instruction
line; the result line at the end of the run.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from dyrac.loop.runner import RunResult

from . import TelemetryError
from .blueprint import run_blueprint
from .consumer import DEFAULT_INTERVAL, LoopTelemetry
from .sinks import Sinks, sinks_from
from .recording import close_recording, open_recording
from .taskview import TaskView

#: the paper's instruction lines (its figure of the user interface)
PRECISION_INSTRUCTION = "Follow the target!"
DYNAMIC_INSTRUCTION = "Hit the target!"


class RunTelemetry:
    """A recording and the consumer that feeds it, for one run of the loop.

    :param sinks: where the recording goes.
    :param interval: wall seconds between batches, or None for one batch at the end.
    :param realtime: the loop runs on the real-time clock (the layout opens on loop timing).
    """

    def __init__(self, sinks: Sinks, interval: float | None, realtime: bool = False,
                 name: str | None = None) -> None:
        self.sinks = sinks
        self.rec = open_recording(sinks, run_blueprint(realtime=realtime), name=name)
        self.consumer = LoopTelemetry(self.rec, interval=interval)
        self.task: TaskView = self.consumer.task
        self._sim: dict[str, Any] | None = None
        self._closed = False

    @classmethod
    def start(cls, args: argparse.Namespace, realtime: bool,
              name: str | None = None) -> "RunTelemetry | None":
        """From the command line's options; None when no telemetry was asked for."""
        sinks = sinks_from(args)
        if not sinks.any:
            return None
        interval = getattr(args, "telemetry_interval", None)
        if interval is not None and not (interval > 0 and interval < float("inf")):
            raise TelemetryError(f"--telemetry-interval must be a positive number of seconds, "
                                 f"got {interval:g}")
        if interval is None:
            # lockstep into a file only: nothing to watch while it runs, send at the end
            interval = DEFAULT_INTERVAL if (realtime or sinks.live) else None
        return cls(sinks, interval, realtime, name)

    @property
    def listener(self) -> LoopTelemetry:
        """Give this to the loop (``Rig.run(..., listeners=[tele.listener])``)."""
        return self.consumer

    # -- dyrac sim's screen ---------------------------------------------------------------
    def show_sim_task(self, cfg: dict[str, Any]) -> None:
        """Target and instruction for the simulated operator of ``cfg``."""
        env, op = cfg["environment"], cfg["operator"]
        profile = op["profile"]
        p = op.get(profile, {})
        task = self.task
        if env["wall_enabled"]:
            task.box(0.0, env["wall_position"])
            task.instruction(0.0, DYNAMIC_INSTRUCTION)
            self._sim = {"kind": "dynamic", "wall": env["wall_position"]}
            self.consumer.on_batch.append(self._sim_batch)
        elif profile in ("step", "reach"):
            x0 = p.get("start_position", 0.0)
            target = x0 + p.get("amplitude", 0.3) if profile == "step" else p.get("target", 0.3)
            start = p.get("start", 0.5)
            task.ring(0.0, x0)
            task.ring(start, target)
            task.instruction(0.0, PRECISION_INSTRUCTION)
            self._sim = {"kind": "precision", "target": target, "start": start}
            self.consumer.on_batch.append(self._sim_batch)

    def _sim_batch(self, cols: Any) -> None:
        """Per batch: the last tool position; before the first hit, the peak tool velocity."""
        sim = self._sim
        assert sim is not None  # set before this hook is added
        sim["rows"] = sim.get("rows", 0) + len(cols.t)
        sim["tool_pos"] = float(cols.tool_pos[-1])
        if sim["kind"] == "dynamic" and not sim.get("hit"):
            hit = np.nonzero(cols.tool_pos >= sim["wall"])[0]
            before = cols.tool_vel[: hit[0] + 1] if len(hit) else cols.tool_vel
            if len(before):
                sim["vmax"] = max(sim.get("vmax", -np.inf), float(np.max(before)))
            sim["hit"] = bool(len(hit))

    def _sim_result(self, result: RunResult) -> None:
        sim = self._sim
        if sim is None or not sim.get("rows"):
            return
        t_end = result.cycles * self.consumer.period
        if sim["kind"] == "dynamic":
            vmax = sim.get("vmax", 0.0)
            text = (f"{'hit' if sim.get('hit') else 'no hit'}: peak tool velocity {vmax:.2f} rad/s "
                    f"(goal > 10 rad/s)")
        else:
            err = sim["tool_pos"] - sim["target"]
            text = f"tool {sim['tool_pos']:+.3f} rad, target {sim['target']:+.3f} rad, " \
                   f"error {err:+.3f} rad"
        self.task.result(t_end, text)

    # -- the end ----------------------------------------------------------------------------
    def finish(self, result: RunResult | None) -> None:
        """Send what is left, log how the run ended and close the sinks."""
        if self._closed:
            return
        try:
            if result is not None and self.consumer.loop is not None:
                self.consumer.pump()  # the last rows, so that the result line sees them
                self._sim_result(result)
            self.consumer.finish(result)
        finally:
            self._closed = True
            close_recording(self.rec, self.sinks.rrd)

    def close(self) -> None:
        """Close without a result (the run failed before it returned)."""
        self.finish(None)
