"""The safety envelope: the protocol's fixed figures that no setting can loosen.

The figures live in ``dyrac.envelope.toml`` beside the shipped DBC and are read
once. Every configuration, command-line option and DBC is judged against them
(:func:`dyrac.harness.parts.check_against_dbc`, ``dyrac conformance``): a value
may be stricter, never looser; a looser one is refused in one line naming the
envelope's figure. The loop supervises the motion with the ``[motion]``
figures (:class:`dyrac.loop.runner.LoopSettings`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path

ENVELOPE_PATH = Path(__file__).with_name("dyrac.envelope.toml")


@dataclass(frozen=True)
class Envelope:
    """The figures of ``dyrac.envelope.toml``, flat (``table_key``)."""

    timing_watchdog_timeout: float  #: s
    timing_stale_cycles: int  #: cycles
    timing_max_delta_counter: int
    actuator_soft_stiffness: float  #: N m/rad
    actuator_soft_damping: float  #: N m s/rad
    actuator_stiffness_max: float  #: N m/rad
    actuator_damping_max: float  #: N m s/rad
    actuator_joint_limit: float  #: rad
    actuator_slew_rate: float  #: rad/s
    handle_torque_limit: float  #: N m
    handle_safe_torque: float  #: N m
    motion_position_limit: float  #: rad
    motion_velocity_limit: float  #: rad/s
    motion_tracking_error: float  #: rad
    override_watchdog_timeout: float  #: s
    override_stale_cycles: int  #: cycles

    @property
    def name(self) -> str:
        return ENVELOPE_PATH.name

    def figure(self, dotted: str) -> str:
        """``[timing] watchdog_timeout = 0.01 in dyrac.envelope.toml``: how a refusal names a figure."""
        table, key = dotted.split(".")
        value = getattr(self, f"{table}_{key}")
        return f"the safety envelope's {dotted} = {value:g} ({self.name})"

    def items(self) -> list[tuple[str, float | int]]:
        """(``table.key``, value) in file order: the canonical text of the protocol identity."""
        return [(f.name.replace("_", ".", 1), getattr(self, f.name)) for f in fields(self)]


@lru_cache(maxsize=1)
def load_envelope() -> Envelope:
    """The shipped envelope (read once; it is part of the package, never of the configuration)."""
    with ENVELOPE_PATH.open("rb") as f:
        data = tomllib.load(f)
    flat = {f"{table}_{key}": value for table, keys in data.items() for key, value in keys.items()}
    names = {f.name for f in fields(Envelope)}
    if set(flat) != names:
        raise ValueError(f"{ENVELOPE_PATH.name}: keys differ from the envelope's "
                         f"(extra {sorted(set(flat) - names)}, missing {sorted(names - set(flat))})")
    return Envelope(**flat)
