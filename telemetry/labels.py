"""How decoded signals are shown: enumerations as labels, quantities by their unit (no Rerun here).

One rule for every view of the bus (the Rerun monitor, ``dyrac top``):

* a signal with a value table in the DBC (a node state, a command, a target,
  an on/off switch) is an enumeration: shown as its label (``ENABLED``,
  ``FAULT_RESET``), never as its number; an unknown number is ``? 7``;
* a status frame's ``State`` and ``Faults`` together are the node's status,
  in the one formatting of :func:`dyrac.hal.devices.status_text`
  (``FAULT (SETPOINT_TIMEOUT)``);
* an identity frame is one label, the protocol identity it announces and
  the firmware's version (``1.1 #fa3b3aba firmware 1``): a version number
  and a hash are not quantities to plot;
* every other signal is a quantity, plotted with the others of its message
  that share its unit (one axis per kind of quantity).

Colours of the labels (Rerun's state timelines): node states after what they
mean at the bench (FAULT red, ENABLED green, READY amber, DISABLED grey), E2E
statuses likewise (OK green, lost frames amber, refused frames orange, a CRC
error red, nothing received grey).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dyrac.dbc import MessageCodec, NodeState
from dyrac.dbc.e2e import E2EStatus
from dyrac.hal.devices import status_text

#: RGBA of each node state's lane
STATE_COLORS = {
    NodeState.BOOT.name: 0x5C6BC0FF,
    NodeState.DISABLED.name: 0x9E9E9EFF,
    NodeState.READY.name: 0xFFB300FF,
    NodeState.ENABLED.name: 0x43A047FF,
    NodeState.FAULT.name: 0xE53935FF,
}
#: RGBA of each E2E status's lane
E2E_COLORS = {
    E2EStatus.OK.name: 0x43A047FF,
    E2EStatus.OK_SOME_LOST.name: 0xFFB300FF,
    E2EStatus.REPEATED.name: 0xFB8C00FF,
    E2EStatus.WRONG_SEQUENCE.name: 0xF4511EFF,
    E2EStatus.ERROR.name: 0xE53935FF,
    E2EStatus.NO_NEW_DATA.name: 0x757575FF,
}
OTHER_COLOR = 0x8E24AAFF  #: a label with no colour of its own


def state_color(text: str) -> int:
    """The colour of a node status text (``FAULT (SETPOINT_TIMEOUT)`` is FAULT's)."""
    return STATE_COLORS.get(text.split(" ", 1)[0], OTHER_COLOR)


def unit_name(unit: str) -> str:
    """A DBC unit as the README writes units: ``N.m.s/rad`` -> ``N m s/rad``; none -> ``1``."""
    return unit.replace(".", " ") if unit else "1"


@dataclass
class MessageView:
    """How one message's signals are shown (indexes into the decoded payload values)."""

    codec: MessageCodec
    quantities: dict[str, list[int]] = field(default_factory=dict)  #: unit -> signals, DBC order
    enums: list[int] = field(default_factory=list)  #: signals with a value table
    status: tuple[int, int] | None = None  #: (State, Faults) of a status frame
    identity: tuple[int, int, int, int] | None = None  #: (major, minor, hash, firmware)

    @property
    def name(self) -> str:
        return self.codec.name

    def labels(self, values: tuple) -> dict[str, str]:
        """The labels of one decoded frame, by the name they are shown under.

        Status frames give ``State`` (the node's status text) and identity frames
        ``identity``; enumerated signals their own names.
        """
        out: dict[str, str] = {}
        sig = self.codec.signals
        if self.status is not None:
            i, j = self.status
            out[sig[i].name] = status_text(int(values[i]), int(values[j]), compact=True)
        if self.identity is not None:
            a, b, h, fw = self.identity
            out["identity"] = (f"{int(values[a])}.{int(values[b])} #{int(values[h]):08x} "
                               f"firmware {int(values[fw])}")
        for i in self.enums:
            out[sig[i].name] = enum_label(sig[i].choices, values[i])
        return out

    def label_names(self) -> list[str]:
        """The names :meth:`labels` gives, in order."""
        sig = self.codec.signals
        names = [sig[self.status[0]].name] if self.status is not None else []
        names += ["identity"] if self.identity is not None else []
        return names + [sig[i].name for i in self.enums]

    def quantity_text(self, values: tuple) -> list[str]:
        """``Name value unit`` of every quantity of one decoded frame."""
        sig = self.codec.signals
        return [f"{sig[i].name} {values[i]:.6g}" + (f" {sig[i].unit.replace('.', ' ')}" if sig[i].unit else "")
                for idx in self.quantities.values() for i in idx]


def enum_label(choices: dict[int, str], value: float) -> str:
    v = int(round(value))
    return str(choices.get(v, f"? {v}"))


_IDENTITY = ("ProtocolMajor", "ProtocolMinor", "DbcHash", "FirmwareVersion")


def message_view(codec: MessageCodec) -> MessageView:
    """The presentation of ``codec``'s signals (see the module docstring)."""
    view = MessageView(codec)
    names = codec.signal_names
    taken: set[int] = set()
    if names[:2] == ("State", "Faults") and codec.name.endswith("_STATUS"):
        view.status = (0, 1)
        taken |= {0, 1}
    if all(n in names for n in _IDENTITY) and codec.name.endswith("_IDENTITY"):
        major, minor, dbc_hash, firmware = (names.index(n) for n in _IDENTITY)
        view.identity = (major, minor, dbc_hash, firmware)
        taken |= set(view.identity)
    for i, s in enumerate(codec.signals):
        if i in taken:
            continue
        if s.choices:
            view.enums.append(i)
        else:
            view.quantities.setdefault(unit_name(s.unit), []).append(i)
    return view
