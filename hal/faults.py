"""Fault injection: a python-can bus wrapper between a node and its bus.

:class:`FaultyBus` wraps any :class:`can.BusABC`. Frames a node *sends*
through it meet the active :class:`FaultRule`s (by frame id and bench-time
window); frames it receives pass unchanged. :class:`Babbler` is a node of
its own that floods the bus.

Grammar of a fault spec (``dyrac sim --fault SPEC``, repeatable)::

    KIND:TARGET[@T0[-T1]][,key=value]...

    KIND    drop | delay | dup | reorder | flip | freeze | masquerade | babble
    TARGET  a message name (JOINT_CMD), an id (0x100), or * (every id)
    T0-T1   the window in bench seconds (T0 alone: from T0 on; none: always)

    keys    every=N     act on every N-th matching frame only (default 1)
            node=NAME   where the wrapper sits: loop, actuator, handle
                        (default: the node that sends TARGET, per the DBC)
            ms=X        delay: hold frames X ms (default 2)
            bit=N       flip: payload bit to flip (default: a different bit each time)
            as=NAME     masquerade: send the frame under this message's id
            rate=N      babble: frames per cycle (default 20, at most 100); TARGET is
                        the id (any 11-bit id; every other kind needs a DBC message)

    Refused (one line): numbers that do not parse, NaN, inf (a window may end
    at inf: for ever), a key given twice, an id that is not a message of the
    DBC, a node= that never sends TARGET, masquerade as its own id, a bit
    outside the frame, a delay above 10 s.

    drop        the frame is lost
    delay       the frame goes out ms later (after frames sent meanwhile)
    dup         the frame goes out twice
    reorder     the frame goes out after the next frame this node sends
    flip        one bit of the frame is inverted (corruption)
    freeze      the frame's payload is replaced by the first one of the window
                (a stuck sender replaying its last frame: same counter)
    masquerade  the frame goes out under another id (wrong data id)
    babble      a babbling node sends rate frames per cycle of TARGET's id
                with garbage payloads

Examples: ``drop:JOINT_CMD@1.0-1.2`` (a set-point blackout),
``flip:HANDLE_STATE@0.5-2,every=10``, ``delay:JOINT_STATE@1-2,ms=3``,
``freeze:STIFF_CMD@1.5-1.6``, ``masquerade:JOINT_CMD@1-1.1,as=STIFF_CMD``,
``babble:0x050@2-2.2,rate=50``.
"""

from __future__ import annotations

import heapq
import itertools
import random
from dataclasses import dataclass, field
from typing import Any, Callable

import can

from dyrac.dbc import Protocol

from .events import SafetyLog

KINDS = ("drop", "delay", "dup", "reorder", "flip", "freeze", "masquerade", "babble")
NODES = ("loop", "actuator", "handle")
_SENDER_NODE = {"MASTER": "loop", "ACTUATOR": "actuator", "HANDLE": "handle"}


class FaultSpecError(ValueError):
    """A fault spec that does not parse (one-line message)."""


@dataclass
class FaultRule:
    kind: str
    frame_id: int | None  #: None: every id
    t0: float
    t1: float
    node: str
    every: int = 1
    delay: float = 0.002
    bit: int | None = None
    as_id: int | None = None
    rate: int = 20
    spec: str = ""
    injected: int = 0  #: frames this rule acted on
    _seen: int = 0
    _frozen: bytes | None = None
    _active: bool = False

    def matches(self, frame_id: int, t: float) -> bool:
        return (self.frame_id is None or self.frame_id == frame_id) and self.t0 <= t < self.t1


#: the most frames a babbler sends per cycle (no bus carries more in a 1 ms cycle)
MAX_BABBLE_RATE = 100
#: the longest delay, ms (longer is a drop: the receivers' timeouts have long fired)
MAX_DELAY_MS = 10_000.0


