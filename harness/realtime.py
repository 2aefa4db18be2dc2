"""Real-time settings of the loop's process for the active phase of a run.

``[realtime]`` in the configuration, or ``dyrac run --rt-priority N --cpus LIST
--lock-memory --no-gc-freeze``:

* ``priority``: SCHED_FIFO at this priority (1..99) for the loop's thread
  (:func:`os.sched_setscheduler`), with SCHED_RESET_ON_FORK so that threads
  and processes started later (the telemetry process) do not inherit it;
  0 leaves normal scheduling;
* ``cpus``: CPU affinity of the loop's thread (:func:`os.sched_setaffinity`);
  empty leaves it as it was;
* ``lock_memory``: ``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes, so
  no page of the process is paged out or faulted in lazily mid-run;
* ``freeze_gc``: :func:`gc.freeze` then :func:`gc.disable` for the run (the
  loop allocates little per cycle; a collection is a pause of milliseconds).

Whatever cannot be applied (no privilege, no capability, an absent CPU) is
one warning line; :class:`RealtimePhase` records what was in effect, and
everything is put back when the phase ends.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import dataclass, field
from typing import Any

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class RealtimeSettings:
    priority: int = 0  #: SCHED_FIFO priority 1..99; 0 = normal scheduling
    cpus: tuple[int, ...] = ()  #: CPU affinity; () = unchanged
    lock_memory: bool = False
    freeze_gc: bool = True


#: the highest CPU number a CPU list may name (glibc's CPU_SETSIZE is 1024)
MAX_CPU = 1023


def parse_cpus(text: str) -> tuple[int, ...]:
    """``"1"``, ``"0,1"``, ``"0-3"``, ``"0,2-3"`` -> CPU numbers (ValueError on anything else)."""
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise ValueError(f"bad CPU list {text!r}")
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"bad CPU list {text!r}")
        if len(lo) > 5 or len(hi) > 5:
            raise ValueError(f"CPU numbers are 0 to {MAX_CPU}, got {text!r}")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"bad CPU list {text!r}")
        if b > MAX_CPU:
            raise ValueError(f"CPU numbers are 0 to {MAX_CPU} (the kernel's CPU set), got {b}")
        cpus.update(range(a, b + 1))
    return tuple(sorted(cpus))


def settings_from(cfg: dict[str, Any]) -> RealtimeSettings:
    """The ``[realtime]`` table as settings (:class:`ConfigError` for a bad CPU list)."""
    from .config import ConfigError

    r = cfg["realtime"]
    try:
        cpus = parse_cpus(r["cpus"]) if r["cpus"].strip() else ()
    except ValueError as exc:
        raise ConfigError(f"realtime.cpus: {exc}") from None
    return RealtimeSettings(priority=r["priority"], cpus=cpus, lock_memory=r["lock_memory"],
                            freeze_gc=r["freeze_gc"])


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


@dataclass
class RealtimePhase:
    """Apply ``settings`` on enter, put everything back on exit (a context manager)."""

    settings: RealtimeSettings
    warnings: list[str] = field(default_factory=list)
    in_effect: dict[str, Any] = field(default_factory=dict)

    def __enter__(self) -> "RealtimePhase":
        s = self.settings
        self._sched = None
        self._affinity = None
        self._locked = False
        self._gc = None
        if s.priority:
            try:
                self._sched = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(s.priority))
                self.in_effect["scheduler"] = f"SCHED_FIFO {s.priority}"
            except (OSError, AttributeError, ValueError) as exc:
                self._sched = None
                why = "no permission (needs CAP_SYS_NICE or an rtprio limit)" \
                    if isinstance(exc, PermissionError) else str(exc)
                self.warnings.append(f"SCHED_FIFO priority {s.priority} not applied: {why}")
        if "scheduler" not in self.in_effect:
            self.in_effect["scheduler"] = "SCHED_OTHER"
        if s.cpus:
            try:
                self._affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, s.cpus)
                self.in_effect["cpus"] = sorted(os.sched_getaffinity(0))
            except (OSError, AttributeError, ValueError) as exc:
                self._affinity = None
                self.warnings.append(f"CPU affinity {','.join(map(str, s.cpus))} not applied: {exc}")
        if "cpus" not in self.in_effect:
            try:
                self.in_effect["cpus"] = sorted(os.sched_getaffinity(0))
            except AttributeError:
                pass
        if s.lock_memory:
            try:
                libc = _libc()
                if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                    err = ctypes.get_errno()
                    raise OSError(err, os.strerror(err))
                self._locked = True
            except (OSError, AttributeError) as exc:
                hint = " (RLIMIT_MEMLOCK too small: ulimit -l)" if getattr(exc, "errno", None) in (1, 12) else ""
                self.warnings.append(f"memory not locked: {exc}{hint}")
        self.in_effect["memory_locked"] = self._locked
        if s.freeze_gc:
            self._gc = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
        self.in_effect["gc"] = "frozen and disabled" if s.freeze_gc else "normal"
        return self

    def __exit__(self, *exc: object) -> None:
        if self._gc is not None:
            gc.unfreeze()
            if self._gc:
                gc.enable()
        if self._locked:
            try:
                _libc().munlockall()
            except (OSError, AttributeError):
                pass
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except OSError:
                pass
        if self._sched is not None:
            try:
                os.sched_setscheduler(0, self._sched[0], self._sched[1])
            except OSError:
                pass
