"""The bench's one configuration: shipped defaults, a user file over them, checked at load.

``load_config(path)`` reads ``harness/defaults.toml``, lays the user's TOML
file over it (tables merge key by key) and checks every value: unknown
tables or keys, wrong types, non-finite numbers and values out of range are
rejected with :class:`ConfigError`, whose message is one line naming the key
(``impedance.k_min: must be > 0, got -1``).
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any

from dyrac.hal.files import InputError, read_input
from dyrac.loop.controller import FILTERS
from dyrac.loop.impedance import ADAPTIVE_LAWS, MODES
from dyrac.sim_ecu.operators import PROFILES

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


class ConfigError(ValueError):
    """An invalid configuration (one-line message)."""


# (low, high, low inclusive, high inclusive); keys not listed only need to be finite
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    # at least 2: a step of 2 (one lost frame) MUST be taken (NODE-E2E-4); at most the envelope's
    "bus.max_delta_counter": (2, 127, True, True),
    "bus.bitrate": (0, 1_000_000, True, True),
    "bus.data_bitrate": (0, 20_000_000, True, True),
    "bus.sample_point": (50, 95, True, True),
    "bus.data_sample_point": (50, 95, True, True),
    "loop.read_timeout_realtime": (0, 0.01, True, True),
    "loop.read_timeout_lockstep": (0, 600, False, True),
    "loop.stale_cycles": (1, 10000, True, True),
    "loop.startup_timeout": (0, 600, False, True),
    "loop.spin": (0, 0.001, True, True),
    "realtime.priority": (0, 99, True, True),
    "realtime.ring_slots": (16, 1 << 22, True, True),
    "controller.cm_kp": (0, 1000, True, True),
    "controller.cm_ki": (0, 10000, True, True),
    "controller.c1": (0, 10, True, True),
    "controller.c2": (0, 10, True, True),
    "controller.velocity_cutoff_hz": (0, 500, False, True),
    "impedance.k_high": (0, 10000, False, True),
    "impedance.k_low": (0, 10000, False, True),
    "impedance.k_max": (0, 10000, False, True),
    "impedance.k_min": (0, 10000, False, True),
    "impedance.b_high": (0, 100, True, True),
    "impedance.b_low": (0, 100, True, True),
    "impedance.b_max": (0, 100, True, True),
    "impedance.d_max": (0, 100, True, True),
    "impedance.d_min": (0, 100, True, True),
    "impedance.a": (0, 1000, False, True),
    "impedance.inertia": (0, 100, False, True),
    "impedance.v_min": (0, 1000, True, True),
    "impedance.v_max": (0, 1000, False, True),
    "impedance.hold_decay": (0, 100, False, True),
    "limits.joint_min": (-3.2, 3.2, True, True),
    "limits.joint_max": (-3.2, 3.2, True, True),
    "limits.joint_slew_rate": (0, 1000, False, True),
    "limits.handle_torque": (0, 1000, False, True),
    "limits.halt_stiffness": (0, 10000, True, True),
    "limits.halt_damping": (0, 100, True, True),
    "actuator.inertia": (0, 100, False, True),
    "actuator.joint_cutoff_hz": (0, 500, False, True),
    "actuator.stiffness_cutoff_hz": (0, 500, False, True),
    "actuator.stiffness_min": (0, 10000, False, True),
    "actuator.stiffness_max": (0, 10000, False, True),
    "actuator.damping_max": (0, 100, False, True),
    "actuator.wall_stiffness": (0, 1e7, True, True),
    "actuator.wall_damping": (0, 1e5, True, True),
    "actuator.contact_substeps": (1, 1000, True, True),
    "actuator.watchdog_timeout": (0.002, 10, True, True),
    "actuator.safe_stiffness": (0, 10000, False, True),
    "actuator.safe_damping": (0, 100, True, True),
    "handle.inertia": (0, 100, False, True),
    "handle.torque_limit": (0, 1000, False, True),
    "handle.watchdog_timeout": (0.002, 10, True, True),
}
_CHOICES: dict[str, tuple[str, ...]] = {  # each list is kept where its meaning is implemented
    "controller.velocity_filter": FILTERS,
    "impedance.mode": MODES,
    "impedance.law": ADAPTIVE_LAWS,
    "operator.profile": tuple(PROFILES),
}
# pairs (a, b) with a < b required
_ORDERED = (("impedance.k_min", "impedance.k_max"), ("impedance.d_min", "impedance.d_max"),
            ("impedance.v_min", "impedance.v_max"), ("limits.joint_min", "limits.joint_max"),
            ("actuator.stiffness_min", "actuator.stiffness_max"))


#: tables whose keys are free (passed through to another library)
_OPEN_TABLES = ("bus.options",)


def _merge(base: dict[str, Any], over: dict[str, Any], where: str) -> None:
    for key, value in over.items():
        name = f"{where}{key}"
        if name in _OPEN_TABLES:
            if not isinstance(value, dict):
                raise ConfigError(f"{name}: must be a table")
            base[key] = dict(value)
            continue
        if key not in base:
            raise ConfigError(f"{name}: unknown {'table' if isinstance(value, dict) else 'key'}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{name}: must be a table")
            _merge(base[key], value, name + ".")
        else:
            base[key] = _check(name, base[key], value)


def _check(name: str, default: Any, value: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name}: must be a string, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(value, bool) and isinstance(value, int):
        return value
    if isinstance(default, float) and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    kind = "an integer" if isinstance(default, int) else "a number"
    raise ConfigError(f"{name}: must be {kind}, got {value!r}")


def _validate(cfg: dict[str, Any], where: str = "") -> None:
    for key, value in cfg.items():
        name = f"{where}{key}"
        if name in _OPEN_TABLES:
            continue
        if isinstance(value, dict):
            _validate(value, name + ".")
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{name}: must be finite, got {value!r}")
            rng = _RANGES.get(name)
            if rng is not None:
                lo, hi, lo_in, hi_in = rng
                if (value < lo or (value == lo and not lo_in)) or (value > hi or (value == hi and not hi_in)):
                    lo_s = f"{'>=' if lo_in else '>'} {lo:g}"
                    hi_s = f"{'<=' if hi_in else '<'} {hi:g}"
                    raise ConfigError(f"{name}: must be {lo_s} and {hi_s}, got {value:g}")
        choices = _CHOICES.get(name)
        if choices is not None and value not in choices:
            raise ConfigError(f"{name}: must be one of {', '.join(choices)}, got {value!r}")


def get(cfg: dict[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


def read_toml(path: str | Path, kind: str = "configuration") -> dict[str, Any]:
    """A TOML file as a dict, or :class:`ConfigError` naming the file and what is wrong."""
    p = Path(path)
    try:
        data = read_input(p, kind)  # a regular file of bounded size: no FIFO, no /dev/zero
    except InputError as exc:
        raise ConfigError(str(exc)) from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    except ValueError as exc:  # a number past the interpreter's limits (an integer of 5000 digits)
        raise ConfigError(f"{p}: not a usable TOML file: {str(exc).split(';')[0]}") from None
    except RecursionError:
        raise ConfigError(f"{p}: nested too deeply") from None


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Defaults, then the TOML file ``path``, then ``overrides`` (dotted keys), checked."""
    cfg = read_toml(DEFAULTS_PATH)
    if path is not None:
        _merge(cfg, read_toml(path), "")
    for dotted, value in (overrides or {}).items():
        *tables, key = dotted.split(".")
        node = cfg
        for t in tables:
            node = node[t]
        node[key] = _check(dotted, node[key], value)
    check_config(cfg)
    return copy.deepcopy(cfg)


def check_config(cfg: dict[str, Any]) -> None:
    """Check a whole configuration (types aside) as :func:`load_config` does: ranges, choices, order."""
    _validate(cfg)
    for a, b in _ORDERED:
        if not get(cfg, a) < get(cfg, b):
            raise ConfigError(f"{a}: must be less than {b} ({get(cfg, a):g} >= {get(cfg, b):g})")
