"""Motion supervision: the one rule every engine judges a cycle's measurements by.

The safety envelope's ``[motion]`` figures (``dbc/dyrac.envelope.toml``, read
into :class:`~dyrac.loop.runner.LoopSettings` by
:func:`dyrac.harness.parts.loop_settings`) bound what the loop may see while
both nodes are enabled: the handle and tool positions within
+-``position_limit``, their velocities within +-``velocity_limit``, the
handle minus the tool position within +-``tracking_error``. A cycle whose
measurements (as the frames carry them: quantised to their DBC signals)
leave any of them halts the run in that cycle.

:func:`motion_within` is written once and run by all three engines: the
loop on the bus (:class:`~dyrac.loop.runner.TeleopLoop`) on floats, the
numpy batch (:class:`~dyrac.harness.batch.BatchBench`) on one array per
measurement, the compiled batch (:mod:`dyrac.experiment.simulation.kernel`)
compiled from this very function. :func:`motion_reason` is the halt reason
all three report.
"""

from __future__ import annotations

from typing import Any


def motion_within(hp: Any, hv: Any, tp: Any, tv: Any, position_limit: float, velocity_limit: float,
                  tracking_error: float) -> Any:
    """Whether the measurements are inside the envelope's motion figures (a NaN is not).

    :param hp: handle position, rad.
    :param hv: handle velocity, rad/s.
    :param tp: tool position, rad.
    :param tv: tool velocity, rad/s.
    :returns: a bool for floats, one bool per lane for arrays (elementwise ``&``, no
        short cut: the same operations whatever the values).
    """
    return ((abs(hp) <= position_limit) & (abs(tp) <= position_limit) & (abs(hv) <= velocity_limit)
            & (abs(tv) <= velocity_limit) & (abs(hp - tp) <= tracking_error))


def motion_reason(hp: float, hv: float, tp: float, tv: float, position_limit: float,
                  velocity_limit: float, tracking_error: float) -> str:
    """The halt reason: the first measurement (in this order) beyond its figure, its value and
    the figure's name in the envelope."""
    for what, value, limit, unit, figure in (
            ("handle position", hp, position_limit, "rad", "position_limit"),
            ("tool position", tp, position_limit, "rad", "position_limit"),
            ("handle velocity", hv, velocity_limit, "rad/s", "velocity_limit"),
            ("tool velocity", tv, velocity_limit, "rad/s", "velocity_limit"),
            ("tracking error", hp - tp, tracking_error, "rad", "tracking_error")):
        if not abs(value) <= limit:
            return (f"motion beyond the safety envelope: {what} {value:+.4f} {unit}, "
                    f"limit {limit:g} {unit} (motion.{figure})")
    return "motion beyond the safety envelope"
