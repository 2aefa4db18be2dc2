"""End-to-end protection of every frame: AUTOSAR E2E Profile 5.

Layout of every protected frame (offset 0, as the DBC defines it)::

    byte  0      1      2        3 ...  n-1
        +------+------+--------+--------------+
        | CRC lo CRC hi|Counter | signals      |
        +------+------+--------+--------------+

* CRC: CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no
  reflection, no final XOR), the AUTOSAR ``Crc_CalculateCRC16``. It covers
  bytes 2..n-1 (counter and signals, padding included) and then the 16-bit
  data id of the message, low byte first. The data id never travels on the
  bus: a frame sent with the wrong id (masquerade, crossed wiring) fails the
  CRC at the receiver.
* Counter: 8 bits, +1 per frame sent, wrapping 255 -> 0. At 1 kHz it wraps
  every 256 ms: a frame delayed by a whole number of counter periods carries
  the counter a fresh one would. The counter alone cannot tell it.
* Freshness (SYNC-bound frames, bytes 3-4): the low 16 bits of the SYNC cycle
  the frame belongs to. The receiver sets ``expect`` to the cycle it awaits
  (the loop: the SYNC just sent; a node: the last SYNC received) and refuses
  any other (``STALE``) before the counter is looked at, so a delayed frame
  never moves the sequence and is never applied, whatever the delay (a 16-bit
  cycle repeats after 65.5 s, far beyond every watchdog).

The sender side is :meth:`dyrac.dbc.codec.MessageCodec.encode` (it takes the
counter and fills the CRC); the receiver side is :class:`E2EReceiver`. Both
use :func:`crc16` and nothing else computes or checks a CRC.
"""

from __future__ import annotations

import enum
import struct
from binascii import crc_hqx
from typing import Callable

CRC_INIT = 0xFFFF
COUNTER_MODULO = 256


def crc16(body: bytes | bytearray, data_id_le: bytes) -> int:
    """Profile 5 CRC over ``body`` (frame bytes 2..end) then the data id."""
    return crc_hqx(data_id_le, crc_hqx(body, CRC_INIT))


class E2EStatus(enum.IntEnum):
    """Result of checking one received frame, named as in AUTOSAR E2E."""

    OK = 0  #: valid, counter advanced by 1
    OK_SOME_LOST = 1  #: valid, counter jumped but within max_delta (frames lost)
    REPEATED = 2  #: valid CRC, same counter as the last valid frame: not applied
    WRONG_SEQUENCE = 3  #: valid CRC, counter jumped beyond max_delta: not applied
    ERROR = 4  #: wrong length or CRC (corruption or wrong data id): not applied
    NO_NEW_DATA = 5  #: nothing received in the supervision window (reported by callers)
    STALE = 6  #: valid CRC, but it carries another SYNC cycle than the one expected: not applied


#: the statuses as module constants: the receive path reads them per frame (an Enum class
#: attribute costs a lookup through the class each time)
_OK, _OK_SOME_LOST, _REPEATED, _ERROR, _STALE = (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.REPEATED,
                                                 E2EStatus.ERROR, E2EStatus.STALE)
#: as plain ints, to index ``counts`` (a list indexed by an int subclass takes a slower path)
_OK_I, _STALE_I = int(E2EStatus.OK), int(E2EStatus.STALE)


#: the anomaly window (in AUTOSAR E2E's state machine's spirit): a receiver keeps the outcome of its
#: last WINDOW frames; MAX_ANOMALIES anomalies among them trip it, and the receiver's owner reacts
#: (the loop halts, an enabled node goes to FAULT with E2E_ERROR): at most MAX_ANOMALIES frames
#: of a fault are seen before the reaction, and a single flipped bit or lost frame never trips it.
WINDOW = 8
MAX_ANOMALIES = 3
#: a frame this many cycles late, or less, is only late (missing in its cycle: the watchdogs and
#: the stale limit see to it); an older one, or one from a cycle not yet begun, is an anomaly
LATE_CYCLES = 10

#: statuses whose frame may be applied: the lowest ones, so ``status <= MAX_APPLICABLE`` tests it
#: with one comparison (the receive path does)
APPLICABLE = frozenset((E2EStatus.OK, E2EStatus.OK_SOME_LOST))
MAX_APPLICABLE = E2EStatus.OK_SOME_LOST
#: statuses of frames received and refused (not applied)
REFUSED = frozenset((E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE, E2EStatus.ERROR, E2EStatus.STALE))
assert APPLICABLE == {s for s in E2EStatus if s <= MAX_APPLICABLE}


