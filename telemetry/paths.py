"""Where everything lives in a recording: one timeline, these entity paths.

Timeline ``bench_time`` (a duration): the cycle's bench time, cycle * period,
simulated in lockstep and real on the bench. A run's recording holds:

=========================  ===============  ===========================================
entity                     archetype        rows
=========================  ===============  ===========================================
trace/<column>             Scalars          one per cycle, every loop.trace column but t
events                     TextLog          mode, node state changes, halt, end of run
state/<node>               StateChange      at every change: actuator, handle (NodeState
                                            and faults), mode
timing/period_us           Scalars          one per cycle (real-time clock only)
timing/lateness_us         Scalars          one per cycle (real-time clock only)
timing/overruns            Scalars          cumulative, one per cycle (real-time clock only)
timing/clock               TextDocument     static: which clock, and on lockstep that there
                                            is no wall-clock timing to show
timing/speed               Scalars          lockstep: bench s per wall s, per health window
bus/rx_fps, bus/tx_fps     Scalars, batch   frames/s per message (one series each,
                                            named), one per health window (50 ms)
bus/errors                 Scalars, batch   cumulative crc, counter, lost, timeouts,
                                            error frames, unknown ids (named series),
                                            one per health window
e2e/<MESSAGE>              StateChange      each received message's E2E status per health
                                            window (the worst of its frames), on change
guide                      TextDocument     static: what each view of the layout shows
task/screen                Boxes2D          static: the participant's screen
task/cursor                Points2D         the tool position, at the screen rate
task/target/ring           LineStrips2D     precision target (cleared when none)
task/target/box            Boxes2D          dynamic target (cleared when none)
task/instruction           TextDocument     the instruction line (also a label on
task/result                TextDocument     the screen), the result line
=========================  ===============  ===========================================

The passive monitor (:mod:`dyrac.telemetry.monitor`) writes ``bus/<MESSAGE>/<Signal>``
(one row per valid frame: Scalars for quantities; StateChange labels for
enumerated signals, a status frame's faults and an identity frame, as
``bus/<MESSAGE>/identity``), ``e2e/<MESSAGE>`` (the E2E status of every frame,
as a label, on change) and the same ``bus/rx_fps`` and ``bus/errors`` health series, on
``bench_time`` (from the SYNC frames' cycle counter) and ``capture_time``
(the frames' own timestamps, from the first frame on).
"""

from __future__ import annotations

TIMELINE = "bench_time"
CAPTURE_TIMELINE = "capture_time"

TRACE = "trace"
EVENTS = "events"
STATE = "state"
TIMING = "timing"
BUS = "bus"
TASK = "task"

TIMING_PERIOD = "timing/period_us"
TIMING_LATENESS = "timing/lateness_us"
TIMING_OVERRUNS = "timing/overruns"
TIMING_CLOCK = "timing/clock"
TIMING_SPEED = "timing/speed"
E2E = "e2e"
GUIDE = "guide"
BUS_RX_FPS = "bus/rx_fps"
BUS_TX_FPS = "bus/tx_fps"
BUS_ERRORS = "bus/errors"
#: the named series of :data:`BUS_ERRORS`, in order
ERROR_SERIES = ("crc_errors", "counter_errors", "lost_frames", "timeouts", "error_frames",
                "unknown_ids")

TASK_SCREEN = "task/screen"
TASK_CURSOR = "task/cursor"
TASK_RING = "task/target/ring"
TASK_BOX = "task/target/box"
TASK_INSTRUCTION = "task/instruction"
TASK_RESULT = "task/result"


def trace_path(column: str) -> str:
    return f"{TRACE}/{column}"


def state_path(node: str) -> str:
    return f"{STATE}/{node}"


def signal_path(message: str, signal: str) -> str:
    return f"{BUS}/{message}/{signal}"


def e2e_path(message: str) -> str:
    return f"{E2E}/{message}"
