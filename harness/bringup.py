"""Bring-up: is the bus sane and is every node there, healthy and speaking this DBC?

:func:`bring_up` opens nothing itself: it takes the bench's bus, listens for
``listen`` seconds, then asks every node for its identity, and returns a
:class:`BringUpReport`. It never sends SYNC, set points or a lifecycle request
that changes state (``IDENTIFY`` changes none), so it can run next to a
powered bench, before the loop.

What the interface tells, where it tells it:

* python-can: ``bus.protocol`` (CAN 2.0 / CAN FD) and ``bus.state``
  (error-active / passive / bus-off) for interfaces that implement it (most
  return a constant: then it is reported as not known);
* SocketCAN (Linux): ``ip -details -statistics -json link show`` gives the
  controller's state (ERROR-ACTIVE, ERROR-WARNING, ERROR-PASSIVE, BUS-OFF),
  its error counters, the nominal and data bit rates, FD mode and restarts;
  ``/sys/class/net/<channel>/`` its operstate, MTU (72 = CAN FD) and
  error statistics. A vcan has no bit timing (it is virtual);
* error frames received while listening (python-can's SocketCAN interface
  receives them by default).

Readiness: every reason the bench is not ready is one line in ``reasons``;
``warnings`` are what the engineer should know but does not stop a run. A node
whose frames fail E2E (a wrong data id or a bad CRC: ERROR; a counter out of
step: REPEATED, WRONG_SEQUENCE) is told from an absent node or one older than
the identity frame, and the line names the requirement it breaks
(``docs/protocol/requirements.md``): it is never ready.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import can

from dyrac.dbc import Fault, NodeState, Protocol
from dyrac.dbc.e2e import E2EStatus
from dyrac.hal.bus import BusConfig
from dyrac.hal.devices import BenchMaster, RemoteNode
from dyrac.hal.endpoint import Endpoint

from .rig import identity_findings

CYCLE_TOLERANCE = 0.20  #: measured status cycle (median interval) within +-20 % of the DBC's
BAD_CAN_STATES = {"ERROR-PASSIVE", "BUS-OFF", "STOPPED"}


def status_cycle(stamps: list[float]) -> tuple[float, float, float]:
    """(cycle, mean, max) in ms of the intervals between ``stamps`` (s, at least three).

    The cycle is the median interval: a stall of the machine (a late beat, a beat
    dropped) moves the mean and the max, not the period the node is set to send at.
    """
    import numpy as np

    iv = np.diff(np.asarray(stamps, dtype=float)) * 1e3
    return float(np.median(iv)), float(iv.mean()), float(iv.max())


@dataclass
class NodeReport:
    present: bool = False
    state: str | None = None
    faults: list[str] = field(default_factory=list)
    status_frames: int = 0
    cycle_ms: float | None = None  #: measured status cycle: the median interval
    cycle_mean_ms: float | None = None
    cycle_max_ms: float | None = None
    dbc_cycle_ms: float | None = None
    refused_frames: int = 0  #: status frames of the node that failed E2E here
    refused_identity: int = 0  #: identity frames of the node that failed E2E here
    e2e: dict[str, int] = field(default_factory=dict)  #: "<MESSAGE> <status>": frames refused, per status
    identity: str | None = None
    firmware_version: int | None = None
    identity_matches: bool | None = None


@dataclass
class BringUpReport:
    interface: dict[str, Any]
    nodes: dict[str, NodeReport]
    reasons: list[str]
    warnings: list[str]
    listen_s: float
    dbc: str
    identity: str

    @property
    def ready(self) -> bool:
        return not self.reasons

    def as_dict(self) -> dict[str, Any]:
        return {"ready": self.ready, "reasons": self.reasons, "warnings": self.warnings,
                "dbc": self.dbc, "identity": self.identity, "listen_s": self.listen_s,
                "interface": self.interface,
                "nodes": {k: dict(v.__dict__) for k, v in self.nodes.items()}}


def socketcan_link(channel: str, run_ip: bool = True) -> dict[str, Any]:
    """What Linux says about a SocketCAN network device (empty when it has none of it)."""
    out: dict[str, Any] = {}
    base = Path("/sys/class/net") / channel
    if base.is_dir():
        for name in ("operstate", "mtu"):
            try:
                text = (base / name).read_text().strip()
                out[name] = int(text) if name == "mtu" else text
            except (OSError, ValueError):
                pass
        stats = {}
        for name in ("rx_errors", "tx_errors", "rx_dropped", "tx_dropped", "rx_over_errors"):
            try:
                stats[name] = int((base / "statistics" / name).read_text())
            except (OSError, ValueError):
                pass
        if stats:
            out["statistics"] = stats
    ip = shutil.which("ip") if run_ip else None
    if ip:
        try:
            res = subprocess.run([ip, "-details", "-statistics", "-json", "link", "show", "dev", channel],
                                 capture_output=True, text=True, timeout=5)
            if res.returncode == 0 and res.stdout.strip():
                out.update(parse_ip_link(json.loads(res.stdout)))
        except (OSError, ValueError, subprocess.TimeoutExpired):
            pass
    return out


def parse_ip_link(doc: Any) -> dict[str, Any]:
    """The CAN facts of ``ip -details -statistics -json link show dev X`` output."""
    if not isinstance(doc, list) or not doc or not isinstance(doc[0], dict):
        return {}
    link = doc[0]
    out: dict[str, Any] = {}
    info = link.get("linkinfo") or {}
    kind = info.get("info_kind")
    if kind:
        out["kind"] = kind
    data = info.get("info_data") or {}
    if "state" in data:
        out["can_state"] = data["state"]
    if "berr_counter" in data:
        out["error_counters"] = {"tx": data["berr_counter"].get("tx"), "rx": data["berr_counter"].get("rx")}
    if "ctrlmode" in data:
        out["ctrlmode"] = list(data["ctrlmode"])
    bt = data.get("bittiming") or {}
    if "bitrate" in bt:
        out["bitrate"] = bt["bitrate"]
        if "sample_point" in bt:
            out["sample_point"] = bt["sample_point"]
    dbt = data.get("data_bittiming") or {}
    if "bitrate" in dbt:
        out["data_bitrate"] = dbt["bitrate"]
    if "restart_ms" in data:
        out["restart_ms"] = data["restart_ms"]
    xs = info.get("info_xstats") or {}
    for key in ("restarts", "bus_error", "error_warning", "error_passive", "bus_off"):
        if key in xs:
            out.setdefault("xstats", {})[key] = xs[key]
    return out


def interface_state(bus: can.BusABC, bc: BusConfig, protocol: Protocol) -> tuple[dict[str, Any], list[str], list[str]]:
    """(facts, reasons, warnings) about the interface itself."""
    facts: dict[str, Any] = {"interface": bc.interface, "channel": bc.channel,
                             "channel_info": getattr(bus, "channel_info", ""),
                             "opened_fd": bc.fd}
    reasons: list[str] = []
    warnings: list[str] = []
    try:
        facts["protocol"] = bus.protocol.name
    except (AttributeError, NotImplementedError):
        pass
    if type(bus).state is not can.BusABC.state:
        try:
            facts["bus_state"] = bus.state.name
        except (NotImplementedError, can.CanError):
            pass
    t = protocol.timing
    if t.fd and not bc.fd:
        reasons.append("interface: the DBC is CAN FD; the bus was opened without FD (bus.fd = false)")
    if bc.interface == "socketcan":
        link = socketcan_link(bc.channel)
        facts["link"] = link
        if link.get("operstate") == "DOWN":
            reasons.append(f"interface: {bc.channel} is down (ip link set {bc.channel} up)")
        mtu = link.get("mtu")
        if t.fd and mtu is not None and mtu < 72:
            reasons.append(f"interface: {bc.channel} has MTU {mtu}, CAN FD needs 72 "
                           f"(ip link set {bc.channel} type can ... fd on)")
        state = link.get("can_state")
        if state in BAD_CAN_STATES:
            reasons.append(f"interface: controller is {state}" + (
                f" (error counters tx {link['error_counters']['tx']}, rx {link['error_counters']['rx']})"
                if "error_counters" in link else ""))
        elif state == "ERROR-WARNING":
            warnings.append("interface: controller is ERROR-WARNING (error counters above 96)")
        if link.get("kind") == "can":
            if link.get("bitrate") not in (None, t.bitrate):
                reasons.append(f"interface: bit rate {link['bitrate']} bit/s, the DBC says {t.bitrate}")
            if t.fd and link.get("data_bitrate") not in (None, t.data_bitrate):
                reasons.append(f"interface: data bit rate {link['data_bitrate']} bit/s, the DBC says "
                               f"{t.data_bitrate}")
            if t.fd and "ctrlmode" in link and "FD" not in link["ctrlmode"]:
                reasons.append(f"interface: {bc.channel} is not in FD mode")
        elif link.get("kind") == "vcan":
            warnings.append(f"interface: {bc.channel} is a vcan (no bit timing, no error counters)")
    elif facts.get("bus_state") in ("PASSIVE", "ERROR"):
        reasons.append(f"interface: python-can reports the bus {facts['bus_state']}")
    if bc.interface not in ("socketcan",) and "bus_state" not in facts:
        facts["bus_state"] = None  # not reported by this interface
    if bc.bitrate is not None and bc.interface not in ("socketcan", "virtual", "inproc"):
        facts["configured_bitrate"] = bc.bitrate
    if bc.data_bitrate is not None:
        facts["configured_data_bitrate"] = bc.data_bitrate
    return facts, reasons, warnings


_REFUSED = (E2EStatus.ERROR, E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE, E2EStatus.STALE)
_MEANS = {"ERROR": "a wrong data id, a bad CRC or a wrong length", "REPEATED": "a repeated counter",
          "WRONG_SEQUENCE": "a counter out of sequence", "STALE": "another SYNC cycle"}


def _what_failed(e2e: dict[str, int], message: str) -> str:
    """``12 ERROR: a wrong data id, a bad CRC or a wrong length`` for one message's refused frames."""
    parts = []
    for key, n in e2e.items():
        msg, status = key.rsplit(" ", 1)
        if msg == message:
            parts.append(f"{n} {status}: {_MEANS.get(status, status)}")
    return "; ".join(parts)


