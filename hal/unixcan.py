"""``unixcan``: a CAN FD bus between the processes of one host, over Unix sockets.

Where the kernel has SocketCAN, a vcan is the bus between processes. Where it
has not (a kernel built without ``CONFIG_CAN``, a container without the
module), this interface carries the same frames between processes of one
machine, with no broker and nothing to install: it is a python-can interface
(``can.Bus(interface="unixcan", channel="bench")``, registered through
python-can's ``can.interface`` entry point), so every part of the project and
python-can's own tools use it as they use any other bus.

How it works. A channel is a folder (``<root>/<channel>``; ``root`` is the
``folder`` argument, else ``$DYRAC_UNIXCAN_DIR``, else
``<tmp>/dyrac-unixcan-<uid>``). Each bus opened on it listens on a
``SOCK_SEQPACKET`` socket in that folder and, when it joins, connects to
every bus already there; the folder's lock file makes joins one at a time, so
each pair of buses shares exactly one connection. A frame sent goes down every
connection, so it reaches every other bus of the channel, in send order per
sender (frames waiting from several senders are taken in the order of their
timestamps), and never the sender itself (like a CAN controller without
self-reception; ``receive_own_messages=True`` asks for it). A batch
(:meth:`UnixCanBus.send_batch`) is one packet per receiver.

What it carries is exact: the 11- or 29-bit id, the flags (extended, remote,
error, FD, bit-rate switch, error state indicator), the DLC, every data byte
and the timestamp the sender's clock gave the frame when it went out.

Like a CAN controller's receive FIFO, a receiver that does not read loses
frames rather than stopping the bus: when a connection's send buffer is full
the frame is not sent to that receiver and is counted in
:attr:`UnixCanBus.tx_dropped`. A bus whose process died leaves a socket file
no one listens on; the next bus to join removes it.

Exact 11-bit id filters (:meth:`~can.BusABC.set_filters`) act where frames
are taken off the sockets, before queueing, as the kernel's do on SocketCAN;
other filters are left to python-can's software filtering.
"""

from __future__ import annotations

import errno
import fcntl
import os
import secrets
import select
import socket
import struct
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

import can

#: the interface's name, for ``can.Bus(interface=...)``, ``-i`` and ``bus.interface``
INTERFACE = "unixcan"
#: packets start with this byte (format version), so a foreign packet is refused, not misread
_MAGIC = 0xDC
#: per frame: timestamp (s, float64), arbitration id, flags, DLC, data length
_HEADER = struct.Struct("<dIBBB")
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_MAGIC_BYTE = bytes((_MAGIC,))
#: the six flags of a frame as booleans, per value of its flags byte (its two spare bits ignored)
_FLAG_BITS = tuple(tuple(bool(f & bit) for bit in (_EXT, _RTR, _ERR, _FD, _BRS, _ESI)) for f in range(64))
_SEND_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL
_MAX_PACKET = 1 << 16
#: send buffer asked for per connection (the kernel caps it at net.core.wmem_max)
SEND_BUFFER = 1 << 20
_SUN_PATH_MAX = 107
_LISTEN_BACKLOG = 128


def default_root() -> Path:
    """The folder that holds the channels when none is given."""
    env = os.environ.get("DYRAC_UNIXCAN_DIR")
    if env:
        return Path(env)
    return Path(tempfile.gettempdir()) / f"dyrac-unixcan-{os.getuid()}"


def channel_folder(channel: str, folder: str | os.PathLike[str] | None = None) -> Path:
    """The folder of ``channel`` (``ValueError`` for a name that is not one path component)."""
    if not isinstance(channel, str) or not channel or channel in (".", "..") or "/" in channel \
            or "\0" in channel or channel.startswith("."):
        raise ValueError(f"unixcan channel must be a plain name (no '/', not starting with '.'), "
                         f"got {channel!r}")
    return Path(folder) / channel if folder is not None else default_root() / channel


class _Frame(can.Message):
    """A received frame, its fields set directly (the 1 kHz path; a ``can.Message`` otherwise)."""

    __slots__ = ()

    def __init__(self) -> None:  # fields are set by the decoder
        pass