class E2EReceiver:
    """Receive-side state machine for one message.

    ``check(data)`` returns an :class:`E2EStatus`; only ``OK`` and
    ``OK_SOME_LOST`` frames may be applied.

    A frame whose counter jumps by more than ``max_delta`` is refused
    (``WRONG_SEQUENCE``) and the receiver keeps waiting for the stream it
    knows. It adopts a new sequence only after ``resync_frames`` consecutive
    valid frames that follow one another (a sender that restarted): a single
    replayed or injected frame can never move the receiver onto itself.
    Counts of every status are kept in ``counts`` (indexed by status).
    """

    __slots__ = (
        "length", "data_id_le", "max_delta", "resync_frames",
        "last_counter", "counts", "_candidate", "_candidate_run", "expect", "window", "tripped", "late_cycles",
        "_header",
    )

    def __init__(self, length: int, data_id: int, max_delta: int = 2, resync_frames: int = 3) -> None:
        if not 1 <= max_delta < COUNTER_MODULO // 2:
            raise ValueError(f"max_delta must be in 1..127, got {max_delta}")
        if resync_frames < 1:
            raise ValueError(f"resync_frames must be >= 1, got {resync_frames}")
        self.length = length
        self.data_id_le = data_id.to_bytes(2, "little")
        self.max_delta = max_delta
        self.resync_frames = resync_frames
        self.last_counter = -1
        self.counts = [0] * len(E2EStatus)
        self._candidate = -1
        self._candidate_run = 0
        #: the SYNC cycle (low 16 bits) a frame must carry in bytes 3-4 to be fresh; -1: not checked
        self.expect = -1
        self.window = 0  #: bit i set: the frame i frames ago was an anomaly (WINDOW bits)
        self.tripped = False  #: MAX_ANOMALIES anomalies within the window (latched until clear_window)
        #: cycles a frame may be late and only missing (its owner's stale limit or watchdog, if longer)
        self.late_cycles = LATE_CYCLES
        #: (CRC, counter, SyncCycle) of a frame of this length, in one call (SyncCycle -1 where
        #: the frame is too short to carry it: such a frame is never SYNC-bound)
        self._header: Callable[[bytes | bytearray], tuple[int, int, int]] = \
            _HEADER.unpack_from if length >= _HEADER.size else _short_header

    def check(self, data: bytes | bytearray) -> E2EStatus:
        # this runs for every frame every node receives: the header (CRC, counter, SyncCycle)
        # read in one unpack, crc16() inlined, the common case (fresh, counter + 1) first and
        # done there
        if len(data) != self.length:
            status = _ERROR
        else:
            header = self._header  # a callable in a slot: loaded, then called (a specialised call)
            crc, counter, cycle = header(data)
            expect = self.expect
            if crc_hqx(self.data_id_le, crc_hqx(data[2:], CRC_INIT)) != crc:
                status = _ERROR
            elif cycle != expect and expect >= 0:
                # another cycle's frame: never applied. Only late (within late_cycles), the
                # sequence follows its counter, so the next fresh frame is in step; older, it is
                # an anomaly and the sequence is not touched (a frame whole counter periods late
                # moves nothing)
                late = ((expect - cycle) & 0xFFFF) <= self.late_cycles
                if late and self.last_counter >= 0:
                    delta = (counter - self.last_counter) % COUNTER_MODULO
                    if 0 < delta <= self.max_delta:
                        self.last_counter = counter
                        self._candidate_run = 0
                self.counts[_STALE_I] += 1
                self._note(not late)
                return _STALE
            else:
                delta = (counter - self.last_counter) % COUNTER_MODULO
                if delta == 1 or self.last_counter < 0:  # in step, or the first frame
                    self.last_counter = counter
                    self._candidate_run = 0
                    self.counts[_OK_I] += 1
                    if self.window:  # a good frame shifts the anomalies out (none: nothing to do)
                        self.window = (self.window << 1) & _WINDOW_MASK
                    return _OK
                if delta == 0:
                    status = _REPEATED
                elif delta <= self.max_delta:
                    status = _OK_SOME_LOST
                    self.last_counter = counter
                    self._candidate_run = 0
                else:
                    status = self._follow_candidate(counter)
        self.counts[status] += 1
        if status > 2:  # ERROR, WRONG_SEQUENCE: anomalies (a REPEATED duplicate is none)
            self._note(True)
        elif self.window:  # a good frame shifts the anomalies out (nothing to do while none)
            self.window = (self.window << 1) & _WINDOW_MASK
        return status

    def _note(self, anomaly: bool) -> None:
        w = ((self.window << 1) | anomaly) & _WINDOW_MASK
        self.window = w
        if w and w.bit_count() >= MAX_ANOMALIES:
            self.tripped = True

    @property
    def anomalies(self) -> int:
        """Anomalies among the last WINDOW frames."""
        return self.window.bit_count()

    def clear_window(self) -> None:
        """Forget the anomalies (a node entering ENABLED, a new run): a fresh window."""
        self.window = 0
        self.tripped = False

    def _follow_candidate(self, counter: int) -> E2EStatus:
        if self._candidate_run and (counter - self._candidate) % COUNTER_MODULO == 1:
            self._candidate_run += 1
        else:
            self._candidate_run = 1
        self._candidate = counter
        if self._candidate_run >= self.resync_frames:
            self.last_counter = counter
            self._candidate_run = 0
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    def reset(self) -> None:
        """Forget the sequence (after a node restart): the next valid frame is OK."""
        self.last_counter = -1
        self._candidate_run = 0
        self.clear_window()


_WINDOW_MASK = (1 << WINDOW) - 1
#: the header of a SYNC-bound frame (the CRC low byte first, the counter, SyncCycle low byte first)
_HEADER = struct.Struct("<HBH")


def _short_header(data: bytes | bytearray) -> tuple[int, int, int]:
    """The header of a frame shorter than a SYNC-bound one's: its CRC and counter, SyncCycle -1."""
    return data[0] | (data[1] << 8), data[2], -1
