"""The checks: what the loop relies on a node to do, each judged over the bus.

Every check drives the node through :class:`~dyrac.conformance.tester.Tester`
and judges only what comes back on the bus: the node's status frames (state,
faults), its identity frame and its own state frames (``JOINT_STATE`` /
``STIFF_STATE`` of the actuator, ``HANDLE_STATE`` of the handle). Whether a
frame was *applied* is seen in those: the actuator's ``MotorPos`` (or ``K``)
moves toward the set point, the handle's applied ``Torque`` takes the command.
Each such check is compared with a *control*: the same change sent in a valid
frame, whose effect (``response`` cycles until it shows, its size) is measured
first on the same node, so the suite does not assume the node's dynamics.

Tolerances (stated, and printed with each figure):

* an applied-looking deviation is one larger than 10 % of the control's
  over the same number of cycles (and larger than :data:`NOISE`);
* a status frame on a state change must arrive within 1 SYNC period of the
  request (2 in real time: the request and the answer each cross the bus);
* the status cycle: mean interval within +-10 % of the DBC's
  ``GenMsgCycleTime``, none longer than 1.5 times it plus one period;
* the watchdog: FAULT (``SETPOINT_TIMEOUT``) no later than the timeout plus
  one SYNC period after the last valid set point (two in real time);
* answers to SYNC: every one within the answer window in lockstep; in real
  time at least 99.9 % within the deadline and never three in a row missed
  (the loop halts on three);
* the actuator's safe state: the joint moves less than 0.01 rad from where it
  was, and ``K`` comes down to the safe stiffness (+5 %) within 0.5 s; the
  handle's: applied torque below 0.001 N m from the first cycle after FAULT;
* without SYNC (times on the node's own clock from the last SYNC, each upper
  bound widened by the slack, :attr:`Tester.allowance`: 0 with a simulated
  clock, 2 periods in real time, 50 ms in lockstep over a bus, or as stated;
  the lower ones by at most a period, as load only delays):
  SYNC supervision's FAULT (``SYNC_LOST``) and the first idle heartbeat from
  the SYNC timeout to one period after it; the heartbeats' mean interval within
  +-2 % of the status cycle time (plus twice the allowance over the run), none
  longer than 1.5 times it plus one period;
* the boot (when the suite watches it): the identity frame exactly once before
  the first status frame; DISABLED within 100 periods of the first SYNC with
  no request; set points sent from the first SYNC moving nothing (as READY's).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import can
import numpy as np

from dyrac.dbc import Fault, NodeCommand, NodeState, NodeTarget
from dyrac.dbc.e2e import MAX_ANOMALIES, WINDOW

from .tester import NodeSilent, Tester

NOISE = {"actuator": 2e-4, "handle": 2e-3}  #: rad / N m: smaller deviations are noise
APPLIED_FRACTION = 0.10

#: the node-state table every node must implement: (state, command) -> new state
ALLOWED = {
    (NodeState.DISABLED, NodeCommand.CONFIGURE): NodeState.READY,
    (NodeState.READY, NodeCommand.ENABLE): NodeState.ENABLED,
    (NodeState.READY, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.ENABLED, NodeCommand.DISABLE): NodeState.DISABLED,
    (NodeState.FAULT, NodeCommand.FAULT_RESET): NodeState.DISABLED,
}
TABLE_STATES = (NodeState.DISABLED, NodeState.READY, NodeState.ENABLED, NodeState.FAULT)
TABLE_COMMANDS = (NodeCommand.CONFIGURE, NodeCommand.ENABLE, NodeCommand.DISABLE,
                  NodeCommand.FAULT_RESET, NodeCommand.NONE, NodeCommand.IDENTIFY)


#: how late the freshness check's set points are: a whole 8-bit counter period, so their
#: counters run in sequence and only the SYNC cycle they carry tells them from fresh ones
LATE_CYCLES = 256


@dataclass(frozen=True)
class SuiteSettings:
    watchdog_timeout: float = 0.010  #: s, the node's stated set-point timeout
    safe_stiffness: float = 10.0  #: N m/rad, the actuator's stated safe (soft) stiffness
    step: float = 0.2  #: rad, joint set-point step of the actuator's checks
    torque: float = 0.5  #: N m, handle torque of the handle's checks
    stiff: float = 100.0  #: N m/rad, the stiffness the safe-state check starts from
    damp: float = 0.8  #: N m s/rad, the damping the safe-state check starts from
    safe_damping: float = 0.5  #: N m s/rad, the actuator's safe damping (the envelope's)
    sync_timeout: float = 0.010  #: s, the node's stated SYNC timeout (NODE-SYNC-3, NODE-ST-4)


@dataclass
class CheckResult:
    name: str  #: "group: what"
    passed: bool
    figure: str  #: the measured figure(s), with the tolerance
    detail: str = ""  #: why it failed
    seconds: float = 0.0  #: wall time the check took
    reqs: tuple[str, ...] = ()  #: the requirement ids it verifies (dbc/dyrac.requirements.toml)
    skipped: bool = False  #: not run (``figure`` says why and how to run it); never passed
    #: "MUST", or "SHOULD": a check of a recommendation, whose failure is a warning (WARN): the
    #: node still conforms
    level: str = "MUST"

    @property
    def verdict(self) -> str:
        if self.skipped:
            return "SKIP"
        if self.passed:
            return "PASS"
        return "WARN" if self.level == "SHOULD" else "FAIL"

    @property
    def warning(self) -> bool:
        """A SHOULD check that failed: reported, and the node still conforms."""
        return self.verdict == "WARN"

    @property
    def group(self) -> str:
        return self.name.split(":", 1)[0]


def _answered(t: Tester, cycle: int) -> bool:
    """Whether the node answered the SYNC of ``cycle`` lately (its last 40 answers)."""
    return cycle in t.answered_cycles[-40:]


class SetupFailed(RuntimeError):
    """The node could not be brought where a check starts from (itself a failure)."""


@dataclass
class Suite:
    tester: Tester
    settings: SuiteSettings = field(default_factory=SuiteSettings)
    results: list[CheckResult] = field(default_factory=list)

    # -- plumbing --------------------------------------------------------------------
    @property
    def t(self) -> Tester:
        return self.tester

    @property
    def period(self) -> float:
        return self.t.period

    def _slack(self) -> int:
        """SYNC periods a reply may take beyond its own (1 lockstep, 2 real time)."""
        return 2 if self.t.realtime else 1

    def add(self, name: str, passed: bool, figure: str, detail: str = "", t0: float = 0.0,
            reqs: tuple[str, ...] = (), level: str = "MUST") -> None:
        self.results.append(CheckResult(name, bool(passed), figure, "" if passed else detail,
                                        time.perf_counter() - t0 if t0 else 0.0, tuple(reqs), level=level))

    def skip(self, name: str, why: str, reqs: tuple[str, ...]) -> None:
        """A check not run here: reported as such (``why``), neither passed nor failed."""
        self.results.append(CheckResult(name, False, f"skipped: {why}", "", 0.0, tuple(reqs), skipped=True))

    def check(self, name: str, fn: Callable[[], tuple[bool, str, str]], reqs: tuple[str, ...],
              level: str = "MUST") -> None:
        """Run one check; ``reqs`` are the requirement ids it verifies, ``level`` "SHOULD" for a
        check of recommendations only (a failure is a warning)."""
        t0 = time.perf_counter()
        try:
            passed, figure, detail = fn()
        except SetupFailed as exc:
            passed, figure, detail = False, "-", f"set-up failed: {exc}"
        self.add(name, passed, figure, detail, t0, reqs, level)

    def request(self, command: NodeCommand, target: NodeTarget | None = None) -> int:
        """Send one request now (waiting for the NODE_CTRL spacing); returns its cycle."""
        self.t.request(command, target)
        self.t.flush_requests()
        return self.t.ctrl_cycle_of_last()

    def wait_state(self, state: NodeState, cycles: int = 30) -> int | None:
        return self.t.wait_for(lambda: self.t.state == state, cycles)

    def go_to(self, state: NodeState) -> None:
        """Bring the node to ``state`` by the table's allowed paths (FAULT: by the watchdog)."""
        t = self.t
        for _ in range(6):
            cur = t.state
            if cur == state:
                if state == NodeState.ENABLED:
                    t.feeding = True
                return
            t.feeding = True
            if cur == NodeState.FAULT:
                self.request(NodeCommand.FAULT_RESET)
                self.wait_state(NodeState.DISABLED, 20)
            elif state == NodeState.FAULT:
                if cur != NodeState.ENABLED:
                    self.go_to(NodeState.ENABLED)
                t.feeding = False
                n = t.wait_for(lambda: t.state == NodeState.FAULT,
                               round(3 * self.settings.watchdog_timeout / self.period) + 20)
                t.feeding = True
                if n is None:
                    raise SetupFailed("no FAULT after set points stopped (watchdog)")
            elif state == NodeState.DISABLED or (cur == NodeState.ENABLED):
                self.request(NodeCommand.DISABLE)
                self.wait_state(NodeState.DISABLED, 20)
            elif cur in (NodeState.DISABLED, None, NodeState.BOOT):
                self.request(NodeCommand.CONFIGURE)
                self.wait_state(NodeState.READY, 20)
            elif cur == NodeState.READY:  # state is ENABLED
                self.hold_values()  # no jump when it starts tracking
                self.request(NodeCommand.ENABLE)
                self.wait_state(NodeState.ENABLED, 20)
            else:
                self.request(NodeCommand.DISABLE)
                self.wait_state(NodeState.DISABLED, 20)
        if t.state != state:
            raise SetupFailed(f"could not bring the node to {state.name} (it is in "
                              f"{getattr(t.state, 'name', t.state)})")

    def hold_values(self) -> None:
        """Set points that keep the node where it is (the joint at its motor position, zero torque)."""
        t = self.t
        if t.node == "actuator":
            t.q = float(t.rx_states[0].values[0])
            t.k_set, t.b_set = self.settings.safe_stiffness, 0.5
        else:
            t.tau = 0.0

    def settle(self, max_cycles: int = 400, quiet: int = 10) -> None:
        """Cycle until the observable stops moving (``quiet`` cycles), at most ``max_cycles``."""
        t = self.t
        noise = NOISE[t.node] / 4
        still = 0
        for _ in range(max_cycles):
            before = t.observable()
            t.cycle()
            after = t.observable()
            still = still + 1 if max(abs(a - b) for a, b in zip(after, before)) < noise else 0
            if still >= quiet:
                return

    # -- the checks ------------------------------------------------------------------
    def warm_up(self) -> None:
        """Let the node take this tester's counters (three frames in sequence), find its state."""
        t = self.t
        for _ in range(3):
            t.request(NodeCommand.NONE)
        t.flush_requests()
        t.run(10)
        if t.state is None:
            t.wait_for(lambda: t.state is not None, 30)
        if t.state is None:
            raise NodeSilent(f"no {t.status_codec.name} frame from the {t.node}")

    def identity(self) -> None:
        t = self.t
        want = t.protocol.identity

        def run() -> tuple[bool, str, str]:
            before_state = t.state
            n0 = len(t.identity_log)
            k = self.request(NodeCommand.IDENTIFY)
            n = t.wait_for(lambda: len(t.identity_log) > n0, 20)
            if n is None:
                return False, "no answer in 20 periods", f"no {t.identity_codec.name} after IDENTIFY"
            cyc, (major, minor, dbc_hash, fw) = t.identity_log[-1]
            got = f"{int(major)}.{int(minor)} #{int(dbc_hash):08x}"
            fig = f"{got} firmware {int(fw)}, answered in {cyc - k} periods; DBC {want}"
            if (int(major), int(minor), int(dbc_hash)) != (want.major, want.minor, want.dbc_hash):
                return False, fig, f"announces {got}, the DBC is {want}"
            if t.state != before_state:
                return False, fig, f"IDENTIFY changed the state to {t.state}"
            return True, fig, ""

        self.check("identity: announced on IDENTIFY and equal to the DBC's", run, ("NODE-ID-1",))

    def status_cycle(self) -> None:
        t = self.t
        nominal = t.status_codec.cycle_time_s or 0.01

        def run() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            t.run(5)
            start = len(t.status_log)
            t.run(round(20 * nominal / self.period))
            log = t.status_log[start:]
            if len(log) < 3:
                return False, f"{len(log)} frames in {20 * nominal:g} s", "status frames missing"
            if t.realtime:
                iv = np.diff([w for _, w, _, _ in log])
            else:
                iv = np.diff([k for k, _, _, _ in log]) * self.period
            mean, worst = float(iv.mean()), float(iv.max())
            fig = (f"mean {mean * 1e3:.2f} ms, max {worst * 1e3:.2f} ms (DBC {nominal * 1e3:g} ms, "
                   f"mean +-10 %, max <= {1.5 * nominal * 1e3 + self.period * 1e3:g} ms)")
            ok = abs(mean - nominal) <= 0.1 * nominal and worst <= 1.5 * nominal + self.period + 1e-9
            return ok, fig, "status interval off its cycle time"

        self.check(f"status: {t.status_codec.name} every {nominal * 1e3:g} ms", run, ("NODE-ST-1",))

    def lifecycle(self) -> None:
        t = self.t
        observe = 10  # cycles to watch after a request
        for state in TABLE_STATES:
            for command in TABLE_COMMANDS:
                expected = ALLOWED.get((state, command), state)
                verb = ("allowed" if expected != state else
                        "no change" if command in (NodeCommand.NONE, NodeCommand.IDENTIFY) else "refused")
                name = f"lifecycle: {state.name} --{command.name}--> {expected.name} ({verb})"

                def run(state=state, command=command, expected=expected) -> tuple[bool, str, str]:
                    self.go_to(state)
                    if state == NodeState.FAULT:
                        t.run(3)
                    k = self.request(command)
                    n = t.wait_for(lambda: t.state == expected and t.status_log[-1][0] >= k, observe) \
                        if expected != state else None
                    t.run(observe if n is None else 3)
                    seen = {s for c, _, s, _ in t.status_log if c >= k}
                    final = t.state
                    fig = f"now {getattr(final, 'name', final)}"
                    if n is not None:
                        fig += f" after {n} periods"
                    if final != expected or (seen - {expected, state}):
                        return False, fig, f"expected {expected.name}, saw " + \
                            ", ".join(sorted(getattr(s, "name", str(s)) for s in seen))
                    if expected == NodeState.DISABLED and state == NodeState.FAULT and t.faults:
                        return False, fig, f"faults not cleared by FAULT_RESET: {t.faults!r}"
                    return True, fig, ""

                self.check(name, run, ("NODE-LC-1", "NODE-LC-4") if state == NodeState.FAULT
                           else ("NODE-LC-1",))

        def other() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            k = self.request(NodeCommand.CONFIGURE, t.other)
            t.run(observe)
            n0 = len(t.identity_log)
            self.request(NodeCommand.IDENTIFY, t.other)
            t.run(observe)
            seen = {s for c, _, s, _ in t.status_log if c >= k}
            answers = len(t.identity_log) - n0
            fig = f"now {getattr(t.state, 'name', t.state)}, {answers} identity frames"
            if not seen <= {NodeState.DISABLED}:
                return False, fig, "obeyed a request for another node"
            return answers == 0, fig, "answered an IDENTIFY for another node"

        self.check(f"lifecycle: a request for {t.other.name} (CONFIGURE, IDENTIFY) is ignored", other,
                   ("NODE-LC-2", "NODE-ID-1"))

        def to_all() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            self.request(NodeCommand.CONFIGURE, NodeTarget.ALL)
            n = self.wait_state(NodeState.READY, observe)
            return n is not None, f"now {getattr(t.state, 'name', t.state)}", "ignored a request for ALL"

        self.check("lifecycle: a request for ALL is obeyed", to_all, ("NODE-LC-2",))

        def unknown() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            t.run(5)
            k = t.k
            n0 = len(t.identity_log)
            own = int(t.target)
            for values in ((1, int(NodeCommand.CONFIGURE)), (4, int(NodeCommand.CONFIGURE)),
                           (255, int(NodeCommand.IDENTIFY)), (own, 6), (own, 255)):
                tx = t.tx_ctrl
                t.extra.append(t.raw_frame(t.protocol.NODE_CTRL, tx.counter, values))
                tx.counter = (tx.counter + 1) & 0xFF
                t.run(6)
            seen = {s for c, _, s, _ in t.status_log if c >= k}
            answers = len(t.identity_log) - n0
            fig = f"now {getattr(t.state, 'name', t.state)}, {answers} identity frames"
            if not seen <= {NodeState.DISABLED}:
                return False, fig, "obeyed a request outside the value tables"
            return answers == 0, fig, "answered a request outside the value tables"

        self.check("lifecycle: a Target (1, 4, 255) or a Command (6, 255) outside the value tables is ignored",
                   unknown, ("NODE-LC-3",))

    def status_on_change(self) -> None:
        t = self.t
        every = round((t.status_codec.cycle_time_s or 0.01) / self.period)

        def run() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            worst = 0
            for command, new in ((NodeCommand.CONFIGURE, NodeState.READY),
                                 (NodeCommand.DISABLE, NodeState.DISABLED)) * 2:
                # ask half-way between two heartbeats, so a heartbeat cannot stand in for it
                t.wait_for(lambda: t.k % every == every // 2 - 1 and not t._requests, 3 * every)
                k = self.request(command)
                n = t.wait_for(lambda: any(c >= k and s == new for c, _, s, _ in t.status_log), every)  # noqa: B023 (called at once)
                if n is None:
                    return False, f"> {every} periods", f"no status with {new.name} after {command.name}"
                first = min(c for c, _, s, _ in t.status_log if c >= k and s == new)
                worst = max(worst, first - k)
            fig = f"worst {worst} periods after the request (<= {self._slack()})"
            return worst <= self._slack(), fig, "the status frame waited for the heartbeat"

        self.check("status: sent at once on every state change", run, ("NODE-ST-3",))

    def watchdog(self) -> None:
        t = self.t
        s = self.settings
        limit = s.watchdog_timeout + self._slack() * self.period

        def fed() -> tuple[bool, str, str]:
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            n = round(5 * s.watchdog_timeout / self.period)
            t.run(n)
            return t.state == NodeState.ENABLED, f"{n} periods fed, now {getattr(t.state, 'name', t.state)}", \
                "faulted although valid set points came every period"

        self.check("watchdog: stays ENABLED while fed every period", fed, ("NODE-WD-2",))

        def timeout(invalid: bool, late: bool = False) -> tuple[bool, str, str]:
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            t.run(5)
            last = t.k - 1  # the last cycle with valid set points
            t.feeding = False
            cycles = round(3 * s.watchdog_timeout / self.period) + 10
            hit = None
            try:
                for _ in range(cycles):
                    if invalid:  # frames that must not feed it: a bad CRC
                        for codec in t.setpoint_codecs():
                            tx = t.stream(codec)  # (the valid stream's counter stays put)
                            t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec), bad_crc=True))
                    elif late:  # the stream delayed by a whole counter period: counters in sequence,
                        for codec in t.setpoint_codecs():  # each frame of the SYNC 256 periods before
                            tx = t.stream(codec)
                            t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec),
                                                       cycle=t.k - LATE_CYCLES))
                            tx.counter = (tx.counter + 1) & 0xFF
                    t.cycle()
                    if t.state == NodeState.FAULT:
                        hit = t.status_log[-1]
                        break
            finally:
                t.feeding = True
            if hit is None:
                return False, f"no FAULT within {cycles * self.period * 1e3:g} ms", \
                    "no FAULT after the set points stopped"
            dt = (hit[0] - last) * self.period
            fig = f"FAULT {dt * 1e3:.1f} ms after the last valid set point (limit {limit * 1e3:.1f} ms)"
            # refused frames may trip the node's anomaly window first (E2E_ERROR): safe as well
            wanted = Fault.SETPOINT_TIMEOUT | (Fault.E2E_ERROR if invalid or late else Fault(0))
            if not hit[3] & wanted:
                return False, fig, f"FAULT without SETPOINT_TIMEOUT ({hit[3]!r})"
            return dt <= limit + 1e-9, fig, "the watchdog is too slow"

        self.check(f"watchdog: FAULT within {s.watchdog_timeout * 1e3:g} ms without set points",
                   lambda: timeout(False), ("NODE-WD-1", "NODE-ST-5", "NODE-SYNC-2"))

        def latched() -> tuple[bool, str, str]:
            if t.state != NodeState.FAULT:
                self.go_to(NodeState.FAULT)
            self.hold_values()
            k_start = t.k
            n = 50
            t.run(n)  # valid set points again
            self.request(NodeCommand.ENABLE)
            t.run(10)
            self.request(NodeCommand.CONFIGURE)
            t.run(10)
            ok = t.state == NodeState.FAULT and all(
                st == NodeState.FAULT for c, _, st, _ in t.status_log if c >= k_start)
            fig = f"{n} periods of valid set points, ENABLE, CONFIGURE: now {getattr(t.state, 'name', t.state)}"
            if not ok:
                return False, fig, "FAULT cleared without FAULT_RESET"
            self.request(NodeCommand.FAULT_RESET)
            m = self.wait_state(NodeState.DISABLED, 10)
            if m is None or t.faults:
                return False, fig + ", FAULT_RESET: no DISABLED without faults", "FAULT_RESET did not clear it"
            return True, fig + f"; FAULT_RESET -> DISABLED in {m} periods", ""

        self.check("watchdog: FAULT latched until FAULT_RESET", latched, ("NODE-LC-4",))
        self.check("watchdog: frames with a bad CRC do not feed it", lambda: timeout(True), ("NODE-WD-4",))
        self.check(f"watchdog: set points of another SYNC cycle ({LATE_CYCLES} periods late, a whole "
                   "counter period) do not feed it", lambda: timeout(False, late=True),
                   ("NODE-FRESH-1", "NODE-WD-4"))

        def from_enable() -> tuple[bool, str, str]:
            """Enabled, and then no set point at all: the watchdog runs from the ENABLE."""
            self.go_to(NodeState.READY)
            self.hold_values()
            t.feeding = False
            try:
                k = self.request(NodeCommand.ENABLE)
                cycles = round(3 * s.watchdog_timeout / self.period) + 10
                n = t.wait_for(lambda: t.state == NodeState.FAULT, cycles)
            finally:
                t.feeding = True
            if n is None:
                return False, f"no FAULT within {cycles * self.period * 1e3:g} ms of the ENABLE", \
                    "the watchdog waits for a first set point"
            hit = t.status_log[-1]
            dt = (hit[0] - k) * self.period
            fig = f"FAULT {dt * 1e3:.1f} ms after the ENABLE (limit {limit * 1e3:.1f} ms)"
            if not hit[3] & Fault.SETPOINT_TIMEOUT:
                return False, fig, f"FAULT without SETPOINT_TIMEOUT ({hit[3]!r})"
            return dt <= limit + 1e-9, fig, "the watchdog started late"

        self.check(f"watchdog: runs from the ENABLE (FAULT within {s.watchdog_timeout * 1e3:g} ms when no set "
                   "point ever comes)", from_enable, ("NODE-WD-3",))

        def one_message(codec) -> tuple[bool, str, str]:
            """Only one of the actuator's two set-point messages keeps coming, valid and fresh."""
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            t.run(5)
            last = t.k - 1
            t.feeding = False
            cycles = round(3 * s.watchdog_timeout / self.period) + 10
            hit = None
            try:
                for _ in range(cycles):
                    tx = t.stream(codec)
                    t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec)))
                    tx.counter = (tx.counter + 1) & 0xFF
                    t.cycle()
                    if t.state == NodeState.FAULT:
                        hit = t.status_log[-1]
                        break
            finally:
                t.feeding = True
            if hit is None:
                return False, f"still {getattr(t.state, 'name', t.state)} after {cycles} periods of {codec.name} " \
                    "alone", f"{codec.name} alone fed the watchdog"
            dt = (hit[0] - last) * self.period
            fig = f"FAULT {dt * 1e3:.1f} ms after the last pair of set points (limit {limit * 1e3:.1f} ms)"
            if not hit[3] & Fault.SETPOINT_TIMEOUT:
                return False, fig, f"FAULT without SETPOINT_TIMEOUT ({hit[3]!r})"
            return dt <= limit + 1e-9, fig, f"{codec.name} alone kept the watchdog from firing in time"

        def backwards() -> tuple[bool, str, str]:
            """SYNC's Cycle jumps back (a master that restarted its count) and no set point comes
            after it: the watchdog must not wait for the count to catch up."""
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            t.run(5)
            last = t.k - 1
            back = min(1000, t.k // 2)
            if back <= 3 * round(s.watchdog_timeout / self.period):
                raise SetupFailed("too few cycles run to go back by more than the watchdog")
            cycles = round(3 * s.watchdog_timeout / self.period) + 10
            t.feeding = False
            t.cycle_offset = -back
            try:
                n = t.wait_for(lambda: t.state == NodeState.FAULT, cycles)
            finally:
                t.feeding = True
                t.cycle_offset = 0
            if n is None:
                return False, f"still {getattr(t.state, 'name', t.state)} {cycles} periods after SYNC's Cycle " \
                    f"went back by {back}", "the watchdog waits for the cycle count to catch up"
            hit = t.status_log[-1]
            dt = (hit[0] - last) * self.period
            fig = f"FAULT {dt * 1e3:.1f} ms after the last valid set point, Cycle {back} back (limit {limit * 1e3:.1f} ms)"
            if not hit[3] & Fault.SETPOINT_TIMEOUT:
                return False, fig, f"FAULT without SETPOINT_TIMEOUT ({hit[3]!r})"
            return dt <= limit + 1e-9, fig, "the watchdog is too slow when the cycle count goes back"

        self.check("watchdog: fires when SYNC's Cycle goes backwards and no set point comes", backwards,
                   ("NODE-WD-1",))

        if t.node == "actuator":
            for codec in t.setpoint_codecs():
                other_codec = next(c for c in t.setpoint_codecs() if c is not codec)
                self.check(f"watchdog: {codec.name} without {other_codec.name} does not feed it",
                           functools.partial(one_message, codec), ("ACT-WD-1",))

        def anomalies(late: int = 0) -> tuple[bool, str, str]:
            """Valid set points every cycle, and with them one frame of the probed message with a
            bad CRC (or, ``late`` != 0, one of the SYNC ``late`` periods before: after it, when
            negative), counter in sequence: the watchdog is fed, yet the anomalies must put the
            node into its safe state."""
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            t.run(5)
            first = t.k
            codec = self._probe_codec()
            hit = None
            for _ in range(2 * WINDOW):
                tx = t.stream(codec)
                if late:
                    t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec), cycle=t.k - late))
                else:
                    t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec), bad_crc=True))
                t.cycle()
                if t.state == NodeState.FAULT:
                    hit = t.status_log[-1]
                    break
            limit = MAX_ANOMALIES + self._slack()
            if hit is None:
                return False, f"still {getattr(t.state, 'name', t.state)} after {2 * WINDOW} anomalies", \
                    "repeated E2E anomalies were only counted"
            n = hit[0] - first + 1
            fig = f"FAULT after {n} periods with an anomaly (limit {limit}: {MAX_ANOMALIES} in {WINDOW} frames)"
            if not hit[3] & Fault.E2E_ERROR:
                return False, fig, f"FAULT without E2E_ERROR ({hit[3]!r})"
            return n <= limit, fig, "the reaction to repeated anomalies is too slow"

        self.check(f"e2e: repeated anomalies ({MAX_ANOMALIES} in {WINDOW} frames) put the node in FAULT "
                   "(E2E_ERROR) while it is fed", anomalies, ("NODE-E2E-6", "NODE-ST-5"))
        self.check(f"e2e: set points {LATE_CYCLES} periods late ({MAX_ANOMALIES} in {WINDOW} frames) put the "
                   "node in FAULT (E2E_ERROR) while it is fed", lambda: anomalies(late=LATE_CYCLES),
                   ("NODE-E2E-6", "NODE-FRESH-1"))
        self.check(f"e2e: set points of a cycle not yet begun (5 ahead, {MAX_ANOMALIES} in {WINDOW} frames) put "
                   "the node in FAULT (E2E_ERROR) while it is fed", lambda: anomalies(late=-5),
                   ("NODE-E2E-6", "NODE-FRESH-1"))

    def _hold_of(self, codec) -> tuple[float, ...]:
        t = self.t
        p = t.protocol
        if codec is p.JOINT_CMD:
            return (t.q,)
        if codec is p.STIFF_CMD:
            return (t.k_set, t.b_set)
        return (t.tau,)

    # -- "was it applied?" -----------------------------------------------------------
    def _probe_codec(self):
        p = self.t.protocol
        return p.JOINT_CMD if self.t.node == "actuator" else p.HANDLE_CMD

    def _probe_values(self) -> tuple[float, ...]:
        """A set point clearly different from the hold: a joint step, or a torque."""
        t = self.t
        if t.node == "actuator":
            q0 = t.q
            return (q0 - self.settings.step if q0 > 0 else q0 + self.settings.step,)
        return (self.settings.torque,)

    def _deviation(self, start: int, baseline: tuple[float, ...], index: int = 0) -> np.ndarray:
        h = np.array([row[index] for row in self.t.history[start:]])
        return np.abs(h - baseline[index])

    def _baseline(self) -> tuple[float, ...]:
        self.go_to(NodeState.ENABLED)
        self.hold_values()
        self.settle()
        return self.t.observable()

    CASE_CYCLES = 5  #: cycles a bad frame is sent in each E2E case
    LATE_FRAMES = 2  #: frames one cycle late in the NODE-FRESH-3 case (2: a step of 3 after them)
    WATCH = 6  #: cycles watched after them

    def control(self) -> tuple[int, float]:
        """The same change in valid frames: (response in periods, deviation it reaches)."""
        t = self.t
        base = self._baseline()
        (probe,) = self._probe_values()
        start = len(t.history)
        keep = t.q if t.node == "actuator" else t.tau
        if t.node == "actuator":
            t.q = probe
        else:
            t.tau = probe
        t.run(self.CASE_CYCLES)
        if t.node == "actuator":
            t.q = keep
        else:
            t.tau = keep
        t.run(self.WATCH)
        dev = self._deviation(start, base)
        noise = NOISE[t.node]
        onset = int(np.argmax(dev > noise)) if (dev > noise).any() else -1
        return onset, float(dev.max())

    def _set_probe(self, value: float) -> None:
        """The probed set point the valid stream carries: the joint's, or the handle torque."""
        if self.t.node == "actuator":
            self.t.q = value
        else:
            self.t.tau = value

    def _e2e_case_start(self, ctl: dict[str, float], codec: Any) -> tuple[Any, int, tuple[float, ...], Any]:
        """What every E2E case starts from: the control must have shown an effect; the baseline,
        the history's length, the probe's set point and the tester's stream of ``codec``."""
        if ctl.get("onset", -1) < 0:
            raise SetupFailed("the control showed no effect to compare with")
        t = self.t
        return self._baseline(), len(t.history), self._probe_values(), t.stream(codec)

    def e2e(self) -> None:
        t = self.t
        p = t.protocol
        codec = self._probe_codec()
        other = p.HANDLE_CMD if codec is p.JOINT_CMD else p.JOINT_CMD
        ctl: dict[str, float] = {}

        def control() -> tuple[bool, str, str]:
            onset, dev = self.control()
            ctl["onset"], ctl["dev"] = onset, dev
            fig = f"valid {codec.name}: shows after {onset} periods, deviation {dev:.4g}"
            return onset >= 0 and dev > 5 * NOISE[t.node], fig, "a valid set point had no visible effect"

        self.check(f"e2e: control, a valid {codec.name} is applied", control, ("NODE-SYNC-1",))

        def case(make: Callable[[int, int], "can.Message | None"]) -> tuple[bool, str, str]:
            base, start, probe, tx = self._e2e_case_start(ctl, codec)
            for i in range(self.CASE_CYCLES):
                last = (tx.counter - 1) & 0xFF
                # the valid stream of the probed message pauses (the watchdog allows it)
                frame = make(last, i)
                t.extra.append(frame if frame is not None else t.raw_frame(codec, last, probe))
                self._pause(codec)
                t.cycle()
            self._resume(codec)
            t.run(self.WATCH)
            dev = float(self._deviation(start, base).max())
            lim = max(APPLIED_FRACTION * ctl["dev"], NOISE[t.node])
            fig = f"deviation {dev:.3g} (applied above {lim:.3g}; control {ctl['dev']:.3g})"
            return dev <= lim, fig, "the frame was applied"

        probe = self._probe_values
        cases = {
            "a bad CRC": lambda last, i: t.raw_frame(codec, (last + 1 + i) & 0xFF, probe(), bad_crc=True),
            f"{other.name}'s data id": lambda last, i: t.raw_frame(codec, (last + 1 + i) & 0xFF, probe(),
                                                                   data_id=other.data_id),
            "a wrong length": lambda last, i: t.raw_frame(codec, (last + 1 + i) & 0xFF, probe(),
                                                          extra_bytes=1),
            "a repeated counter": lambda last, i: t.raw_frame(codec, last, probe()),
            "a skipped counter": lambda last, i: t.raw_frame(codec, last + 10 * (i + 1), probe()),
            "a stale counter": lambda last, i: t.raw_frame(codec, last - 5 * (i + 1), probe()),
        }
        case_reqs = {"a bad CRC": ("NODE-E2E-2",), f"{other.name}'s data id": ("NODE-E2E-2",),
                     "a wrong length": ("NODE-E2E-3",)}
        for what, make in cases.items():
            reqs = case_reqs.get(what, ("NODE-E2E-4",))
            self.check(f"e2e: {codec.name} with {what} is never applied", functools.partial(case, make),
                       reqs)

        def resync() -> tuple[bool, str, str]:
            base, start, values, tx = self._e2e_case_start(ctl, codec)
            first = (tx.counter + 100) & 0xFF  # a new sequence, far from the node's
            for i in range(self.CASE_CYCLES + 3):
                t.extra.append(t.raw_frame(codec, first + i, values))
                self._pause(codec)
                t.cycle()
            tx.counter = (first + self.CASE_CYCLES + 3) & 0xFF  # the stream goes on from the new one
            self._resume(codec)
            t.run(self.WATCH)
            dev = self._deviation(start, base)
            onset = int(np.argmax(dev > NOISE[t.node])) if (dev > NOISE[t.node]).any() else -1
            want = int(ctl["onset"]) + 2  # the third frame of the sequence is the first applied
            fig = f"applied from frame {onset - int(ctl['onset']) + 1 if onset >= 0 else '-'} of the new " \
                  f"sequence (profile: frame 3)"
            if onset < 0:
                return False, fig, "never took the new sequence"
            return want <= onset <= want + 1, fig, "took a new counter sequence early" \
                if onset < want else "took a new counter sequence late"

        self.check(f"e2e: a new {codec.name} counter sequence is taken at its third frame", resync,
                   ("NODE-E2E-5",))

        def lost_one() -> tuple[bool, str, str]:
            """The control's step again, each frame one counter beyond the next (one frame lost
            before each): every one is OK_SOME_LOST, applied, and no anomaly."""
            base, start, probe, tx = self._e2e_case_start(ctl, codec)
            for _ in range(self.CASE_CYCLES):
                tx.counter = (tx.counter + 1) & 0xFF  # the frame before this one was lost
                t.extra.append(t.raw_frame(codec, tx.counter, probe))
                tx.counter = (tx.counter + 1) & 0xFF
                self._pause(codec)
                t.cycle()
            self._resume(codec)
            t.run(self.WATCH)
            dev = float(self._deviation(start, base).max())
            lim = 0.5 * ctl["dev"]
            st = getattr(t.state, "name", t.state)
            fig = f"deviation {dev:.3g} (applied from {lim:.3g}: half the control's), node {st}"
            if t.state != NodeState.ENABLED:
                return False, fig, "a counter step of 2 was taken for an anomaly"
            return dev >= lim, fig, "frames after a lost frame were refused"

        self.check(f"e2e: {codec.name} with a counter step of 2 (one frame lost) is applied", lost_one,
                   ("NODE-E2E-4",))

        def late_moves() -> tuple[bool, str, str]:
            """Two frames of the probed message one cycle late (their counters in sequence), then
            the control's step, fresh: the late frames moved the sequence, so the first fresh
            frame is in step and applied as the control's was (a node that never moves it
            refuses the first two fresh frames, counter 3 and 4 beyond its last)."""
            base, start, probe, tx = self._e2e_case_start(ctl, codec)
            for _ in range(self.LATE_FRAMES):
                t.extra.append(t.raw_frame(codec, tx.counter, self._hold_of(codec), cycle=t.k - 1))
                tx.counter = (tx.counter + 1) & 0xFF
                self._pause(codec)
                t.cycle()
            self._resume(codec)  # the valid stream goes on, its counters after the late frames'
            step = len(t.history)
            keep = self._hold_of(codec)[0]
            self._set_probe(probe[0])
            t.run(self.CASE_CYCLES)
            self._set_probe(keep)
            t.run(self.WATCH)
            dev = self._deviation(step, base)
            noise = NOISE[t.node]
            onset = int(np.argmax(dev > noise)) if (dev > noise).any() else -1
            want = int(ctl["onset"])
            fig = (f"after {self.LATE_FRAMES} frames 1 cycle late, the fresh step shows after "
                   f"{onset if onset >= 0 else '-'} periods (the control's: {want})")
            if onset < 0:
                return False, fig, "the fresh frames after late ones were never applied"
            return onset <= want + 1, fig, "late frames left the sequence behind: the fresh frames after them " \
                "were refused"

        self.check(f"e2e: {codec.name} frames 1 cycle late move the counter sequence (the fresh one after them "
                   "is applied)", late_moves, ("NODE-FRESH-3",), level="SHOULD")

        def ctrl_replayed() -> tuple[bool, str, str]:
            """CONFIGURE, DISABLE, then the CONFIGURE frame again (its old counter): a replay."""
            self.go_to(NodeState.DISABLED)
            t.run(5)
            old = t.tx_ctrl.counter
            self.request(NodeCommand.CONFIGURE)
            if self.wait_state(NodeState.READY, 20) is None:
                raise SetupFailed("CONFIGURE did not reach READY")
            self.request(NodeCommand.DISABLE)
            if self.wait_state(NodeState.DISABLED, 20) is None:
                raise SetupFailed("DISABLE did not reach DISABLED")
            t.run(6)
            k = t.k
            t.extra.append(t.raw_frame(p.NODE_CTRL, old, (int(t.target), int(NodeCommand.CONFIGURE))))
            t.run(10)
            seen = {s for c, _, s, _ in t.status_log if c >= k}
            return seen <= {NodeState.DISABLED}, f"now {getattr(t.state, 'name', t.state)}", \
                "obeyed a replayed NODE_CTRL (its counter is out of sequence)"

        self.check("e2e: a replayed NODE_CTRL (an old counter) is not obeyed", ctrl_replayed,
                   ("NODE-E2E-4", "NODE-E2E-7"))

        def sync_bad_crc() -> tuple[bool, str, str]:
            """Two SYNCs with a bad CRC (each carrying a cycle no valid SYNC carries): never
            answered. A node answers in order, so once it answered the valid SYNC after a bad one,
            an answer to the bad one would be in."""
            self.go_to(NodeState.DISABLED)
            t.run(3)
            bad = []
            for _ in range(2):
                k = t.corrupt_sync_cycle()
                bad.append(k & 0xFFFF)
                after = (k + 1) & 0xFFFF
                if t.wait_for(functools.partial(_answered, t, after), 20) is None:
                    raise SetupFailed(f"no answer to the valid SYNC {k + 1} after the bad one")
                t.run(8)  # the bad SYNC's ERROR leaves the node's anomaly window
            answered = [k for k in bad if k in t.answered_cycles]
            fig = f"{len(answered)} of {len(bad)} SYNCs with a bad CRC answered"
            return not answered, fig, "answered a SYNC with a bad CRC (it took the tick)"

        self.check("e2e: a SYNC with a bad CRC is not answered", sync_bad_crc,
                   ("NODE-E2E-2", "NODE-E2E-4", "NODE-SYNC-1"))

        def ctrl_bad_crc() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            t.run(5)
            k = t.k
            tx = t.tx_ctrl
            t.extra.append(t.raw_frame(p.NODE_CTRL, tx.counter, (int(t.target), int(NodeCommand.CONFIGURE)),
                                       bad_crc=True))
            t.run(10)
            seen = {s for c, _, s, _ in t.status_log if c >= k}
            return seen <= {NodeState.DISABLED}, f"now {getattr(t.state, 'name', t.state)}", \
                "obeyed a NODE_CTRL with a bad CRC"

        self.check("e2e: NODE_CTRL with a bad CRC is not obeyed", ctrl_bad_crc, ("NODE-E2E-7", "NODE-E2E-2"))

    def _pause(self, codec) -> None:
        """Send the other set-point messages valid, this one not (for one cycle)."""
        t = self.t
        t.feeding = False
        for c in t.setpoint_codecs():
            if c is not codec:
                t.extra.append(t.stream(c).message(*self._hold_of(c)))

    def _resume(self, codec) -> None:
        self.t.feeding = True

    def ranges(self) -> None:
        t = self.t
        p = t.protocol
        if t.node == "actuator":
            sig_cases = [(p.JOINT_CMD, 0, "PosSet"), (p.STIFF_CMD, 0, "KSet")]
        else:
            sig_cases = [(p.HANDLE_CMD, 0, "TorqueCmd")]
        for codec, index, name in sig_cases:
            info = codec.signals[index]
            bits_max = float("inf")  # every DBC signal has a length: set below
            for s_ in t.protocol.database.get_message_by_name(codec.name).signals:
                if s_.name == name:
                    raw_max = (1 << (s_.length - 1)) - 1 if s_.is_signed else (1 << s_.length) - 1
                    bits_max = raw_max * s_.scale + s_.offset
            beyond = min(info.maximum * 1.6 if info.maximum > 0 else info.maximum + 1.0, bits_max * 0.99)

            def run(codec=codec, index=index, info=info, beyond=beyond) -> tuple[bool, str, str]:
                base = self._baseline()
                start = len(t.history)
                obs = 1 if codec is p.STIFF_CMD else 0
                vals = list(self._hold_of(codec))
                vals[index] = beyond
                tx = t.stream(codec)
                for _ in range(self.CASE_CYCLES):
                    t.extra.append(t.raw_frame(codec, tx.counter, tuple(vals)))
                    tx.counter = (tx.counter + 1) & 0xFF
                    self._pause(codec)
                    t.cycle()
                self._resume(codec)
                t.run(self.WATCH)
                dev = float(self._deviation(start, base, obs).max())
                lim = NOISE[t.node] * (50 if obs == 1 else 1) if codec is p.STIFF_CMD else \
                    max(NOISE[t.node], 0.02 * abs(beyond - base[0]))
                st = getattr(t.state, "name", t.state)
                bits = "|".join(str(f.name) for f in Fault if f in t.faults) or "no faults"
                fig = f"sent {beyond:g} {info.unit} (DBC max {info.maximum:g}): deviation {dev:.3g} " \
                      f"(applied above {lim:.3g}), node {st} ({bits})"
                return dev <= lim, fig, "an out-of-range set point was applied"

            self.check(f"range: {codec.name}.{name} above the DBC maximum is never applied", run, ("NODE-SP-2",))

        if t.node == "actuator":
            self.check("range: KSet and BSet beyond the mechanism (within the DBC range) are applied as its "
                       "nearest setting, no fault", self._beyond_mechanism, ("ACT-SP-1",), level="SHOULD")

    MECHANISM = ((130.0, 1.5, 100.0, 0.8), (5.0, 0.8, 10.0, 0.8))  #: (KSet, BSet, K, B expected)
    SETTLE = 0.5  #: s a mechanism setting may take (as the safe state's, ACT-SAFE-2)

    def _beyond_mechanism(self) -> tuple[bool, str, str]:
        """ENABLED, the joint held; ``KSet`` 130 and ``BSet`` 1.5 N m s/rad (above the mechanism's
        100 and 0.8, within the DBC's 150 and 2), then ``KSet`` 5 (below its 10): each for 0.5 s,
        ``K`` and ``B`` at its end within 5 % of the nearest setting, the node ENABLED throughout."""
        t = self.t
        self.go_to(NodeState.ENABLED)
        self.hold_values()
        t.run(5)
        k0 = len(t.status_log)
        got = []
        try:
            for k_set, b_set, k_want, b_want in self.MECHANISM:
                t.k_set, t.b_set = k_set, b_set
                t.run(round(self.SETTLE / self.period))
                k, b = (float(v) for v in t.rx_states[1].values[:2])
                got.append((k_set, b_set, k, b, k_want, b_want))
        finally:
            self.hold_values()
        states = {st for _, _, st, _ in t.status_log[k0:]} | {t.state}
        fig = "; ".join(f"KSet {ks:g}, BSet {bs:g}: K {k:.1f} (want {kw:g} +-5 %), B {b:.3f} (want {bw:g} +-5 %)"
                        for ks, bs, k, b, kw, bw in got) + f"; node {getattr(t.state, 'name', t.state)}"
        t.run(round(self.SETTLE / self.period))  # soft again before the next check
        if states != {NodeState.ENABLED}:
            faults = "|".join(str(f.name) for f in Fault if f in t.faults) or "no faults"
            return False, fig + f" ({faults})", "a setting beyond the mechanism was taken for a fault"
        near = all(abs(k - kw) <= 0.05 * kw and abs(b - bw) <= 0.05 * bw for _, _, k, b, kw, bw in got)
        return near, fig, "a setting beyond the mechanism was not applied as its nearest one"

    def safe_state(self) -> None:
        t = self.t
        s = self.settings

        def not_enabled() -> tuple[bool, str, str]:
            self._baseline()
            self.go_to(NodeState.READY)
            base = t.observable()
            start = len(t.history)
            (probe,) = self._probe_values()
            if t.node == "actuator":
                t.q = probe
            else:
                t.tau = probe
            t.run(30)
            dev = float(self._deviation(start, base).max())
            self.hold_values()
            return dev <= NOISE[t.node] * 5, f"deviation {dev:.3g} over 30 periods of set points", \
                "set points applied while READY"

        self.check("safe state: set points are not applied while READY", not_enabled, ("NODE-SP-1",))

        def at_enable() -> tuple[bool, str, str]:
            """Set points sent in READY, then ENABLE with none after it: nothing old is applied."""
            self._baseline()
            self.go_to(NodeState.READY)
            base = t.observable()
            start = len(t.history)
            (probe,) = self._probe_values()
            if t.node == "actuator":
                t.q = probe
            else:
                t.tau = probe
            t.run(10)
            t.feeding = False
            try:
                self.request(NodeCommand.ENABLE)
                t.run(4)
            finally:
                self.hold_values()
                t.feeding = True
            dev = float(self._deviation(start, base).max())
            fig = f"deviation {dev:.3g} in the {len(t.history) - start} periods around the ENABLE"
            return dev <= NOISE[t.node] * 5, fig, "a set point received in READY was applied after the ENABLE"

        self.check("safe state: set points received before the ENABLE are not applied after it", at_enable,
                   ("NODE-SP-1",))

        if t.node == "actuator":
            kept: dict = {}

            def actuator() -> tuple[bool, str, str]:
                self.go_to(NodeState.ENABLED)
                self.hold_values()
                t.k_set, t.b_set = s.stiff, s.damp
                t.run(round(0.5 / self.period))  # stiff and damped now
                k_before = t.observable()[1]
                b_before = float(t.rx_states[1].values[1])
                if t.state != NodeState.ENABLED or k_before < 0.5 * s.stiff:
                    raise SetupFailed(f"the node did not stiffen to {s.stiff:g} N m/rad before the fault "
                                      f"(K {k_before:.1f}, {getattr(t.state, 'name', t.state)})")
                # the set points stop; three periods before the watchdog fires a JOINT_CMD alone (it
                # does not feed the watchdog, ACT-WD-1) steps the joint, so it is on its way when the
                # FAULT comes: holding the joint is holding where it is, not where it was sent
                t.feeding = False
                n = None
                joint = t.protocol.JOINT_CMD
                q_step = t.q + s.step
                for i in range(round(3 * s.watchdog_timeout / self.period) + 10):
                    if i == round(s.watchdog_timeout / self.period) - 2:
                        tx = t.stream(joint)
                        t.extra.append(t.raw_frame(joint, tx.counter, (q_step,)))
                        tx.counter = (tx.counter + 1) & 0xFF
                    t.cycle()
                    if t.state == NodeState.FAULT:
                        n = i
                        break
                if n is None:
                    t.feeding = True
                    raise SetupFailed("no FAULT by the watchdog")
                hold = t.observable()[0]
                t.feeding = True
                t.q = hold + s.step  # set points elsewhere, stiff: all must be ignored
                start = len(t.history)
                damping = []
                for _ in range(round(0.5 / self.period)):
                    t.cycle()
                    damping.append(float(t.rx_states[1].values[1]))
                kept["b_before"], kept["damping"] = b_before, damping
                h = np.array(t.history[start:])
                drift = float(np.abs(h[:, 0] - hold).max())
                soft_at = np.nonzero(h[:, 1] <= s.safe_stiffness * 1.05 + 0.01)[0]
                t_soft = soft_at[0] * self.period if len(soft_at) else None
                soft_ok = t_soft is not None and bool((h[soft_at[0]:, 1] <= s.safe_stiffness * 1.05 + 0.01).all())
                fig = (f"joint moved {drift * 1e3:.2f} mrad (< 10) from where it was at the FAULT, "
                       f"{abs(q_step - hold) * 1e3:.0f} mrad short of its last set point; K {k_before:.1f} -> {h[-1, 1]:.1f} N m/rad "
                       f"in {'-' if t_soft is None else f'{t_soft * 1e3:.0f} ms'} (<= {s.safe_stiffness:g} "
                       f"+5 % within 500 ms)")
                self.hold_values()
                if drift >= 0.01:
                    return False, fig, "the joint did not hold in FAULT"
                return soft_ok, fig, "the safe state is not soft"

            self.check("safe state: FAULT holds the joint and goes soft", actuator, ("ACT-SAFE-1", "ACT-SAFE-2"))

            def damped() -> tuple[bool, str, str]:
                if "damping" not in kept:
                    raise SetupFailed("the safe-state run above did not reach FAULT")
                b = np.array(kept["damping"])
                tol = 0.05 * s.safe_damping
                near = np.abs(b - s.safe_damping) <= tol + 1e-4
                # the first cycle from which it stays within the tolerance
                bad = np.nonzero(~near)[0]
                at = 0 if not len(bad) else (int(bad[-1]) + 1 if bad[-1] + 1 < len(b) else None)
                fig = (f"B {kept['b_before']:.3f} -> {b[-1]:.3f} N m s/rad in "
                       f"{'-' if at is None else f'{at * self.period * 1e3:.0f} ms'} "
                       f"({s.safe_damping:g} +-5 % within 500 ms)")
                return at is not None, fig, "the safe state keeps another damping"

            self.check("safe state: FAULT goes to the safe damping", damped, ("ACT-SAFE-3",))
        else:
            def handle() -> tuple[bool, str, str]:
                self.go_to(NodeState.ENABLED)
                self.hold_values()
                t.tau = s.torque
                t.run(10)
                t.feeding = False
                n = t.wait_for(lambda: t.state == NodeState.FAULT,
                               round(3 * s.watchdog_timeout / self.period) + 10)
                t.feeding = True
                if n is None:
                    raise SetupFailed("no FAULT by the watchdog")
                t.run(1)
                start = len(t.history)
                t.run(50)  # valid torque commands keep coming
                worst = float(np.abs(np.array(t.history[start:])[:, 0]).max())
                t.tau = 0.0
                return worst < 1e-3, f"applied torque at most {worst:.4f} N m in FAULT (< 0.001) while " \
                    f"{s.torque:g} N m was commanded", "torque applied in FAULT"

            self.check("safe state: FAULT applies zero torque", handle, ("HDL-SAFE-1",))

    # -- without SYNC, and at boot -------------------------------------------------------
    BEATS = 40  #: idle heartbeats the schedule is judged over
    BOOT_CYCLES = 100  #: SYNC periods a booting node may take to reach DISABLED by itself

    def idle_heartbeat(self) -> None:
        t, s = self.t, self.settings
        nominal = t.status_codec.cycle_time_s or 0.01
        timeout = s.sync_timeout

        def run() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            t.run(3)
            t0 = t.last_sync_at
            n0 = len(t.status_log)
            window = timeout + (self.BEATS + 0.5) * nominal
            t.idle(window)
            a, T = t.allowance, self.period
            # the status frame of the last SYNC's status cycle may be taken only now (a lockstep
            # round waits for the state frames, not for status): one this soon after that SYNC
            # answers it and is no heartbeat
            answer = min(T + a, timeout / 2)
            beats = [(w - t0, st) for _, w, st, _ in t.status_log[n0:] if w - t0 > answer]
            t.run(3)  # SYNC again
            if len(beats) < 3:
                return False, f"{len(beats)} status frames in {window * 1e3:.0f} ms without SYNC", \
                    "no idle heartbeat without SYNC"
            times = np.array([b for b, _ in beats])
            iv = np.diff(times)
            first, mean, worst = float(times[0]), float(iv.mean()), float(iv.max())
            lo, hi = timeout - min(a, T), timeout + T + a  # load only delays
            tol = 0.02 * nominal + 2 * a / len(iv)
            lim = 1.5 * nominal + T + 2 * a
            fig = (f"{len(beats)} beats in {window * 1e3:.0f} ms without SYNC: the first {first * 1e3:.2f} ms after "
                   f"the last SYNC ({lo * 1e3:g}..{hi * 1e3:g}), mean interval {mean * 1e3:.3f} ms "
                   f"({nominal * 1e3:g} +-{tol * 1e3:.2f}), max {worst * 1e3:.2f} ms (<= {lim * 1e3:g})"
                   + (f"; slack {a * 1e3:g} ms" if a else ""))
            states = {st for _, st in beats}
            if states != {NodeState.DISABLED}:
                return False, fig, "the heartbeat does not tell the node's state (DISABLED): " + \
                    ", ".join(sorted(getattr(x, "name", str(x)) for x in states))
            if not lo - 1e-9 <= first <= hi + 1e-9:
                return False, fig, "the first heartbeat is not at the SYNC timeout"
            if abs(mean - nominal) > tol + 1e-9:
                return False, fig, "the heartbeat drifts off its schedule"
            return worst <= lim + 1e-9, fig, "heartbeats missing"

        self.check(f"status: idle heartbeat every {nominal * 1e3:g} ms from the SYNC timeout "
                   f"({timeout * 1e3:g} ms) while no SYNC comes", run, ("NODE-ST-4",))

    def sync_supervision(self) -> None:
        """ENABLED and fed, SYNC stops. Two checks on what the status frames tell: the FAULT
        itself (no FAULT before the SYNC timeout; every status frame from a period after it on
        says FAULT with SYNC_LOST, the first of them within the idle heartbeat's longest interval,
        1.5 status cycles and a period), and its status frame at once, from the timeout to a
        period after it (not left to a later idle heartbeat)."""
        t, s = self.t, self.settings
        nominal = t.status_codec.cycle_time_s or 0.01
        timeout = s.sync_timeout
        seen: dict[str, Any] = {}

        def watch() -> None:
            self.go_to(NodeState.ENABLED)
            self.hold_values()
            t.run(5)
            t0 = t.last_sync_at
            n0 = len(t.status_log)
            a, T = t.allowance, self.period
            # to the latest the first heartbeat after that FAULT may come (its longest interval,
            # NODE-ST-4, widened by the slack), and a status cycle more
            window = timeout + T + a + 1.5 * nominal + T + a + nominal
            t.idle(window)
            seen["log"] = [(w - t0, st, f) for _, w, st, f in t.status_log[n0:]]
            seen["window"] = window
            t.run(3)  # SYNC again

        def bounds() -> tuple[float, float, str]:
            a, T = t.allowance, self.period
            return timeout - min(a, T), timeout + T + a, (f"; slack {a * 1e3:g} ms" if a else "")  # load only delays

        def state() -> tuple[bool, str, str]:
            watch()
            lo, hi, slack = bounds()
            log = seen["log"]
            early = [w for w, st, _ in log if st == NodeState.FAULT and w < lo - 1e-9]
            after = [(w, st, f) for w, st, f in log if w > hi + 1e-9]
            lost = [x for x in after if x[1] == NodeState.FAULT and x[2] & Fault.SYNC_LOST]
            first = next(((w, f) for w, st, f in log if st == NodeState.FAULT), None)
            # the heartbeats tell the state: one comes within their longest interval (NODE-ST-4)
            by = hi + 1.5 * nominal + self.period + t.allowance
            fig = (f"{len(lost)} of the {len(after)} status frames {hi * 1e3:g} to {seen['window'] * 1e3:.0f} ms "
                   f"after the last SYNC say FAULT (SYNC_LOST), the first of them by {by * 1e3:g} ms"
                   + (f"; the first FAULT ({first[1].describe()}) {first[0] * 1e3:.2f} ms after it" if first else "")
                   + slack)
            if early:
                return False, fig, "FAULT before the SYNC timeout"
            if not after:
                return False, fig, "no status frame while SYNC was lost"
            if first is not None and not first[1] & Fault.SYNC_LOST:
                return False, fig, "FAULT without SYNC_LOST"
            if not lost:
                return False, fig, "no FAULT (SYNC_LOST) when SYNC stopped"
            return len(lost) == len(after) and lost[0][0] <= by + 1e-9, fig, "SYNC supervision too slow"

        def at_once() -> tuple[bool, str, str]:
            if "log" not in seen:
                raise SetupFailed("the SYNC supervision run above did not take place")
            lo, hi, slack = bounds()
            hit = next(((w, f) for w, st, f in seen["log"] if st == NodeState.FAULT), None)
            if hit is None:
                return False, f"no FAULT status in {seen['window'] * 1e3:.0f} ms without SYNC", \
                    "no FAULT when SYNC stopped"
            fig = (f"the first status with FAULT ({hit[1].describe()}) {hit[0] * 1e3:.2f} ms after the last SYNC "
                   f"({lo * 1e3:g}..{hi * 1e3:g}: the timeout, and a period)" + slack)
            if hit[0] < lo - 1e-9:
                return False, fig, "FAULT before the SYNC timeout"
            return hit[0] <= hi + 1e-9, fig, "the FAULT's status frame was not sent at once (left to a later heartbeat)"

        self.check(f"sync supervision: FAULT (SYNC_LOST) {timeout * 1e3:g} ms after SYNC stops", state,
                   ("NODE-SYNC-3", "NODE-ST-5"))
        self.check(f"sync supervision: the FAULT's status at once (within {self.period * 1e3:g} ms of the SYNC "
                   "timeout), not left to a later heartbeat", at_once, ("NODE-SYNC-3", "NODE-ST-3"))

    NEW_MASTER_JUMP = 100  #: how far a new master's counters are from the last one's

    def new_master(self) -> None:
        """A new master on a live node: SYNC stops for the SYNC timeout (and a period, and the
        slack), then SYNC and a request come with counters far from the node's sequences. The
        node forgot them at the timeout: the first SYNC is answered, the first request obeyed."""
        t, s = self.t, self.settings

        def run() -> tuple[bool, str, str]:
            self.go_to(NodeState.DISABLED)
            t.run(10)  # beyond NODE_CTRL's spacing: the request goes out with the first SYNC
            quiet = s.sync_timeout + self.period + t.allowance
            t.idle(quiet)
            t.new_counters(self.NEW_MASTER_JUMP)
            k = t.k
            t.request(NodeCommand.CONFIGURE)
            t.cycle()  # its SYNC, then the request
            if not t.ctrl_sent or t.ctrl_sent[-1][0] != k:
                raise SetupFailed("the request did not go out with the first SYNC")
            sync_ok = t.latency[-1] is not None and (k + t.cycle_offset) & 0xFFFF in t.answered_cycles[-40:]
            n = t.wait_for(lambda: any(c >= k and st == NodeState.READY for c, _, st, _ in t.status_log),
                           2 * self._slack())
            fig = (f"after {quiet * 1e3:g} ms without SYNC, counters {self.NEW_MASTER_JUMP} on: its first SYNC "
                   f"{'answered' if sync_ok else 'not answered'}, its first NODE_CTRL (CONFIGURE) "
                   + ("not obeyed" if n is None else f"obeyed (READY after {n} periods)"))
            self.go_to(NodeState.DISABLED)
            if not sync_ok:
                return False, fig, "the node kept the last master's SYNC sequence after the SYNC timeout"
            return n is not None, fig, "the node kept the last master's NODE_CTRL sequence after the SYNC timeout"

        self.check("e2e: after the SYNC timeout, a new master's first SYNC is answered and its first "
                   "NODE_CTRL obeyed", run, ("NODE-E2E-9",))

    BOOT_IDENTITY = "boot: the identity frame once, before the first status frame"
    BOOT_STATE = "boot: DISABLED by itself, no set point applied before"

    def boot(self) -> None:
        """Watch the node boot (``power_on``): its first frames, then SYNC and set points that
        would move it, and no request."""
        t = self.t
        if t.power_on is None:
            why = ("the boot was not watched (the node was running before the suite): run with "
                   "--launch COMMAND, or --watch-boot SECONDS and power the node on when told, or --sim")
            self.skip(self.BOOT_IDENTITY, why, ("NODE-ID-2",))
            self.skip(self.BOOT_STATE, why, ("NODE-LC-5",))
            return
        t0 = time.perf_counter()
        t.power_on()
        heard = t.await_boot()
        if not heard and not t.harness:
            raise NodeSilent(f"nothing from the {t.node} within {t.settings.boot_wait:g} s of the prompt "
                             "to power it on")
        # SYNC from now on, with set points that would move the node; no request
        (probe,) = self._probe_values()
        if t.node == "actuator":
            t.q = probe
        else:
            t.tau = probe
        start = len(t.history)
        n = t.wait_for(lambda: t.state == NodeState.DISABLED, self.BOOT_CYCLES)
        t.run(20)  # and set points while DISABLED
        h = np.array(t.history[start:])[:, 0]
        dev = float(np.abs(h - h[0]).max()) if len(h) else 0.0
        self.hold_values()
        t.run(3)
        order = [what for what, _, _ in t.heard]
        first_status = order.index("status") if "status" in order else None
        ids = order.count("identity")

        def identity() -> tuple[bool, str, str]:
            where = "-" if first_status is None else f"{order[:first_status].count('identity')} before the first status"
            fig = f"{ids} identity frame(s) at boot ({where}); first frame heard: {order[0] if order else '-'}"
            if ids == 0:
                return False, fig, "no identity frame at boot"
            if first_status is not None and order.index("identity") > first_status:
                return False, fig, "the identity frame came after the first status frame"
            return ids == 1, fig, "the identity frame was sent more than once at boot"

        def state() -> tuple[bool, str, str]:
            seen = [st for _, _, st, _ in t.status_log]
            names = sorted({getattr(x, "name", str(x)) for x in seen})
            fig = (f"{'DISABLED after ' + str(n) + ' periods' if n is not None else 'not DISABLED'} of SYNC with no "
                   f"request (<= {self.BOOT_CYCLES}); states {', '.join(names) or '-'}; deviation {dev:.3g} "
                   f"under set points (applied above {NOISE[t.node] * 5:.3g})")
            if n is None:
                return False, fig, "did not reach DISABLED by itself"
            if set(seen) - {NodeState.BOOT, NodeState.DISABLED}:
                return False, fig, "left BOOT for another state than DISABLED"
            return dev <= NOISE[t.node] * 5, fig, "a set point was applied at boot"

        self.check(self.BOOT_IDENTITY, identity, ("NODE-ID-2",))
        self.results[-1].seconds = time.perf_counter() - t0
        self.check(self.BOOT_STATE, state, ("NODE-LC-5",))

    def sync_answers(self) -> None:
        t = self.t
        lat = t.latency
        missed = sum(1 for x in lat if x is None)
        runs, run = 0, 0
        for x in lat:
            run = run + 1 if x is None else 0
            runs = max(runs, run)
        got = np.array([x for x in lat if x is not None]) * 1e6
        where = "the answer window" if not t.realtime else f"{t.settings.deadline * 1e6:.0f} us"
        if len(got):
            fig = (f"{len(lat) - missed}/{len(lat)} SYNCs answered within {where}; latency p50 "
                   f"{np.percentile(got, 50):.0f} us, p99 {np.percentile(got, 99):.0f} us, max {got.max():.0f} us; "
                   f"{t.late_frames} late frames")
        else:
            fig = f"0/{len(lat)} SYNCs answered within {where}; {t.late_frames} late frames"
        if t.realtime:
            ok = len(lat) > 0 and missed <= 0.001 * len(lat) and runs < 3
        else:
            ok = len(lat) > 0 and missed == 0
        names = "/".join(c.name for c in t.state_codecs)
        self.add(f"sync: {names} sent on every SYNC within {where}", ok, fig,
                 f"{missed} SYNCs without their state frames (longest run {runs})",
                 reqs=("NODE-SYNC-1", "NODE-FRESH-2"))

    def own_frames(self) -> None:
        bad = self.t.e2e_refused()
        self.add("e2e: the node's own frames pass E2E (CRC, length, counter)", not bad,
                 "no frame refused" if not bad else ", ".join(f"{k}: {v}" for k, v in bad.items()),
                 "the node sends frames a receiver refuses", reqs=("NODE-E2E-1",))

    def leave(self, cycles: int = 40) -> None:
        """Leave the node DISABLED (best effort: the suite's last act, also after an interrupt)."""
        t = self.t
        if t.state in (NodeState.READY, NodeState.ENABLED):
            t.request(NodeCommand.DISABLE)
            t.wait_for(lambda: t.state == NodeState.DISABLED and not t._requests, cycles)

    def run_all(self) -> list[CheckResult]:
        """Run every check; returns the results (also kept in ``results``)."""
        try:
            self.boot()
            self.warm_up()
            self.identity()
            self.status_cycle()
            self.idle_heartbeat()
            self.status_on_change()
            self.lifecycle()
            self.watchdog()
            self.sync_supervision()
            self.new_master()
            self.e2e()
            self.ranges()
            self.safe_state()
            self.go_to(NodeState.DISABLED)
        except NodeSilent as exc:
            self.add("bus: the node answers", False, "-", str(exc))
        except SetupFailed as exc:
            self.add("suite: could not go on", False, "-", str(exc))
        self.sync_answers()
        self.own_frames()
        return self.results


def run_suite(tester: Tester, settings: SuiteSettings | None = None) -> list[CheckResult]:
    return Suite(tester, settings or SuiteSettings()).run_all()
