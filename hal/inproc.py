"""A lean in-process CAN bus: the default carrier of the simulated bench.

python-can's ``virtual`` interface deep-copies every frame for every
receiver and routes it through ``queue.Queue``; at seven frames per 1 ms
cycle that alone caps a lockstep simulation near 10x real time. This bus
keeps python-can's contract (it is a :class:`can.BusABC`: ``recv`` with
timeout and filters, ``send``, ``shutdown``, context manager) and differs
only inside: a frame sent is appended, as the same object, to a deque of
every other bus attached to the channel. Receivers must treat received
messages as read-only, which every part of this project does.

Frames are delivered in send order, a bus never receives its own frames
(like a CAN controller without self-reception) and exact-id filters
(:meth:`set_filters`) act at delivery as a controller's acceptance filter
does, and a full receive queue drops its oldest frame, counted in ``overflows`` (like a controller's
receive FIFO).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable

import can

_channels: dict[str, list["InProcessBus"]] = {}
_channels_lock = threading.Lock()


class InProcessBus(can.BusABC):
    """python-can bus whose frames reach the other buses of the same channel.

    :param channel: any name; buses that share it share a wire.
    :param fd: accept CAN FD frames (frames longer than 8 bytes need it).
    :param queue_size: receive queue depth in frames.
    :param clock: timestamp source for sent frames, seconds (default
        :func:`time.time`; a lockstep bench passes its simulated clock).
    """

    def __init__(self, channel: str = "dyrac", fd: bool = True, queue_size: int = 4096,
                 clock: Callable[[], float] | None = None, **kwargs: Any) -> None:
        if not isinstance(channel, str) or not channel:
            raise ValueError("InProcessBus needs a channel name")
        self.channel_info = f"in-process channel {channel!r}"
        self._channel_name = channel
        self._fd = fd
        self._rx: deque[can.Message] = deque(maxlen=queue_size)
        self._ready = threading.Condition()
        self._clock = clock or time.time
        self.overflows = 0
        self.sent = 0  #: frames this bus put on the wire
        self._queue_size = queue_size
        #: threads waiting in recv (each frame sent reads it: an instance attribute, not the
        #: class's, so the read is a fixed slot)
        self._waiting = 0
        super().__init__(channel=channel, **kwargs)
        with _channels_lock:
            peers = _channels.setdefault(channel, [])
            peers.append(self)
            self._peers = peers
        self._open = True

    @property
    def protocol(self) -> can.CanProtocol:
        return can.CanProtocol.CAN_FD if self._fd else can.CanProtocol.CAN_20

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("CAN FD frame on a bus opened without fd=True")
        clock = self._clock  # an instance's callable: loaded, then called (a specialised call)
        msg.timestamp = clock()
        msg.channel = self._channel_name
        self.sent += 1
        frame_id = msg.arbitration_id
        for peer in self._peers:
            if peer is self:
                continue
            # _deliver(), inlined for the common case (an exact-id filter, room in the queue)
            accept = peer._accept
            if accept is not None:
                if frame_id not in accept or msg.is_extended_id:
                    continue
                rx = peer._rx
                if len(rx) < peer._queue_size and not peer._waiting:
                    rx.append(msg)
                    continue
            peer._deliver(msg)

    _accept: frozenset[int] | None = None

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # Exact 11-bit id filters act at delivery, like a controller's acceptance
        # filter or the kernel's on socketcan; anything else is left to BusABC.
        self._accept = exact_ids(filters)

    def _deliver(self, msg: can.Message) -> None:
        accept = self._accept
        if accept is not None and (msg.arbitration_id not in accept or msg.is_extended_id):
            return
        rx = self._rx
        if len(rx) == self._queue_size:
            self.overflows += 1
        rx.append(msg)
        if self._waiting:
            with self._ready:
                self._ready.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        filtered = self._accept is not None
        if rx:
            return rx.popleft(), filtered
        if timeout == 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._ready:
            self._waiting += 1
            try:
                while not rx:
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        return None, False
                    self._ready.wait(remaining)
            finally:
                self._waiting -= 1
        return rx.popleft(), filtered

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As :meth:`can.BusABC.recv`, with a fast path for a non-empty queue.

        ``BusABC.recv`` logs every frame and re-reads the clock per call; at
        several thousand frames per simulated second that is most of the cost
        of a lockstep run, so the common case (no filtering left to do: a
        frame is waiting, or none and no wait) returns at once. Everything else goes the usual way.
        """
        rx = self._rx
        if self._filters is None or self._accept is not None:
            if rx:
                return rx.popleft()
            if timeout == 0:
                return None
        return super().recv(timeout)

    def pending(self) -> int:
        """Frames waiting in the receive queue."""
        return len(self._rx)

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with _channels_lock:
                if self in self._peers:
                    self._peers.remove(self)
                if not self._peers:
                    _channels.pop(self._channel_name, None)
        super().shutdown()


def open_channels() -> dict[str, int]:
    """Channels with attached buses and how many (tests check for leaks)."""
    with _channels_lock:
        return {name: len(peers) for name, peers in _channels.items() if peers}


def exact_ids(filters: can.typechecking.CanFilters | None) -> frozenset[int] | None:
    """The ids of ``filters`` when every one is an exact 11-bit id filter, else None (no filter,
    or one only python-can's software filtering can apply)."""
    accept: set[int] = set()
    for f in filters or ():
        if f.get("extended") or f["can_mask"] != 0x7FF:
            return None
        accept.add(f["can_id"] & 0x7FF)
    return frozenset(accept) if filters else None