def encode_frames(messages: Any, stamp: float, fd: bool) -> bytes:
    """One packet holding ``messages``, each stamped ``stamp`` (s).

    :raises can.CanOperationError: a frame this bus cannot carry (CAN FD on a
        classic bus, more data than its kind allows, an id out of range).
    """
    parts: list[Any] = [_MAGIC_BYTE]
    add = parts.append
    pack = _HEADER.pack
    for msg in messages:
        data = msg.data
        n = len(data) if data is not None else 0
        is_fd = msg.is_fd
        if is_fd:
            if not fd:
                raise can.CanOperationError("CAN FD frame on a bus opened without fd=True")
            if n > 64:
                raise can.CanOperationError(f"CAN FD frame with {n} data bytes (at most 64)")
        elif n > 8:
            raise can.CanOperationError(f"classic CAN frame with {n} data bytes (at most 8)")
        aid = msg.arbitration_id
        ext = msg.is_extended_id
        err = msg.is_error_frame
        # an error frame's id is its error class (up to 29 bits, as SocketCAN reports it)
        if aid < 0 or aid > (0x1FFFFFFF if ext or err else 0x7FF):
            raise can.CanOperationError(f"arbitration id 0x{aid:X} out of range")
        flags = ((_EXT if ext else 0) | (_RTR if msg.is_remote_frame else 0) | (_ERR if err else 0)
                 | (_FD if is_fd else 0) | (_BRS if msg.bitrate_switch else 0)
                 | (_ESI if msg.error_state_indicator else 0))
        dlc = msg.dlc
        if dlc is None:
            dlc = n
        add(pack(stamp, aid, flags, 0 if dlc < 0 else (255 if dlc > 255 else dlc), n))
        if n:
            # bytes and bytearray join as they are; anything else python-can accepts as data, copied
            add(data if type(data) is bytearray or type(data) is bytes else bytes(data))
    return b"".join(parts)


#: a frame as it is queued: stamp (s), arbitration id, flags (``_EXT`` ...), DLC, data, is_rx
Record = tuple[float, int, int, int, bytes, bool]
#: a record's flags that a plain data frame with a standard id has none of
PLAIN = _EXT | _RTR | _ERR


def records(packet: bytes, is_rx: bool = True, accept: frozenset[int] | None = None) -> list[Record]:
    """The frames of one packet as records (``ValueError`` for a packet that is not one).

    ``accept``: only standard-id frames with these ids are returned (the others are
    checked, then left out: an exact id filter acting where the frames are taken).
    """
    if not packet or packet[0] != _MAGIC:
        raise ValueError("not a unixcan packet")
    out: list[Record] = []
    size = _HEADER.size
    unpack = _HEADER.unpack_from
    off, end = 1, len(packet)
    while off < end:
        if off + size > end:
            raise ValueError("truncated unixcan packet")
        ts, aid, flags, dlc, n = unpack(packet, off)
        off += size
        if off + n > end:
            raise ValueError("truncated unixcan packet")
        if accept is None or (aid in accept and not flags & _EXT):
            out.append((ts, aid, flags, dlc, packet[off:off + n], is_rx))
        off += n
    return out


def message(record: Record, channel: str) -> can.Message:
    """A record as the :class:`can.Message` python-can's users get."""
    ts, aid, flags, dlc, data, is_rx = record
    m = _new_frame(_Frame)  # no __init__ to run: every field is set here
    m.timestamp = ts
    m.arbitration_id = aid
    (m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd, m.bitrate_switch,
     m.error_state_indicator) = _FLAG_BITS[flags & 63]
    m.channel = channel
    m.is_rx = is_rx
    m.data = bytearray(data)
    m.dlc = dlc
    return m


def decode_frames(packet: bytes, channel: str, is_rx: bool = True,
                  accept: frozenset[int] | None = None) -> list[can.Message]:
    """The frames of one packet (``ValueError`` for a packet that is not one); ``accept`` as
    :func:`records`."""
    return [message(r, channel) for r in records(packet, is_rx, accept)]


_new_frame = object.__new__


def _stamp(r: Record) -> float:
    return r[0]


