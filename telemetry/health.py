"""The bus health of a running loop, sampled over windows of bench time (no Rerun here).

What only counters hold (frames per message, each frame's E2E status, error
frames, unknown ids) is sampled every :data:`WINDOW` s of bench time by
:class:`HealthSampler`, inside the loop's cycle: a sample copies a few short
lists of integers (about 2 us), nothing is formatted or sent there. The
samples become, per window (:func:`health_series`):

* frames per second of every message the loop receives and sends;
* the E2E status of every received message in that window, as a label: the
  worst status of its frames (:data:`SEVERITY`), ``NO_NEW_DATA`` when a cyclic
  message sent nothing in a whole window, ``OK`` when every frame passed;
* cumulative error counts (:data:`dyrac.telemetry.paths.ERROR_SERIES`);
* how fast the loop ran against the wall clock (bench seconds per wall second).

So the health series have the same resolution whatever the batching of the
recording: a lockstep run that sends one batch at its end still shows its
health every 50 ms of bench time. The samples travel as they are (the
in-process consumer) or as integers through the shared-memory hand-off
(:mod:`dyrac.telemetry.offload`: :meth:`HealthSample.pack`).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Any, Sequence

from dyrac.dbc.e2e import E2EStatus

WINDOW = 0.05  #: s of bench time per health sample

#: E2E statuses from the best to the worst: a window's label is the worst of its frames
SEVERITY = (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE,
            E2EStatus.ERROR)
NO_NEW_DATA = E2EStatus.NO_NEW_DATA.name
_NND = int(E2EStatus.NO_NEW_DATA)


@dataclass(frozen=True)
class HealthLayout:
    """What a sample holds, in order: the messages received and sent, their cycle times."""

    rx: tuple[str, ...]
    tx: tuple[str, ...]
    rx_cycle_s: tuple[float | None, ...]  #: DBC cycle time of each received message (None: events)
    statuses: int = len(E2EStatus)

    @property
    def size(self) -> int:
        """Integers in one packed sample."""
        return 4 + len(self.tx) + len(self.rx) * self.statuses

    def as_dict(self) -> dict[str, Any]:
        return {"rx": list(self.rx), "tx": list(self.tx), "rx_cycle_s": list(self.rx_cycle_s),
                "statuses": self.statuses}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "HealthLayout":
        return HealthLayout(tuple(d["rx"]), tuple(d["tx"]), tuple(d["rx_cycle_s"]), int(d["statuses"]))


@dataclass(frozen=True)
class HealthSample:
    """The counters at the end of cycle ``cycle`` (cumulative since the run began)."""

    cycle: int
    wall: float  #: s, ``time.perf_counter`` when taken
    rx: tuple[tuple[int, ...], ...]  #: per received message, frames per E2E status
    tx: tuple[int, ...]  #: per sent message, frames sent
    error_frames: int
    unknown_ids: int

    def pack(self) -> bytes:
        """Little-endian: u32 cycle, f64 wall, u32 error frames, unknown ids, then tx, then rx."""
        flat = [c for counts in self.rx for c in counts]
        return struct.pack(f"<IdII{len(self.tx)}I{len(flat)}I", self.cycle & 0xFFFFFFFF, self.wall,
                           self.error_frames, self.unknown_ids, *self.tx, *flat)

    @staticmethod
    def unpack(data: bytes, layout: HealthLayout) -> "HealthSample":
        n_tx, n_rx, k = len(layout.tx), len(layout.rx), layout.statuses
        values = struct.unpack_from(f"<IdII{n_tx}I{n_rx * k}I", data)
        cycle, wall, err, unknown = values[:4]
        tx = tuple(values[4:4 + n_tx])
        flat = values[4 + n_tx:]
        rx = tuple(tuple(flat[i * k:(i + 1) * k]) for i in range(n_rx))
        return HealthSample(cycle, wall, rx, tx, err, unknown)


class HealthSampler:
    """Takes a :class:`HealthSample` of a loop's endpoint every ``window`` s of bench time.

    :param endpoint: the loop's :class:`~dyrac.hal.endpoint.Endpoint`.
    :param period: the loop's cycle period, s.
    """

    def __init__(self, endpoint: Any, period: float, window: float = WINDOW) -> None:
        self._ep = endpoint
        self._rx = endpoint.receivers()
        self._tx = endpoint.transmitters()
        names: dict[str, list[Any]] = {}
        for tx in self._tx:  # a message may have several transmitters: counted together
            names.setdefault(tx.codec.name, []).append(tx)
        self._tx_groups = tuple(names.values())
        self.layout = HealthLayout(tuple(r.codec.name for r in self._rx), tuple(names),
                                   tuple(r.codec.cycle_time_s for r in self._rx))
        self.every = max(1, round(window / period))
        #: a packed sample in one call (the offloaded hand-off, 1 kHz path): the format of
        #: :meth:`HealthSample.pack`, compiled once
        self._packer = struct.Struct(f"<IdII{len(self._tx_groups)}I{len(self._rx) * len(E2EStatus)}I")
        self._e2e = tuple(r.e2e for r in self._rx)

    def due(self, cycle: int) -> bool:
        return cycle % self.every == self.every - 1

    def take(self, cycle: int) -> HealthSample:
        stats = self._ep.stats
        return HealthSample(cycle, time.perf_counter(), tuple(tuple(r.e2e.counts) for r in self._rx),
                            tuple(sum(t.sent for t in group) for group in self._tx_groups),
                            stats.error_frames, stats.unknown_ids)

    def take_packed(self, cycle: int) -> bytes:
        """``take(cycle).pack()`` in one step: the same bytes, no sample object in between."""
        stats = self._ep.stats
        flat: list[int] = []
        for e2e in self._e2e:
            flat += e2e.counts
        return self._packer.pack(cycle & 0xFFFFFFFF, time.perf_counter(), stats.error_frames,
                                 stats.unknown_ids, *[sum(t.sent for t in group) for group in self._tx_groups],
                                 *flat)


@dataclass
class HealthSeries:
    """Per window between consecutive samples (arrays of equal length)."""

    cycles: list[int]  #: the cycle ending each window
    rx_fps: list[list[float]]  #: per window, per received message
    tx_fps: list[list[float]]  #: per window, per sent message
    errors: list[list[float]]  #: per window, cumulative counts (paths.ERROR_SERIES order)
    e2e: list[list[str]]  #: per window, per received message: its E2E status label ("" none yet)
    speed: list[float]  #: bench s per wall s over the window (nan when not measurable)


def window_status(before: Sequence[int], after: Sequence[int], cycle_s: float | None,
                  window_s: float) -> str:
    """The E2E label of one message over one window (``""``: nothing to say yet).

    The worst status among the window's frames; ``NO_NEW_DATA`` when a cyclic
    message (cycle time at most the window) sent nothing in it.
    """
    delta = [a - b for a, b in zip(after, before)]
    for status in reversed(SEVERITY):
        if delta[status] > 0:
            return status.name
    if cycle_s is not None and cycle_s <= window_s:
        return NO_NEW_DATA
    return ""


def health_series(previous: HealthSample | None, samples: Sequence[HealthSample], layout: HealthLayout,
                  period: float, missing_total: Sequence[int]) -> HealthSeries:
    """The series of ``samples``, each window measured from the sample before it.

    :param previous: the last sample of the batch before (None: the run's start, all zero).
    :param missing_total: per sample, the cumulative missing inputs of the trace at its cycle.
    """
    out = HealthSeries([], [], [], [], [], [])
    prev = previous
    for s, missing in zip(samples, missing_total):
        if prev is None:
            zero_rx = tuple((0,) * layout.statuses for _ in layout.rx)
            prev = HealthSample(-1, s.wall, zero_rx, (0,) * len(layout.tx), 0, 0)
        span = (s.cycle - prev.cycle) * period
        if span <= 0:
            prev = s
            continue
        out.cycles.append(s.cycle)
        # frames received: every status but NO_NEW_DATA, which a receiver's owner counts for a
        # frame that did not come
        out.rx_fps.append([(sum(a) - a[_NND] - sum(b) + b[_NND]) / span for a, b in zip(s.rx, prev.rx)])
        out.tx_fps.append([(a - b) / span for a, b in zip(s.tx, prev.tx)])
        out.e2e.append([window_status(b, a, c, span) for a, b, c in zip(s.rx, prev.rx, layout.rx_cycle_s)])
        crc = sum(c[E2EStatus.ERROR] for c in s.rx)
        counter = sum(c[E2EStatus.REPEATED] + c[E2EStatus.WRONG_SEQUENCE] for c in s.rx)
        lost = sum(c[E2EStatus.OK_SOME_LOST] for c in s.rx)
        out.errors.append([float(crc), float(counter), float(lost), float(missing), float(s.error_frames),
                           float(s.unknown_ids)])
        wall = s.wall - prev.wall
        out.speed.append(span / wall if wall > 0 and prev.cycle >= 0 else float("nan"))
        prev = s
    return out
