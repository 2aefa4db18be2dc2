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


#: wake-up times kept for readers (telemetry reads them every batch): the last 65 s at 1 kHz
WAKE_RING = 1 << 16
#: histogram bins of period and lateness, 1 us each up to 20 ms (beyond: the maximum stands in)
_BIN = 1e-6
_BINS = 20_000


def _percentile(hist: list[int], count: int, q: float, maximum: float) -> float:
    """The q-quantile of a 1 us histogram (bin centre); the maximum when it lies beyond the bins."""
    if count <= 0:
        return 0.0
    rank = q * (count - 1)
    seen = 0
    for i, n in enumerate(hist):
        seen += n
        if seen > rank:
            return maximum if i == _BINS else min((i + 0.5) * _BIN, maximum)
    return maximum


class RealTimeClock:
    """Wall-clock pacing on absolute deadlines.

    Memory does not grow with the run: the wake-up times of the last
    :data:`WAKE_RING` cycles are kept for readers, and the statistics come
    from running sums and 1 us histograms (percentiles to the microsecond).
    """

    realtime = True

    def __init__(self, period: float, spin: float = 0.0002, max_cycles: int = 10_000_000) -> None:
        if period <= 0 or spin < 0:
            raise ValueError("period must be positive and spin non-negative")
        self.period = period
        self.spin = spin
        self.overruns = 0
        self.start()  # max_cycles is no longer needed (memory is bounded); kept for callers

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._n = 0
        self.overruns = 0
        self._wake = [0.0] * WAKE_RING
        self._prev = 0.0
        self._period_sum = 0.0
        self._period_max = 0.0
        self._late_max = 0.0
        self._hist_period = [0] * (_BINS + 1)
        self._hist_late = [0] * (_BINS + 1)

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
        w = now - self._t0
        n = self._n
        self._wake[n & (WAKE_RING - 1)] = w
        late = w - n * self.period  # the n-th wake-up against the n-th deadline
        if late > self._late_max or not n:
            self._late_max = late
        self._hist_late[min(max(int(late / _BIN), 0), _BINS)] += 1
        if n:
            p = w - self._prev
            self._period_sum += p
            if p > self._period_max:
                self._period_max = p
            self._hist_period[min(max(int(p / _BIN), 0), _BINS)] += 1
        self._prev = w
        self._n = n + 1

    def wake_times(self, start: int = 0) -> np.ndarray:
        """Wake-up times (s since ``start()``) of cycles ``start`` onward, a copy.

        Cycle k's lateness is ``wake[k] - k * period``. Only the last
        :data:`WAKE_RING` are kept: an older ``start`` gives those. Safe to
        call from another thread.
        """
        n = self._n
        start = max(start, n - WAKE_RING, 0)
        ring = self._wake
        return np.array([ring[i & (WAKE_RING - 1)] for i in range(start, n)])

    def stats(self, cycles: int) -> TimingStats:
        n = self._n
        if n < 2:
            return TimingStats(cycles, self.overruns, self.period, self.period, self.period,
                               self.period, 0.0, 0.0, 0.0)
        pm, lm = self._period_max, self._late_max
        return TimingStats(cycles, self.overruns, self._period_sum / (n - 1),
                           _percentile(self._hist_period, n - 1, 0.5, pm),
                           _percentile(self._hist_period, n - 1, 0.99, pm), pm,
                           _percentile(self._hist_late, n, 0.5, lm),
                           _percentile(self._hist_late, n, 0.99, lm), lm)