class _Stamping:
    """The bus as the endpoint sees it, noting when each node's status frame arrived."""

    def __init__(self, inner: can.BusABC, ids: dict[int, str], stamps: dict[str, list[float]]) -> None:
        self.inner = inner
        self._ids = ids
        self._stamps = stamps

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None and not msg.is_error_frame:
            name = self._ids.get(msg.arbitration_id)
            if name is not None:
                self._stamps[name].append(msg.timestamp or time.time())
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def set_filters(self, filters: Any = None) -> None:
        self.inner.set_filters(filters)


def bring_up(bus: can.BusABC, bc: BusConfig, protocol: Protocol, max_delta: int = 2,
             listen: float = 0.5, identify_timeout: float = 0.3,
             require_identity: bool = False) -> BringUpReport:
    """Listen ``listen`` s, ask for identities, and report (see the module docstring)."""
    facts, reasons, warnings = interface_state(bus, bc, protocol)
    status_ids = {protocol.ACTUATOR_STATUS.frame_id: "actuator", protocol.HANDLE_STATUS.frame_id: "handle"}
    stamps: dict[str, list[float]] = {name: [] for name in status_ids.values()}
    # the endpoint uses a bus's recv, send and set_filters only: the stamping wrapper has them
    ep = Endpoint(cast(can.BusABC, _Stamping(bus, status_ids, stamps)), max_delta, "check")
    master = BenchMaster(ep, protocol)
    others = {"SYNC": ep.receiver(protocol.SYNC), "MASTER_STATUS": ep.receiver(protocol.MASTER_STATUS)}
    nodes: dict[str, RemoteNode] = {"actuator": master.actuator, "handle": master.handle}
    ep.install_filters()
    error_frames = 0

    def on_error(msg: can.Message) -> None:
        nonlocal error_frames
        error_frames += 1

    ep.on_error_frame = on_error
    end = time.monotonic() + listen
    while (remaining := end - time.monotonic()) > 0:
        ep.poll(min(remaining, 0.05))
    identities = master.identify(identify_timeout) if listen >= 0 else {}
    ep.poll(0.0)
    facts["error_frames"] = error_frames
    if error_frames:
        reasons.append(f"bus: {error_frames} error frames in {listen:g} s (wiring, termination, bit rate?)")
    for what, rx in others.items():
        if rx.updates or rx.e2e.counts[E2EStatus.ERROR]:
            reasons.append(f"bus: {what} frames from another master (a loop is already running?)")
    report_nodes: dict[str, NodeReport] = {}
    node_codec = {"actuator": protocol.ACTUATOR_STATUS, "handle": protocol.HANDLE_STATUS}
    ident_codec = {"actuator": protocol.ACTUATOR_IDENTITY, "handle": protocol.HANDLE_IDENTITY}
    all_counts = ep.e2e_counts()
    refused_e2e: dict[str, str] = {}  #: node -> what failed, for its identity line
    for name, node in nodes.items():
        r = NodeReport(dbc_cycle_ms=(node_codec[name].cycle_time_s or 0) * 1e3 or None)
        r.status_frames = node.status_updates
        for codec in (node_codec[name], ident_codec[name]):
            counts = all_counts.get(codec.name, {})
            for s in _REFUSED:
                if counts.get(s.name, 0):
                    r.e2e[f"{codec.name} {s.name}"] = counts[s.name]
        r.refused_frames = sum(v for k, v in r.e2e.items() if k.startswith(node_codec[name].name + " "))
        r.refused_identity = sum(v for k, v in r.e2e.items() if k.startswith(ident_codec[name].name + " "))
        r.present = r.status_frames > 0
        if r.present:
            st = node.status
            r.state = st.state.name
            r.faults = [str(f.name) for f in Fault if f in st.faults]
            ts = stamps[name]
            if len(ts) >= 3:
                r.cycle_ms, r.cycle_mean_ms, r.cycle_max_ms = status_cycle(ts)
            if st.state == NodeState.FAULT:
                reasons.append(f"{name}: in FAULT ({'|'.join(r.faults) or 'no fault bits'}); "
                               "clear the cause, the loop's start-up does not reset it")
            elif st.state == NodeState.ENABLED:
                reasons.append(f"{name}: already ENABLED (another master is driving it?)")
            if r.cycle_ms is not None and r.dbc_cycle_ms and \
                    abs(r.cycle_ms - r.dbc_cycle_ms) > CYCLE_TOLERANCE * r.dbc_cycle_ms:
                reasons.append(f"{name}: status every {r.cycle_ms:.1f} ms, the DBC says {r.dbc_cycle_ms:g} ms "
                               "(NODE-ST-1, NODE-ST-4)")
            elif r.cycle_ms is None:
                warnings.append(f"{name}: too few status frames to measure their cycle")
        elif r.refused_frames:
            reasons.append(f"{name}: present, but all its {r.refused_frames} {node_codec[name].name} frames "
                           f"failed E2E ({_what_failed(r.e2e, node_codec[name].name)}): breaks NODE-E2E-1")
        else:
            reasons.append(f"{name}: absent (no {node_codec[name].name} in {listen:g} s)")
        if r.present and r.refused_frames:
            reasons.append(f"{name}: {r.refused_frames} of its {node_codec[name].name} frames failed E2E "
                           f"({_what_failed(r.e2e, node_codec[name].name)}): breaks NODE-E2E-1")
        if r.refused_identity:
            refused_e2e[name] = (f"{r.refused_identity} {ident_codec[name].name} frames failed E2E "
                                 f"({_what_failed(r.e2e, ident_codec[name].name)}): breaks NODE-E2E-1")
        ident = identities.get(name)
        if ident is not None:
            r.identity = str(ident.protocol)
            r.firmware_version = ident.firmware_version
            r.identity_matches = ident.protocol == protocol.identity
        report_nodes[name] = r
    # a node whose identity frames failed E2E answered: it is not silent, nor older than the frame
    for name, what in refused_e2e.items():
        if identities.get(name) is None:
            reasons.append(f"{name}: answered IDENTIFY, but {what}; not an absent or older node")
        else:
            reasons.append(f"{name}: {what}")
    bad, silent = identity_findings(protocol, {k: v for k, v in identities.items()
                                               if (report_nodes[k].present or v is not None)
                                               and not (v is None and k in refused_e2e)})
    reasons += [line + " (NODE-ID-1)" for line in bad]
    if require_identity:
        reasons += silent
    else:
        warnings += [s + "; dyrac run will warn and run (--require-identity refuses)" for s in silent]
    return BringUpReport(facts, report_nodes, reasons, warnings, listen, protocol.path.name,
                         str(protocol.identity))
