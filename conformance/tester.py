"""The conformance tester's side of the bus: a master that drives one node cycle by cycle.

It knows the node only through the DBC and the bus (nothing of
:mod:`dyrac.sim_ecu`): it sends SYNC, set points and lifecycle requests as
the loop would, sends the malformed frames a fault would, and records what
the node sends back, stamped with the cycle (SYNC number) it arrived in.

Time is the SYNC tick. One :meth:`Tester.cycle`:

1. ``realtime``: sleep to the cycle's deadline (t0 + k * period);
2. SYNC(k) out, then the *answer window*: the node's state frames of this
   SYNC must all arrive within it. In lockstep over a bus the window lasts
   until they are all in, however long that takes, unless the node sent none
   of them for ``deadline`` s of wall time (it is then silent, and not waited
   for until it sends again: :meth:`Tester._await_answers`); with a ``pump``
   (nodes in the same process) it is the pump's call: what the node sent while
   it was serviced is all there is. In real time it is ``deadline`` s after SYNC;
3. this cycle's frames out (set points, injected frames, a due lifecycle
   request no faster than NODE_CTRL's GenMsgDelayTime, the master
   heartbeat), then whatever the node sends until the next SYNC.

Every figure the suite reports in cycles is bench time (cycles x period);
latencies of answers are wall time (microseconds).

Time without SYNC (:meth:`Tester.idle`): what SYNC supervision and the idle
heartbeat count is the node's own clock. Over a bus that is wall time: the
tester sends nothing and listens. With a *harness* (a simulated node in this
process) the tester owns that clock: one SYNC period passes on it per cycle,
and an idle period advances it in uneven steps of at most one period (as a
node's clock is read when its loop comes round), with no frame sent. Either
way the suite sees frames only, stamped by :meth:`Tester.now`.

Boot: ``power_on`` (a harness's, or a prompt to the person at the bench) is
called before the first cycle when the suite watches the boot; without one the
boot checks are reported as not run.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any, Callable

import can

from dyrac.dbc import Fault, MessageCodec, NodeCommand, NodeState, NodeTarget, Protocol
from dyrac.dbc.e2e import E2EStatus, crc16
from dyrac.hal.endpoint import Endpoint, Frame, RxFrame

NODES = ("actuator", "handle")


class NodeSilent(RuntimeError):
    """The node stopped answering SYNC altogether; the suite cannot go on."""


@dataclass(frozen=True)
class TesterSettings:
    __test__ = False  # not a pytest class
    clock: str = "lockstep"  #: "lockstep" or "realtime"
    #: real time: s after SYNC for the node's state frames (the answer window); lockstep over a
    #: bus: s without any of them before the node counts as silent
    deadline: float = 0.2
    max_delta: int = 2  #: E2E: the largest counter jump the node accepts (bus.max_delta_counter)
    silent_cycles: int = 25  #: cycles without any answer -> the node is gone, the suite stops
    #: s the node's timing without SYNC may be off in wall time (the node's and this tester's
    #: wake-ups, the bus): None = 0 with a harness (its clock is the node's), 2 periods in real
    #: time, 50 ms in lockstep over a bus; a kernel that is not real time needs seconds
    allowance: float | None = None
    boot_wait: float = 0.0  #: s to wait for the node's first frame after ``power_on`` (a bus)


class Tester:
    """Drive ``node`` ("actuator" or "handle") over ``bus`` with the DBC ``protocol``.

    :param pump: called after every batch the tester sends; nodes living in
        the same process are serviced there (lockstep, no threads). None
        for a node elsewhere (a process, a device).
    :param harness: a node in this process whose own clock the tester owns: it has
        ``pump()``, ``advance(seconds)`` (its clock, no frame), ``now()`` and ``power_on()``
        (its pump is then the tester's).
    :param power_on: called to start the node when the suite watches its boot (over a bus:
        tell the person at the bench, or start it); None (and no harness) = boot not watched.
    """

    __test__ = False  # not a pytest class

    def __init__(self, protocol: Protocol, bus: can.BusABC, node: str, settings: TesterSettings,
                 pump: Callable[[], None] | None = None, harness: Any = None,
                 power_on: Callable[[], None] | None = None) -> None:
        if node not in NODES:
            raise ValueError(f"node must be one of {NODES}")
        p = protocol
        self.protocol = p
        self.node = node
        self.settings = settings
        self.realtime = settings.clock == "realtime"
        self.harness = harness
        self.pump = harness.pump if harness is not None else pump
        self.power_on = harness.power_on if harness is not None else power_on
        self.period = p.SYNC.cycle_time_s or 0.001
        self.target = NodeTarget.ACTUATOR if node == "actuator" else NodeTarget.HANDLE
        self.other = NodeTarget.HANDLE if node == "actuator" else NodeTarget.ACTUATOR
        ep = self.ep = Endpoint(bus, settings.max_delta, "conformance")
        self.tx_sync = ep.transmitter(p.SYNC)
        self.tx_ctrl = ep.transmitter(p.NODE_CTRL)
        self.tx_master = ep.transmitter(p.MASTER_STATUS)
        if node == "actuator":
            self.status_codec, self.identity_codec = p.ACTUATOR_STATUS, p.ACTUATOR_IDENTITY
            self.state_codecs: tuple[MessageCodec, ...] = (p.JOINT_STATE, p.STIFF_STATE)
            self.tx_joint = ep.transmitter(p.JOINT_CMD)
            self.tx_stiff = ep.transmitter(p.STIFF_CMD)
        else:
            self.status_codec, self.identity_codec = p.HANDLE_STATUS, p.HANDLE_IDENTITY
            self.state_codecs = (p.HANDLE_STATE,)
            self.tx_torque = ep.transmitter(p.HANDLE_CMD)
        self.rx_status = ep.receiver(self.status_codec, self._on_status)
        self.rx_identity = ep.receiver(self.identity_codec, self._on_identity)
        self.rx_states = [ep.receiver(c, self._on_state) for c in self.state_codecs]
        #: the SyncCycle of every state frame of the first state message that passed its CRC,
        #: fresh or not, in arrival order (which SYNCs the node answered)
        self.answered_cycles: list[int] = []
        self._watch_cycles(self.rx_states[0])
        ep.install_filters()
        self._ctrl_gap = max(1, math.ceil((p.NODE_CTRL.min_interval_s or self.period) / self.period - 1e-9))
        self._status_every = max(1, round((p.MASTER_STATUS.cycle_time_s or 0.01) / self.period))

        # what is fed every cycle
        self.feeding = True  #: send valid set points every cycle
        self.q = 0.0  #: rad, joint set point
        self.k_set = 10.0  #: N m/rad
        self.b_set = 0.5  #: N m s/rad
        self.tau = 0.0  #: N m, handle torque
        self.extra: list[can.Message] = []  #: injected frames of the next cycle (sent once)
        #: added to the cycle every SYNC and SYNC-bound frame carries (a master whose count jumps)
        self.cycle_offset = 0
        self._requests: list[tuple[int, int]] = []
        self._last_ctrl = -(10**9)

        # what was seen
        self.k = 0  #: the next cycle to run
        self.ctrl_sent: list[tuple[int, int, int]] = []  #: (cycle, target, command)
        self.status_log: list[tuple[int, float, NodeState | int, Fault]] = []  #: (cycle, wall, state, faults)
        self.identity_log: list[tuple[int, tuple]] = []
        self.latency: list[float | None] = []  #: per cycle: s from SYNC to the last state frame, None = missed
        self.late_frames = 0  #: state frames that came outside any answer window
        self.history: list[tuple[float, ...]] = []  #: per cycle, the observable (see :meth:`observable`)
        self.heard: list[tuple[str, float, int]] = []  #: ("status" / "identity", :meth:`now`, cycle)
        self.last_sync_at = 0.0  #: :meth:`now` when the last SYNC went out
        self.idle_time = 0.0  #: s let pass without SYNC (:meth:`idle`)
        self._in_window = False
        self._fresh: set[int] = set()
        self._t_sync = 0.0
        self._t_last = 0.0
        self._t0 = 0.0
        self._silent = 0
        self._deaf = False  #: lockstep over a bus: the node stopped sending its state frames
        self._deaf_at = 0  #: its state frames received when it was found silent
        self.started = False

    def _watch_cycles(self, rx: RxFrame) -> None:
        check = rx._check
        log = self.answered_cycles

        def watched(data: bytes | bytearray) -> E2EStatus:
            status = check(data)
            if status != E2EStatus.ERROR:
                log.append(data[3] | (data[4] << 8))
            return status

        rx._check = watched

    # -- receive handlers ------------------------------------------------------------
    def _on_state(self, rx: RxFrame) -> None:
        if self._in_window:
            self._fresh.add(rx.codec.frame_id)
            self._t_last = time.perf_counter()
        else:
            self.late_frames += 1

    def _on_status(self, rx: RxFrame) -> None:
        state, faults = rx.values
        try:
            st: NodeState | int = NodeState(state)
        except ValueError:
            st = int(state)
        now = self.now()
        self.status_log.append((self.k, now, st, Fault(int(faults))))
        self.heard.append(("status", now, self.k))

    def _on_identity(self, rx: RxFrame) -> None:
        self.identity_log.append((self.k, rx.values))
        self.heard.append(("identity", self.now(), self.k))

    # -- time ------------------------------------------------------------------------
    def now(self) -> float:
        """s: the harness's clock (the node's own), else this process's monotonic clock."""
        return self.harness.now() if self.harness is not None else time.perf_counter()

    @property
    def allowance(self) -> float:
        """s the time of a frame between SYNCs may be off here (see ``TesterSettings.allowance``)."""
        a = self.settings.allowance
        if a is not None:
            return a
        if self.harness is not None:
            return 0.0
        return 2 * self.period if self.realtime else 0.05

    #: s, the steps an idle harness clock advances by, in turn (uneven, none longer than 1 ms)
    IDLE_STEPS = (0.0007, 0.0004, 0.0010, 0.0006, 0.0009, 0.0003, 0.0008, 0.0005)

    def idle(self, seconds: float) -> None:
        """Let ``seconds`` pass on the node's clock without SYNC or any other frame; what the
        node sends meanwhile is recorded as ever (stamped by :meth:`now`)."""
        ep = self.ep
        start = self.now()
        end = start + seconds
        if self.harness is not None:
            i = 0
            while (left := end - self.harness.now()) > 1e-12:
                self.harness.advance(min(self.IDLE_STEPS[i % len(self.IDLE_STEPS)], left))
                ep.poll(0.0)
                i += 1
        else:
            while (left := end - time.perf_counter()) > 0:
                ep.poll(min(left, 0.01))
        took = self.now() - start
        self.idle_time += took
        if self.realtime:
            self._t0 += took  # the SYNC schedule goes on from here, no burst to catch up

    def await_boot(self) -> bool:
        """After ``power_on``: wait (over a bus up to ``boot_wait`` s) until the node's first status
        or identity frame came; True if one did."""
        ep = self.ep
        n = len(self.heard)
        if self.harness is not None:
            self.harness.pump()
            ep.poll(0.0)
            return len(self.heard) > n
        end = time.perf_counter() + self.settings.boot_wait
        while len(self.heard) == n and (left := end - time.perf_counter()) > 0:
            ep.poll(min(left, 0.05))
        return len(self.heard) > n

    # -- what the node says ----------------------------------------------------------
    @property
    def state(self) -> NodeState | int | None:
        return self.status_log[-1][2] if self.status_log else None

    @property
    def faults(self) -> Fault:
        return self.status_log[-1][3] if self.status_log else Fault(0)

    def observable(self) -> tuple[float, ...]:
        """What shows whether a set point was applied: (MotorPos, K) or (Torque,)."""
        if self.node == "actuator":
            return (self.rx_states[0].values[0], self.rx_states[1].values[0])
        return (self.rx_states[0].values[2],)

    # -- frames ----------------------------------------------------------------------
    def setpoint_codecs(self) -> tuple[MessageCodec, ...]:
        p = self.protocol
        return (p.JOINT_CMD, p.STIFF_CMD) if self.node == "actuator" else (p.HANDLE_CMD,)

    def stream(self, codec: MessageCodec):
        """The tester's own transmitter of a set-point message (its counter is the valid stream)."""
        if codec is self.protocol.JOINT_CMD:
            return self.tx_joint
        if codec is self.protocol.STIFF_CMD:
            return self.tx_stiff
        return self.tx_torque

    def valid_setpoints(self) -> list[can.Message]:
        if self.node == "actuator":
            return [self.tx_joint.message(self.q), self.tx_stiff.message(self.k_set, self.b_set)]
        return [self.tx_torque.message(self.tau)]

    def raw_frame(self, codec: MessageCodec, counter: int, values: tuple[float, ...], *, bad_crc: bool = False,
                  data_id: int | None = None, extra_bytes: int = 0, cycle: int | None = None) -> can.Message:
        """A frame of ``codec`` built by hand: raw values not clamped to the DBC range, and the
        E2E faults a wire can show (a CRC that does not match, another message's data id,
        a wrong length with a matching CRC). A SYNC-bound frame carries ``cycle`` (default:
        the cycle it goes out in, the next one run: fresh, so only its own defect is judged)."""
        raws = []
        if codec.fresh:
            raws.append(((self.k if cycle is None else cycle) + self.cycle_offset) & 0xFFFF)
        for v, s in zip(values, codec.signals):
            raws.append(round((v - s.offset) / s.scale))
        body = struct.pack("<" + codec.struct_format[2:], counter & 0xFF, *raws) + bytes(extra_bytes)
        did = (codec.data_id if data_id is None else data_id).to_bytes(2, "little")
        crc = crc16(body, did)
        if bad_crc:
            crc ^= 0x5A5A
        return Frame(codec.frame_id, bytes((crc & 0xFF, crc >> 8)) + body, codec.is_fd, codec.brs)

    def new_counters(self, jump: int) -> None:
        """Move the counter of every message this tester sends by ``jump``: from here on it is a
        new master, whose sequences are not the ones the node heard."""
        for tx in self.ep.transmitters():
            tx.counter = (tx.counter + jump) & 0xFF

    def request(self, command: NodeCommand, target: NodeTarget | None = None) -> None:
        """Queue a lifecycle request for this node (or ``target``)."""
        self._requests.append((int(self.target if target is None else target), int(command)))

    # -- the cycle -------------------------------------------------------------------
    def start(self) -> None:
        self._t0 = time.perf_counter()
        self.started = True

    def cycle(self) -> None:
        if not self.started:
            self.start()
        k = self.k
        ep = self.ep
        if self.harness is not None:
            self.harness.advance(self.period)  # one SYNC period on the node's clock
        if self.realtime:
            deadline = self._t0 + k * self.period
            remaining = deadline - time.perf_counter()
            if remaining > 0.0003:
                time.sleep(remaining - 0.0002)
            while time.perf_counter() < deadline:
                pass
        self._fresh.clear()
        self._in_window = True
        before = [rx.received for rx in self.rx_states]
        self._t_sync = time.perf_counter()
        self.last_sync_at = self.now()
        c = k + self.cycle_offset
        ep.set_cycle(c)  # set points of this cycle carry it; only states carrying it are fresh
        ep.send((self.tx_sync.message(c & 0xFFFFFFFF),))
        want = len(self.rx_states)
        if self.pump is not None:
            self.pump()
            ep.poll(0.0)
        elif self.realtime:
            end = self._t_sync + self.settings.deadline
            ep.poll(0.0)
            while len(self._fresh) < want:
                remaining = end - time.perf_counter()
                if remaining <= 0:
                    break
                ep.poll(remaining)
        else:
            self._await_answers(before)
        self._in_window = False
        answered = len(self._fresh) == want
        self.latency.append(self._t_last - self._t_sync if answered else None)
        self._silent = 0 if self._fresh else self._silent + 1

        out: list[can.Message] = []
        if self.feeding:
            out += self.valid_setpoints()
        out += self.extra
        self.extra = []
        if self._requests and k - self._last_ctrl >= self._ctrl_gap:
            target, command = self._requests.pop(0)
            out.append(self.tx_ctrl.message(target, command))
            self.ctrl_sent.append((k, target, command))
            self._last_ctrl = k
        if k % self._status_every == 0:
            out.append(self.tx_master.message(int(NodeState.ENABLED), 0))
        ep.send(out)
        if self.pump is not None:
            self.pump()
            ep.poll(0.0)
        elif self.realtime:
            end = self._t0 + (k + 1) * self.period - 0.0002
            while True:
                remaining = end - time.perf_counter()
                if remaining <= 0:
                    break
                ep.poll(remaining)
        else:
            ep.poll(0.0)
        self.history.append(self.observable())
        self.k = k + 1
        if self._silent >= self.settings.silent_cycles:
            raise NodeSilent(f"the {self.node} sent no state frame within the answer window for "
                             f"{self._silent} SYNC periods ({self.late_frames} came late)")

    def corrupt_sync_cycle(self) -> int:
        """A cycle whose SYNC has a bad CRC (a corrupted tick): nothing else is sent in it and
        no answer is awaited (a node must not answer it). Returns the cycle it carried."""
        if not self.started:
            self.start()
        k = self.k + self.cycle_offset
        self.ep.set_cycle(k)
        msg = self.tx_sync.message(k & 0xFFFFFFFF)
        data = bytearray(msg.data)
        data[0] ^= 0x5A
        self.ep.send((Frame(msg.arbitration_id, bytes(data), msg.is_fd, msg.bitrate_switch),))
        if self.pump is not None:
            self.pump()
        self.ep.poll(0.0)
        self.history.append(self.observable())
        self.k += 1
        return k

    def _await_answers(self, before: list[int]) -> None:
        """Lockstep over a bus: the window lasts until a frame of each state message has come.

        No deadline (what the suite sees never depends on the machine's load): a frame
        counts when it arrives, valid or refused. A node that sends none of its state
        frames for ``deadline`` s of wall time is silent: later windows do not wait for
        it until one of its state frames arrives again.
        """
        ep = self.ep
        heard = sum(before)
        if self._deaf and heard != self._deaf_at:
            self._deaf = False
        quiet_since = time.perf_counter()
        ep.poll(0.0)
        while not self._deaf and any(rx.received == n for rx, n in zip(self.rx_states, before)):
            now = time.perf_counter()
            got = sum(rx.received for rx in self.rx_states)
            if got != heard:
                heard, quiet_since = got, now
            left = quiet_since + self.settings.deadline - now
            if left <= 0:
                self._deaf, self._deaf_at = True, got
                break
            ep.poll(min(left, 0.05))

    def run(self, cycles: int) -> None:
        for _ in range(cycles):
            self.cycle()

    def ctrl_cycle_of_last(self) -> int:
        """Cycle in which the last lifecycle request went out."""
        return self.ctrl_sent[-1][0] if self.ctrl_sent else -1

    def flush_requests(self, max_cycles: int = 50) -> None:
        """Cycle until every queued request went out."""
        n = 0
        while self._requests and n < max_cycles:
            self.cycle()
            n += 1

    def wait_for(self, pred: Callable[[], bool], max_cycles: int) -> int | None:
        """Cycle until ``pred()``; returns the cycles it took (0 = already), None if it never held."""
        for n in range(max_cycles + 1):
            if pred():
                return n
            if n < max_cycles:
                self.cycle()
        return None

    def e2e_refused(self) -> dict[str, int]:
        """Frames of the node this tester refused (CRC, length, counter), per status name."""
        bad = (E2EStatus.ERROR, E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE)
        out: dict[str, int] = {}
        for rx in [self.rx_status, self.rx_identity, *self.rx_states]:
            for s in bad:
                if rx.e2e.counts[s]:
                    out[f"{rx.codec.name} {s.name}"] = rx.e2e.counts[s]
        return out
