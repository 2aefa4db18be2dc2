"""One node's attachment to the bus: E2E-protected transmit and receive.

Every node of the bench, the loop's and the simulated ones alike, talks
through an :class:`Endpoint`. It is the one boundary between python-can
messages and compiled DBC codecs: :class:`TxFrame` turns physical values
into a :class:`can.Message` (counter and CRC filled), :class:`RxFrame`
checks a received payload with its :class:`~dyrac.dbc.e2e.E2EReceiver` and keeps
the decoded values of the last valid frame. Nothing here raises out of a
cycle: send failures, error frames, unknown ids and refused frames are
counted in :class:`LinkStats`.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, cast

import can

from dyrac.dbc import MessageCodec
from dyrac.dbc.e2e import LATE_CYCLES, MAX_APPLICABLE, REFUSED, WINDOW, E2EReceiver, E2EStatus

from .events import SafetyLog

if TYPE_CHECKING:
    from .unixcan import UnixCanBus


class Frame(can.Message):
    """A :class:`can.Message` built the short way for the 1 kHz path.

    ``can.Message.__init__`` normalises a dozen optional arguments; a frame
    this project sends always has a standard id, a payload and no flags but
    FD and BRS, so the fields are set directly. It is a ``can.Message`` in
    every respect (python-can buses, writers and the kernel see no difference).
    """

    __slots__ = ()

    def __init__(self, arbitration_id: int, data: bytes, is_fd: bool, bitrate_switch: bool) -> None:
        self.timestamp = 0.0
        self.arbitration_id = arbitration_id
        self.is_extended_id = False
        self.is_remote_frame = False
        self.is_error_frame = False
        self.channel = None
        self.is_fd = is_fd
        self.is_rx = False
        self.bitrate_switch = bitrate_switch
        self.error_state_indicator = False
        self.data = bytearray(data)
        self.dlc = len(data)


class TxFrame:
    """Sender of one message: owns its rolling counter."""

    __slots__ = ("codec", "_encode", "_id", "_fd", "_brs", "counter", "sent", "cycle", "_fresh")

    def __init__(self, codec: MessageCodec) -> None:
        self.codec = codec
        # bound once: the 1 kHz path calls it per frame (a fresh message's takes the cycle too)
        encode_at = codec.encode_at  # a fresh message's codec always has it
        self._encode: Callable[..., bytes] = encode_at if codec.fresh and encode_at else codec.encode
        self._id = codec.frame_id
        self._fd = codec.is_fd
        self._brs = codec.brs
        self.counter = 0
        self.sent = 0
        self.cycle = 0  #: the SYNC cycle a fresh frame belongs to (Endpoint.set_cycle)
        self._fresh = codec.fresh

    def message(self, *values: float) -> can.Message:
        """Encode ``values`` (physical units, DBC order) into the next frame."""
        encode = self._encode  # a callable in a slot: loaded, then called (a specialised call)
        if self._fresh:
            data = encode(self.counter, self.cycle, *values)
        else:
            data = encode(self.counter, *values)
        self.counter = (self.counter + 1) & 0xFF
        self.sent += 1
        return Frame(self._id, data, self._fd, self._brs)


class RxFrame:
    """Receiver of one message: E2E check, last valid values, freshness."""

    __slots__ = ("codec", "_decode", "_check", "e2e", "values", "updates", "last_status",
                 "handler", "timestamp", "refusing")

    def __init__(self, codec: MessageCodec, max_delta: int,
                 handler: Callable[["RxFrame"], None] | None = None) -> None:
        self.codec = codec
        self._decode = codec.decode  # bound once, as _check below (1 kHz path)
        self.e2e = E2EReceiver(codec.length, codec.data_id, max_delta)
        self._check = self.e2e.check
        self.values: tuple[Any, ...] = tuple(0 for _ in codec.signals)  # zeros until the first valid frame
        self.updates = 0
        self.last_status = E2EStatus.NO_NEW_DATA
        self.handler = handler
        self.timestamp = 0.0
        self.refusing = False  #: the last frame was refused (for edge-triggered events)

    def accept(self, msg: can.Message) -> E2EStatus:
        """Check ``msg`` and, if it may be applied, take its values (and call the handler)."""
        # accept_data's body, not a call to it: one call fewer per frame on the 1 kHz path
        data = msg.data
        check = self._check  # a callable in a slot: loaded, then called (a specialised call)
        status = check(data)
        self.last_status = status
        if status <= MAX_APPLICABLE:  # OK or OK_SOME_LOST (dbc.e2e.APPLICABLE), one comparison
            decode = self._decode
            self.values = decode(data)
            self.updates += 1
            self.timestamp = msg.timestamp
            handler = self.handler
            if handler is not None:
                handler(self)
        return status

    def accept_data(self, data: bytes | bytearray, timestamp: float) -> E2EStatus:
        """:meth:`accept` of a frame's payload and time stamp (s), without its message."""
        check = self._check  # a callable in a slot: loaded, then called (a specialised call)
        status = check(data)
        self.last_status = status
        if status <= MAX_APPLICABLE:  # OK or OK_SOME_LOST (dbc.e2e.APPLICABLE), one comparison
            decode = self._decode
            self.values = decode(data)
            self.updates += 1
            self.timestamp = timestamp
            handler = self.handler
            if handler is not None:
                handler(self)
        return status

    @property
    def valid(self) -> bool:
        """At least one valid frame has been received."""
        return self.updates > 0

    @property
    def received(self) -> int:
        """Frames of this message received so far, valid or refused (not the cycles a
        caller counted as ``NO_NEW_DATA``)."""
        counts = self.e2e.counts
        return sum(counts) - counts[E2EStatus.NO_NEW_DATA]