class UnixCanBus(can.BusABC):
    """A python-can bus whose frames reach every other bus of the same channel on this host.

    :param channel: the channel's name; buses (in any process of this user) that
        share it share a wire.
    :param fd: accept CAN FD frames.
    :param receive_own_messages: also receive the frames this bus sends (``is_rx`` false).
    :param folder: the folder holding the channels (default :func:`default_root`).
    :param clock: timestamp of sent frames, s (default :func:`time.time`).
    :param connect_timeout: s to wait for a member's listening queue when joining.
    """

    def __init__(self, channel: str = "dyrac", fd: bool = True, receive_own_messages: bool = False,
                 folder: str | os.PathLike[str] | None = None, clock: Callable[[], float] | None = None,
                 connect_timeout: float = 1.0, can_filters: Any = None, **kwargs: Any) -> None:
        kwargs.pop("bitrate", None)  # nothing to time: accepted as every bus accepts them
        kwargs.pop("data_bitrate", None)
        self._dir = channel_folder(channel, folder)
        self._channel_name = channel
        self.channel_info = f"unixcan channel {channel!r} ({self._dir})"
        self._fd = fd
        self._own = receive_own_messages
        self._clock = clock or time.time
        self._rx: deque[Record] = deque()
        self._accept: frozenset[int] | None = None
        self._conns: dict[int, socket.socket] = {}
        self._out: tuple[socket.socket, ...] = ()
        self._lock = threading.Lock()
        self._open = False
        self.tx_dropped = 0  #: frames not delivered to a receiver whose buffer was full
        self.rx_errors = 0  #: packets refused (not unixcan, truncated)
        self.unreachable = 0  #: members that did not take this bus's connection when it joined
        self.sent = 0  #: frames this bus put on the wire
        self._dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        name = f"{os.getpid()}-{secrets.token_hex(4)}"
        self._path = self._dir / name
        if len(os.fsencode(self._path)) > _SUN_PATH_MAX:
            raise can.CanInitializationError(
                f"unixcan: socket path {self._path} is longer than {_SUN_PATH_MAX} bytes "
                "(choose a shorter folder or channel name)")
        self._epoll = select.epoll()
        self._listener_fd = -1
        self._joined: select.epoll | None = None
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        try:
            with open(self._dir / ".lock", "a+b") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # one join at a time: one connection per pair
                self._listener.bind(str(self._path))
                self._listener.listen(_LISTEN_BACKLOG)
                self._listener.setblocking(False)
                self._listener_fd = self._listener.fileno()
                self._epoll.register(self._listener.fileno(), select.EPOLLIN)
                # the same listener alone: a send asks it (one cheap call) whether a member joined
                self._joined = select.epoll()
                self._joined.register(self._listener.fileno(), select.EPOLLIN)
                for entry in sorted(os.listdir(self._dir)):
                    if entry.startswith(".") or entry == name:
                        continue
                    self._join(self._dir / entry, connect_timeout)
        except OSError as exc:
            self._close_all()
            raise can.CanInitializationError(f"unixcan: cannot join channel {channel!r} in "
                                             f"{self._dir}: {exc}") from None
        self._open = True
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # -- membership ------------------------------------------------------------------
    def _join(self, path: Path, timeout: float) -> None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        s.settimeout(timeout)
        try:
            s.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            s.close()
            if path.is_socket():  # no one listens: the member's process is gone
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
            return
        except (TimeoutError, BlockingIOError, OSError) as exc:
            s.close()
            if isinstance(exc, (TimeoutError, BlockingIOError)) or exc.errno == errno.EAGAIN:
                self.unreachable += 1
                return
            if exc.errno in (errno.ENOTSOCK, errno.EPROTOTYPE, errno.ECONNREFUSED):
                return  # not a member's socket
            raise
        self._add(s)

    def _add(self, s: socket.socket) -> None:
        s.setblocking(False)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        except OSError:
            pass
        with self._lock:
            self._conns[s.fileno()] = s
            self._epoll.register(s.fileno(), select.EPOLLIN)
            self._out = tuple(self._conns.values())

    def _remove(self, s: socket.socket) -> None:
        with self._lock:
            fd = s.fileno()
            if self._conns.pop(fd, None) is None:
                return
            try:
                self._epoll.unregister(fd)
            except (OSError, ValueError):
                pass
            self._out = tuple(self._conns.values())
        s.close()

    def _take_new_members(self) -> None:
        while True:
            try:
                s, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._add(s)

    @property
    def members(self) -> int:
        """Other buses this one is connected to (after taking the ones that joined)."""
        self._take_new_members()
        return len(self._conns)

    # -- python-can's contract -------------------------------------------------------
    @property
    def protocol(self) -> can.CanProtocol:
        return can.CanProtocol.CAN_FD if self._fd else can.CanProtocol.CAN_20

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame to every other bus of the channel (a full receiver misses it)."""
        self.send_batch((msg,))

    def send_batch(self, messages: Any) -> None:
        """Send frames as one packet per receiver: each receiver gets all of them, in order, or none.

        Every frame is checked before anything is sent: a frame the bus cannot
        carry raises :class:`can.CanOperationError` and nothing goes out.
        """
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        messages = tuple(messages)
        if not messages:
            return
        stamp = self._clock()
        packet = encode_frames(messages, stamp, self._fd)
        if len(packet) > _MAX_PACKET:
            raise can.CanOperationError(f"batch of {len(messages)} frames is too large for one packet")
        if self._joined is not None and self._joined.poll(0):
            self._take_new_members()
        for s in self._out:
            try:
                s.send(packet, _SEND_FLAGS)
            except BlockingIOError:
                self.tx_dropped += len(messages)
            except OSError:  # the member left (EPIPE, ECONNRESET)
                self._remove(s)
        self.sent += len(messages)
        if self._own:
            self._queue(packet, False)

    def _decode(self, packet: bytes, is_rx: bool = True,
                accept: frozenset[int] | None = None) -> list[Record]:
        try:
            return records(packet, is_rx, accept)
        except ValueError:
            self.rx_errors += 1
            return []

    def _queue(self, packet: bytes, is_rx: bool = True) -> None:
        # the filters act as the packet is decoded: no frame is built to be dropped
        self._rx.extend(self._decode(packet, is_rx, self._accept))

    def _pump(self, timeout: float) -> bool:
        """Take the packets waiting (after waiting up to ``timeout`` s for one; -1: no limit).

        Returns whether a socket was ready (a packet, a new member or a member leaving).
        One sender ready: its next packet (the connection keeps its order; the rest is
        taken on the next call, the sockets are level-triggered). Several: everything
        they hold, queued in the order of the frames' stamps.
        """
        try:
            events = self._epoll.poll(timeout)
        except InterruptedError:
            return True
        if not events:
            return False
        conns = self._conns
        if len(events) == 1:
            fd = events[0][0]
            s = conns.get(fd)
            if s is None:
                if fd == self._listener_fd:
                    self._take_new_members()
                return True
            try:
                packet = s.recv(_MAX_PACKET)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                self._remove(s)
                return True
            if packet:
                self._queue(packet)
            else:  # the member closed its end
                self._remove(s)
            return True
        packets: list[bytes] = []
        for fd, _ev in events:
            s = conns.get(fd)
            if s is None:
                if fd == self._listener_fd:
                    self._take_new_members()
                continue
            while True:
                try:
                    packet = s.recv(_MAX_PACKET)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._remove(s)
                    break
                if not packet:
                    self._remove(s)
                    break
                packets.append(packet)
        if len(packets) == 1:
            self._queue(packets[0])
        elif packets:
            # frames from several senders: queued in the order they were sent (their stamps;
            # a sender's own frames keep their order, the sort is stable)
            accept = self._accept  # the filters act as each packet is decoded
            frames = [m for packet in packets for m in self._decode(packet, True, accept)]
            frames.sort(key=_stamp)
            self._rx.extend(frames)
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        r = self._take(timeout)
        if r is None:
            return None, False
        return message(r, self._channel_name), self._accept is not None

    def take_record(self, timeout: float | None = None) -> Record | None:
        """As :meth:`recv`, the frame as a :data:`Record` (no :class:`can.Message` built).

        For a receiver in this process that dispatches frames itself
        (:class:`~dyrac.hal.endpoint.Endpoint`); only while :attr:`records_exact` holds
        (no filters, or exact id filters only: nothing is left to python-can's
        software filtering, which sees messages).
        """
        return self._take(timeout)

    def as_message(self, record: Record) -> can.Message:
        """A record of this bus as the :class:`can.Message` :meth:`recv` gives."""
        return message(record, self._channel_name)

    @property
    def records_exact(self) -> bool:
        """:meth:`take_record` gives what :meth:`recv` would (its filters act before queueing)."""
        return self._filters is None or self._accept is not None

    def _take(self, timeout: float | None) -> Record | None:
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        rx = self._rx
        if rx:
            return rx.popleft()
        pump = self._pump
        if timeout == 0:
            while pump(0):  # what is waiting, until a frame passes the filters or nothing is left
                if rx:
                    return rx.popleft()
            return None
        # a wait returns at once for what is waiting already: no look without waiting first
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if deadline is None:
                pump(-1)
            else:
                remaining = deadline - time.monotonic()
                if not pump(remaining if remaining > 0 else 0) and remaining <= 0:
                    return None
            if rx:
                return rx.popleft()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As :meth:`can.BusABC.recv`; directly when no software filtering is left to do."""
        if self._filters is None or self._accept is not None:
            r = self._take(timeout)
            return None if r is None else message(r, self._channel_name)
        return super().recv(timeout)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # exact 11-bit id filters act before queueing (as the kernel's on socketcan);
        # anything else is left to BusABC's software filtering
        from .inproc import exact_ids

        self._accept = exact_ids(filters)

    def pending(self) -> int:
        """Frames taken off the sockets and waiting in this bus's queue."""
        return len(self._rx)

    def fileno(self) -> int:
        """A descriptor that is readable when a frame (or a new member) waits."""
        return self._epoll.fileno()

    def flush_tx_buffer(self) -> None:
        pass  # nothing is held back: every frame is in the receivers' queues once sent

    def _close_all(self) -> None:
        with self._lock:
            conns = list(self._conns.values())
            self._conns.clear()
            self._out = ()
        for s in conns:
            s.close()
        self._listener.close()
        try:
            self._path.unlink()
        except FileNotFoundError:
            pass
        self._epoll.close()
        if self._joined is not None:
            self._joined.close()

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._close_all()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        root = default_root()
        try:
            names = sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        except OSError:
            return []
        return [{"interface": INTERFACE, "channel": n} for n in names]
