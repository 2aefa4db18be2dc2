"""The bus at a glance in a terminal: every message decoded, its rate, its E2E status, the nodes.

:class:`BusTable` takes frames (a live bus or a frame log), never sends one,
checks each with an E2E receiver of its own per message as a receiving node
would, decodes the ones that pass with the DBC, and renders a table: per
message its id, frames per second over the last refresh, the E2E status of
its frames since the last refresh (the worst; ``NO_NEW_DATA`` when a cyclic
message sent nothing), how many were refused since the start, and its
signals (quantities with their units, enumerations, statuses and identities
as labels: :mod:`dyrac.telemetry.labels`); above it each node's status and
identity, below it the error counts. No Rerun, no display: it runs over ssh.

``dyrac top`` redraws it in place with ANSI escapes on a terminal, and prints
it as plain text every refresh otherwise (``--plain``, a pipe, a log file).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from dyrac.dbc import MessageCodec, Protocol
from dyrac.dbc.e2e import APPLICABLE, REFUSED, E2EReceiver, E2EStatus

from .health import NO_NEW_DATA, SEVERITY
from .labels import MessageView, message_view

_GREEN, _AMBER, _RED, _GREY, _BOLD, _RESET = "\x1b[32m", "\x1b[33m", "\x1b[31m", "\x1b[90m", "\x1b[1m", "\x1b[0m"
_STATUS_COLOR = {E2EStatus.OK.name: _GREEN, E2EStatus.OK_SOME_LOST.name: _AMBER, E2EStatus.REPEATED.name: _RED,
                 E2EStatus.WRONG_SEQUENCE.name: _RED, E2EStatus.ERROR.name: _RED, NO_NEW_DATA: _GREY}


@dataclass
class _Row:
    codec: MessageCodec
    view: MessageView
    e2e: E2EReceiver
    frames: int = 0
    refused: int = 0
    window: list[int] = field(default_factory=lambda: [0] * len(E2EStatus))
    values: tuple | None = None
    status: str = ""  #: the last window's label


class BusTable:
    """Decodes frames into a table; :meth:`feed` per frame, :meth:`render` per refresh.

    :param protocol: the compiled DBC.
    :param max_delta: largest counter jump accepted as frames lost (the bench's setting).
    """

    def __init__(self, protocol: Protocol, max_delta: int = 2) -> None:
        self.protocol = protocol
        self._rows = {c.frame_id: _Row(c, message_view(c), E2EReceiver(c.length, c.data_id, max_delta))
                      for c in sorted(protocol.messages, key=lambda c: c.frame_id)}
        self.frames = 0
        self.error_frames = 0
        self.unknown_ids = 0
        self._t0: float | None = None
        self.last_time = 0.0  #: s of capture time from the first frame
        self._window_t0 = 0.0
        self._window_frames: dict[int, int] = {}
        self.rates: dict[int, float] = {}

    def feed(self, msg: can.Message) -> None:
        self.frames += 1
        if self._t0 is None:
            self._t0 = msg.timestamp
        self.last_time = msg.timestamp - self._t0
        if msg.is_error_frame:
            self.error_frames += 1
            return
        row = self._rows.get(msg.arbitration_id)
        if row is None or msg.is_extended_id or msg.is_remote_frame:
            self.unknown_ids += 1
            return
        status = row.e2e.check(msg.data)
        row.frames += 1
        row.window[status] += 1
        self._window_frames[msg.arbitration_id] = self._window_frames.get(msg.arbitration_id, 0) + 1
        if status in REFUSED:
            row.refused += 1
        if status in APPLICABLE:
            row.values = row.codec.decode(msg.data)

    @property
    def window_start(self) -> float:
        """s of capture time where the current refresh window began."""
        return self._window_t0

    def refresh(self) -> None:
        """Close the refresh window: rates and E2E labels over the capture time since the last."""
        span = self.last_time - self._window_t0
        for fid, row in self._rows.items():
            n = self._window_frames.get(fid, 0)
            if span > 0:
                self.rates[fid] = n / span
            label = ""
            for status in reversed(SEVERITY):
                if row.window[status]:
                    label = status.name
                    break
            if not label and row.frames and row.codec.cycle_time_s and span >= 3 * row.codec.cycle_time_s:
                label = NO_NEW_DATA
            if label or not row.frames:
                row.status = label
            row.window = [0] * len(E2EStatus)
        self._window_frames = {}
        self._window_t0 = self.last_time

    def nodes(self) -> list[str]:
        """Each node's status and identity, as its frames last said."""
        out = []
        for row in self._rows.values():
            if row.view.status is not None and row.values is not None:
                node = row.codec.name.removesuffix("_STATUS").lower()
                text = row.view.labels(row.values)[row.codec.signals[row.view.status[0]].name]
                ident = next((r for r in self._rows.values() if r.view.identity is not None
                              and r.codec.name.removesuffix("_IDENTITY").lower() == node and r.values is not None), None)
                if ident is not None and ident.values is not None:
                    text += f", identity {ident.view.labels(ident.values)['identity']}"
                out.append(f"{node} {text}")
        return out

    def errors(self) -> dict[str, int]:
        rows = list(self._rows.values())
        return {"crc errors": sum(r.e2e.counts[E2EStatus.ERROR] for r in rows),
                "counter errors": sum(r.e2e.counts[E2EStatus.REPEATED] + r.e2e.counts[E2EStatus.WRONG_SEQUENCE]
                                      for r in rows),
                "lost frames": sum(r.e2e.counts[E2EStatus.OK_SOME_LOST] for r in rows),
                "error frames": self.error_frames, "unknown ids": self.unknown_ids}

    def render(self, title: str, width: int | None = None, color: bool = False) -> list[str]:
        """The table's lines (at most ``width`` characters each, None: any; colours as ANSI escapes)."""
        width = width or 1 << 30

        def paint(text: str, code: str) -> str:
            return f"{code}{text}{_RESET}" if color and code else text

        lines = [paint(title, _BOLD), f"{self.last_time:.3f} s, {self.frames} frames",
                 "nodes: " + ("; ".join(self.nodes()) or "none seen"),
                 f"{'message':<18} {'id':>5} {'rate/s':>8}  {'E2E':<14} {'frames':>8} {'refused':>7}  values"]
        out = [line[:width] for line in lines]
        for fid, row in self._rows.items():
            if not row.frames:
                continue
            values = ""
            if row.values is not None:
                labels = row.view.labels(row.values)
                values = "  ".join(row.view.quantity_text(row.values) + [f"{k} {v}" for k, v in labels.items()])
            status = row.status or "-"
            head = (f"{row.codec.name:<18} {fid:>5X} {self.rates.get(fid, 0.0):>8.1f}  {status:<14} "
                    f"{row.frames:>8} {row.refused:>7}  ")
            line = (head + values)[:width]
            if color:  # colour the status only (its place is fixed)
                at = head.index(status, 35)
                line = line[:at] + paint(status, _STATUS_COLOR.get(status, "")) + line[at + len(status):]
            out.append(line)
        out.append(("errors: " + ", ".join(f"{k} {v}" for k, v in self.errors().items()))[:width])
        return out