def _number(text: str, what: str, spec: str, infinite: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {what} must be a number, got {text!r}") from None
    if value != value or (value in (float("inf"), float("-inf")) and not infinite):
        raise FaultSpecError(f"fault {spec!r}: {what} must be a finite number, got {text!r}")
    return value


def _integer(text: str, what: str, spec: str, lo: int, hi: int) -> int:
    try:
        value = int(text.strip(), 0)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {what} must be an integer, got {text!r}") from None
    if not lo <= value <= hi:
        raise FaultSpecError(f"fault {spec!r}: {what} must be {lo}..{hi}, got {value}")
    return value


def parse_fault(spec: str, protocol: Protocol) -> FaultRule:
    """Parse one spec of the grammar above against the protocol's messages."""
    head, *opts = spec.strip().split(",")
    kind, sep, rest = head.partition(":")
    if not sep or kind not in KINDS:
        raise FaultSpecError(f"fault {spec!r}: must start with one of {', '.join(KINDS)} and ':'")
    target, _, window = rest.partition("@")
    by_name = {m.name: m for m in protocol.messages}

    def frame_id_of(text: str, any_id: bool = False) -> int:
        if text in by_name:
            return by_name[text].frame_id
        try:
            value = int(text, 0)
        except ValueError:
            raise FaultSpecError(f"fault {spec!r}: unknown message {text!r}") from None
        if not 0 <= value <= 0x7FF:
            raise FaultSpecError(f"fault {spec!r}: id {text} is not an 11-bit id")
        if value not in protocol.by_id and not any_id:
            raise FaultSpecError(f"fault {spec!r}: id {text} is not a message of "
                                 f"{protocol.path.name} (no node sends it)")
        return value

    frame_id = None if target == "*" else frame_id_of(target, any_id=kind == "babble")
    if kind == "babble" and frame_id is None:
        raise FaultSpecError(f"fault {spec!r}: babble needs one id")
    t0, t1 = 0.0, float("inf")
    if window:
        a, dash, b = window.partition("-")
        t0 = _number(a, "the window start", spec)
        if dash:
            t1 = _number(b, "the window end", spec, infinite=True)
        if not 0 <= t0 < t1:
            raise FaultSpecError(f"fault {spec!r}: the window must be 0 <= T0 < T1")
    codec = protocol.by_id.get(frame_id) if frame_id is not None else None
    node = _SENDER_NODE.get(codec.senders[0], "loop") if codec is not None and codec.senders else "loop"
    rule = FaultRule(kind=kind, frame_id=frame_id, t0=t0, t1=t1, node=node, spec=spec.strip())
    seen: set[str] = set()
    for opt in opts:
        key, eq, value = opt.partition("=")
        key = key.strip()
        if not eq:
            raise FaultSpecError(f"fault {spec!r}: option {opt!r} must be key=value")
        if key in seen:
            raise FaultSpecError(f"fault {spec!r}: option {key!r} given twice")
        seen.add(key)
        if key == "every":
            rule.every = _integer(value, "every", spec, 1, 1_000_000)
        elif key == "node":
            if value not in NODES:
                raise FaultSpecError(f"fault {spec!r}: node must be one of {', '.join(NODES)}")
            rule.node = value
        elif key == "ms" and kind == "delay":
            ms = _number(value, "ms", spec)
            if not 0 < ms <= MAX_DELAY_MS:
                raise FaultSpecError(f"fault {spec!r}: ms must be > 0 and <= {MAX_DELAY_MS:g}")
            rule.delay = ms / 1000.0
        elif key == "bit" and kind == "flip":
            bits = 8 * codec.length if codec is not None else 8 * 64
            rule.bit = _integer(value, "bit", spec, 0, bits - 1)
        elif key == "as" and kind == "masquerade":
            rule.as_id = frame_id_of(value)
            if rule.as_id == frame_id:
                raise FaultSpecError(f"fault {spec!r}: as= names the frame's own id (never acts)")
        elif key == "rate" and kind == "babble":
            rule.rate = _integer(value, "rate", spec, 1, MAX_BABBLE_RATE)
        else:
            raise FaultSpecError(f"fault {spec!r}: unknown option {key!r} for {kind}")
    if kind == "masquerade" and rule.as_id is None:
        raise FaultSpecError(f"fault {spec!r}: masquerade needs as=MESSAGE")
    if codec is not None and kind != "babble" and codec.senders:
        senders = [_SENDER_NODE.get(n, n) for n in codec.senders]
        if rule.node not in senders:
            raise FaultSpecError(f"fault {spec!r}: {codec.name} is sent by {', '.join(senders)}, "
                                 f"never by {rule.node}: the fault would never act")
    return rule


def _copy(msg: can.Message, data: bytes | None = None, frame_id: int | None = None) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id if frame_id is None else frame_id,
                       data=bytes(msg.data) if data is None else data, is_extended_id=False,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


class FaultyBus(can.BusABC):
    """``inner`` with ``rules`` applied to every frame sent through it.

    :param clock: bench time in s (the rules' windows are in bench time).
    :param log: receives a ``fault_injected`` event when a rule starts acting.
    :param track: keep every frame a rule made (corrupted, duplicated, frozen,
        masqueraded) in ``produced``, so a test can check none was applied.
    """

    def __init__(self, inner: can.BusABC, rules: list[FaultRule], clock: Callable[[], float],
                 node: str, log: SafetyLog | None = None, track: bool = False) -> None:
        self.inner = inner
        self.produced: list[can.Message] | None = [] if track else None
        self.rules = rules
        self.clock = clock
        self.node = node
        self.log = log
        self.channel_info = f"faults on {inner.channel_info}"
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._held: can.Message | None = None
        self._order = itertools.count()
        self._flip_bit = itertools.count()
        super().__init__(channel=getattr(inner, "channel", ""))

    @property
    def protocol(self) -> can.CanProtocol:
        return self.inner.protocol

    def _release_due(self, t: float) -> None:
        d = self._delayed
        while d and d[0][0] <= t:
            self.inner.send(heapq.heappop(d)[2])

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t = self.clock()
        self._release_due(t)
        out = [msg]
        for rule in self.rules:
            if rule.kind == "babble" or not rule.matches(msg.arbitration_id, t):
                if rule._active and t >= rule.t1:
                    rule._active = False
                continue
            rule._seen += 1
            if rule.kind == "freeze" and rule._frozen is None:
                rule._frozen = bytes(msg.data)  # the first frame of the window goes out as it is
                continue
            if (rule._seen - 1) % rule.every:
                continue
            rule.injected += 1
            if not rule._active:
                rule._active = True
                if self.log is not None:
                    self.log.add("fault_injected", self.node, rule.spec, t)
            out = self._apply(rule, out, t)
        if self._held is not None and out:
            held, self._held = self._held, None
            out = out + [held]
        for m in out:
            self.inner.send(m, timeout)

    def _apply(self, rule: FaultRule, out: list[can.Message], t: float) -> list[can.Message]:
        res: list[can.Message] = []
        for m in out:
            kind = rule.kind
            if kind == "drop":
                continue
            if kind == "delay":
                heapq.heappush(self._delayed, (t + rule.delay, next(self._order), m))
                continue
            if kind == "dup":
                res += [m, self._made(_copy(m))]
            elif kind == "reorder":
                if self._held is None:
                    self._held = m
                else:
                    res.append(m)
            elif kind == "flip":
                data = bytearray(m.data)
                nbits = len(data) * 8
                bit = (rule.bit if rule.bit is not None else next(self._flip_bit)) % nbits
                data[bit // 8] ^= 1 << (bit % 8)
                res.append(self._made(_copy(m, bytes(data))))
            elif kind == "freeze":
                res.append(self._made(_copy(m, rule._frozen)))
            elif kind == "masquerade":
                res.append(self._made(_copy(m, frame_id=rule.as_id)))
            else:
                res.append(m)
        return res

    def _made(self, msg: can.Message) -> can.Message:
        if self.produced is not None:
            self.produced.append(msg)
        return msg

    def flush(self) -> None:
        """Send every delayed or held frame now."""
        self._release_due(float("inf"))
        if self._held is not None:
            held, self._held = self._held, None
            self.inner.send(held)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self._release_due(self.clock())
        return self.inner.recv(timeout)

    def set_filters(self, filters: Any = None) -> None:
        self.inner.set_filters(filters)

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


class Babbler:
    """A babbling node: floods the bus with garbage frames of one id in a window."""

    def __init__(self, bus: can.BusABC, rule: FaultRule, clock: Callable[[], float],
                 log: SafetyLog | None = None, seed: int = 0) -> None:
        self.bus = bus
        self.rule = rule
        self.clock = clock
        self.log = log
        self._rng = random.Random(seed)

    def tick(self) -> None:
        """Called once per cycle: babble if in the window."""
        r = self.rule
        t = self.clock()
        if not r.t0 <= t < r.t1 or r.frame_id is None:  # a babble rule always names its id
            return
        if not r._active:
            r._active = True
            if self.log is not None:
                self.log.add("fault_injected", "babbler", r.spec, t)
        for _ in range(r.rate):
            data = bytes(self._rng.getrandbits(8) for _ in range(8))
            self.bus.send(can.Message(arbitration_id=r.frame_id, data=data, is_extended_id=False,
                                      is_fd=True, bitrate_switch=True))
            r.injected += 1


@dataclass
class FaultPlan:
    """Parsed ``--fault`` specs, grouped by where they act."""

    rules: list[FaultRule] = field(default_factory=list)

    @classmethod
    def parse(cls, specs: list[str] | tuple[str, ...], protocol: Protocol) -> "FaultPlan":
        return cls([parse_fault(s, protocol) for s in specs])

    def for_node(self, node: str) -> list[FaultRule]:
        return [r for r in self.rules if r.node == node and r.kind != "babble"]

    def babblers(self) -> list[FaultRule]:
        return [r for r in self.rules if r.kind == "babble"]

    def summary(self) -> list[dict[str, object]]:
        return [{"spec": r.spec, "node": r.node, "injected": r.injected} for r in self.rules]
