"""Clocks that pace the loop: real time or lockstep. Sleeping is their policy, not the loop's.

* :class:`LockstepClock`: simulated time, no waiting. Cycle k happens at
  t = k * period whenever the CPU gets to it; every node steps on the SYNC
  of that cycle, so the run is deterministic.
* :class:`RealTimeClock`: absolute deadlines t0 + k * period (no drift: N s
  of running is N / period cycles). It sleeps until shortly before the
  deadline and spins the rest (``spin`` seconds, configurable), records the
  lateness of every wake-up, and counts an overrun when a cycle starts after
  the next one's deadline had already passed. A late cycle is not skipped:
  the loop runs back to back until it has caught up.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


@dataclass
class TimingStats:
    """Period and lateness figures of a run (seconds)."""

    cycles: int
    overruns: int
    period_mean: float
    period_p50: float
    period_p99: float
    period_max: float
    lateness_p50: float
    lateness_p99: float
    lateness_max: float

    def as_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class LockstepClock:
    """Simulated time: ``wait`` returns at once."""

    realtime = False

    def __init__(self, period: float) -> None:
        self.period = period
        self.overruns = 0

    def start(self) -> None:
        pass

    def wait(self, cycle: int) -> None:
        pass

    def stats(self, cycles: int) -> TimingStats:
        p = self.period
        return TimingStats(cycles, 0, p, p, p, p, 0.0, 0.0, 0.0)


class RealTimeClock:
    """Wall-clock pacing on absolute deadlines."""

    realtime = True

    def __init__(self, period: float, spin: float = 0.0002, max_cycles: int = 10_000_000) -> None:
        if period <= 0 or spin < 0:
            raise ValueError("period must be positive and spin non-negative")
        self.period = period
        self.spin = spin
        self.overruns = 0
        self._t0 = 0.0
        self._wake = np.zeros(min(max_cycles, 1 << 16))
        self._n = 0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._n = 0
        self.overruns = 0

    def wait(self, cycle: int) -> None:
        deadline = self._t0 + cycle * self.period
        now = time.perf_counter()
        if now > deadline + self.period:
            self.overruns += 1
        else:
            remaining = deadline - now - self.spin
            if remaining > 0:
                time.sleep(remaining)
            while time.perf_counter() < deadline:
                pass
            now = time.perf_counter()
        if self._n == len(self._wake):
            self._wake = np.concatenate([self._wake, np.zeros(len(self._wake))])
        self._wake[self._n] = now - self._t0
        self._n += 1

    def wake_times(self, start: int = 0) -> np.ndarray:
        """Wake-up times (s since ``start()``) of cycles ``start`` onward, a copy.

        Cycle k's lateness is ``wake[k] - k * period``. Safe to call from another thread.
        """
        n = self._n
        wake = self._wake
        return wake[start:min(n, len(wake))].copy()

    def stats(self, cycles: int) -> TimingStats:
        wake = self._wake[: self._n]
        if len(wake) < 2:
            return TimingStats(cycles, self.overruns, self.period, self.period, self.period,
                               self.period, 0.0, 0.0, 0.0)
        periods = np.diff(wake)
        late = wake - np.arange(len(wake)) * self.period
        return TimingStats(cycles, self.overruns, float(periods.mean()),
                           float(np.percentile(periods, 50)), float(np.percentile(periods, 99)),
                           float(periods.max()), float(np.percentile(late, 50)),
                           float(np.percentile(late, 99)), float(late.max()))