@dataclass
class LinkStats:
    """Counters of everything that did not go as planned on one endpoint."""

    rx_frames: int = 0
    tx_frames: int = 0
    tx_errors: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    unknown_ids: int = 0
    e2e: dict[str, int] = field(default_factory=dict)
    last_tx_error: str = ""
    last_rx_error: str = ""


def _batching_buses() -> tuple[type, ...]:
    # a bus of the module's class exists only once the module is imported: none to import here
    unixcan = sys.modules.get(__package__ + ".unixcan")
    return (unixcan.UnixCanBus,) if unixcan is not None else ()


def _prefiltering_buses() -> tuple[type, ...]:
    from .inproc import InProcessBus

    kinds: list[type] = [InProcessBus, *_batching_buses()]
    try:
        from can.interfaces.socketcan import SocketcanBus

        kinds.append(SocketcanBus)
    except ImportError:  # not on Linux
        pass
    return tuple(kinds)


class Endpoint:
    """A node's endpoint on ``bus``.

    Register the messages the node receives with :meth:`receiver` and those it
    sends with :meth:`transmitter`, at set-up. :meth:`poll` drains the bus;
    :meth:`send` sends a batch.
    """

    def __init__(self, bus: can.BusABC, max_delta: int = 2, name: str = "",
                 events: SafetyLog | None = None) -> None:
        self.bus = bus
        self.max_delta = max_delta
        self.name = name
        self.events = events
        self._rx: dict[int, RxFrame] = {}
        self._tx: list[TxFrame] = []
        self._fresh_rx: list[RxFrame] = []  #: SYNC-bound receivers (set_cycle)
        self._fresh_tx: list[TxFrame] = []
        self.stats = LinkStats()
        # a bus of a kind that sends a batch in one go (not a wrapper: faults act per frame)
        own = type(bus) in _batching_buses()
        self._send_batch: Callable[[list[can.Message] | tuple[can.Message, ...]], None] | None = \
            cast("UnixCanBus", bus).send_batch if own else None
        #: the same bus's frames as records (no can.Message per frame: the 1 kHz path)
        self._records: UnixCanBus | None = cast("UnixCanBus", bus) if own else None
        self._plain = sys.modules[__package__ + ".unixcan"].PLAIN if own else 0
        self.on_error_frame: Callable[[can.Message], None] | None = None
        #: the first receiver whose anomaly window tripped (E2EReceiver.tripped), None while none
        self.tripped: RxFrame | None = None

    def receiver(self, codec: MessageCodec,
                 handler: Callable[[RxFrame], None] | None = None) -> RxFrame:
        if codec.frame_id in self._rx:
            raise ValueError(f"{codec.name} is already received by this endpoint")
        rx = RxFrame(codec, self.max_delta, handler)
        self._rx[codec.frame_id] = rx
        if codec.fresh:
            self._fresh_rx.append(rx)
        return rx

    def transmitter(self, codec: MessageCodec) -> TxFrame:
        tx = TxFrame(codec)
        self._tx.append(tx)
        if codec.fresh:
            self._fresh_tx.append(tx)
        return tx

    def clear_anomalies(self) -> None:
        """A fresh anomaly window on every receiver (a new run, a node entering ENABLED)."""
        for rx in self._rx.values():
            rx.e2e.clear_window()
        self.tripped = None

    def forget_sequences(self) -> None:
        """Forget every receiver's counter sequence, as a boot does: the next valid frame of each
        message is OK and starts its sequence (a node whose master went silent, NODE-E2E-9)."""
        for rx in self._rx.values():
            rx.e2e.reset()
        self.tripped = None

    def set_late_cycles(self, cycles: int) -> None:
        """How many cycles late a frame is only missing, not an anomaly (at least LATE_CYCLES:
        the owner's stale limit or watchdog, when longer)."""
        n = max(LATE_CYCLES, min(int(cycles), 0xFFFF))
        for rx in self._fresh_rx:
            rx.e2e.late_cycles = n

    def anomaly_text(self) -> str:
        """Why the endpoint tripped: ``JOINT_STATE: 3 E2E anomalies in its last 8 frames (STALE)``."""
        rx = self.tripped
        if rx is None:
            return ""
        return (f"E2E anomalies: {rx.codec.name} {rx.e2e.anomalies} in its last {WINDOW} frames "
                f"(last {rx.last_status.name})")

    def set_cycle(self, cycle: int) -> None:
        """The SYNC cycle now in progress: SYNC-bound frames sent carry it, and only those
        received carrying it are fresh (the loop calls it as it sends SYNC, a node as it
        receives one)."""
        c = cycle & 0xFFFF
        for rx in self._fresh_rx:
            rx.e2e.expect = c
        for tx in self._fresh_tx:
            tx.cycle = c

    def install_filters(self) -> bool:
        """Ask the interface to pass only the ids this endpoint receives.

        Done where the filter acts before frames are queued: the kernel on
        ``socketcan``, delivery on ``inproc``. Elsewhere python-can filters in
        software inside ``recv``, where a filtered-out frame makes ``recv(0)``
        return None with more frames still queued; there the endpoint keeps
        dispatching by id itself (other ids are counted in ``unknown_ids``).
        Returns whether filters were installed.
        """
        inner = getattr(self.bus, "inner", self.bus)  # a fault-injection wrapper passes them on
        if not isinstance(inner, _prefiltering_buses()):
            return False
        self.bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False}
                              for i in sorted(self._rx)])
        return True

    def poll(self, timeout: float = 0.0) -> int:
        """Receive and dispatch frames; wait up to ``timeout`` s for the first.

        Returns the number of frames taken off the bus.
        """
        direct = self._records
        if direct is not None and direct.records_exact:
            return self._poll_records(direct, timeout)
        recv = self.bus.recv  # bound once per poll: called per frame
        rx_map = self._rx
        n = 0
        try:
            msg = recv(timeout)
            while msg is not None:
                n += 1
                if msg.is_error_frame:
                    self.stats.error_frames += 1
                    if self.on_error_frame is not None:
                        self.on_error_frame(msg)
                else:
                    rx = rx_map.get(msg.arbitration_id)
                    if rx is None or msg.is_extended_id or msg.is_remote_frame:
                        self.stats.unknown_ids += 1
                    elif rx.accept(msg) > MAX_APPLICABLE:  # refused
                        self._refused(rx)
                    elif rx.refusing:
                        rx.refusing = False
                msg = recv(0.0)
        except can.CanError as exc:
            self.stats.rx_errors += 1
            self.stats.last_rx_error = str(exc)
        self.stats.rx_frames += n
        return n

    def _dispatch(self, msg: can.Message) -> None:
        """One frame of :meth:`_poll_records` that is not a plain data frame of a receiver."""
        if msg.is_error_frame:
            self.stats.error_frames += 1
            if self.on_error_frame is not None:
                self.on_error_frame(msg)
            return
        rx = self._rx.get(msg.arbitration_id)
        if rx is None or msg.is_extended_id or msg.is_remote_frame:
            self.stats.unknown_ids += 1
        elif rx.accept(msg) > MAX_APPLICABLE:
            self._refused(rx)
        elif rx.refusing:
            rx.refusing = False

    def _refused(self, rx: RxFrame) -> None:
        """A frame ``rx`` refused: the anomaly window tripped? the first of a run of refusals?"""
        if rx.e2e.tripped and self.tripped is None:
            self.tripped = rx
            if self.events is not None:
                self.events.add("detected", self.name, f"{rx.codec.name}: "
                                f"{rx.e2e.anomalies} E2E anomalies in its last "
                                f"{WINDOW} frames ({rx.last_status.name})")
        if not rx.refusing:
            rx.refusing = True
            if self.events is not None:
                self.events.add("detected", self.name, f"{rx.codec.name} {rx.last_status.name}")

    def _poll_records(self, bus: "UnixCanBus", timeout: float) -> int:
        """:meth:`poll` on a ``unixcan`` bus: its records, no :class:`can.Message` for a plain
        frame (extended, remote and error frames take the general path, as messages)."""
        plain = self._plain
        take = bus.take_record  # bound once per poll: called per frame
        rx_map = self._rx
        n = 0
        try:
            rec = take(timeout)
            while rec is not None:
                n += 1
                ts, aid, flags, _dlc, data, _is_rx = rec
                rx = rx_map.get(aid)
                if flags & plain or rx is None:
                    self._dispatch(bus.as_message(rec))
                elif rx.accept_data(data, ts) > MAX_APPLICABLE:
                    self._refused(rx)
                elif rx.refusing:
                    rx.refusing = False
                rec = take(0.0)
        except can.CanError as exc:
            self.stats.rx_errors += 1
            self.stats.last_rx_error = str(exc)
        self.stats.rx_frames += n
        return n

    def send(self, messages: list[can.Message] | tuple[can.Message, ...]) -> int:
        """Send a batch; returns how many failed (counted, never raised).

        A bus that sends a batch at once (``send_batch``: :mod:`dyrac.hal.unixcan`) gets it
        whole; if it refuses the batch (nothing sent), the frames go one by one, so the
        failures counted are the same as frame by frame.
        """
        batch = self._send_batch
        if batch is not None and messages:
            try:
                batch(messages)
            except can.CanError:
                pass  # one frame it cannot carry: frame by frame below counts which
            else:
                self.stats.tx_frames += len(messages)
                return 0
        failed = 0
        send = self.bus.send  # bound once per batch
        for msg in messages:
            try:
                send(msg)
            except can.CanError as exc:
                failed += 1
                self.stats.last_tx_error = str(exc)
        self.stats.tx_frames += len(messages) - failed
        self.stats.tx_errors += failed
        return failed

    def e2e_counts(self) -> dict[str, dict[str, int]]:
        """Per received message, how many frames ended in each E2E status."""
        return {rx.codec.name: {s.name: rx.e2e.counts[s] for s in E2EStatus if rx.e2e.counts[s]}
                for rx in self._rx.values()}

    def tx_counts(self) -> dict[str, int]:
        """Per sent message, how many frames were built for sending."""
        out: dict[str, int] = {}
        for tx in self._tx:
            out[tx.codec.name] = out.get(tx.codec.name, 0) + tx.sent
        return out

    def receivers(self) -> tuple[RxFrame, ...]:
        """The receivers registered (each with its codec and E2E counters), in registration order."""
        return tuple(self._rx.values())

    def transmitters(self) -> tuple[TxFrame, ...]:
        """The transmitters registered (each with its codec and frames sent), in registration order."""
        return tuple(self._tx)

    def refused(self) -> int:
        """Frames received but not applied (E2E ERROR, REPEATED, WRONG_SEQUENCE)."""
        return sum(rx.e2e.counts[s] for rx in self._rx.values() for s in REFUSED)
