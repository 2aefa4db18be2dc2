"""Load the DBC, check it against what the code relies on, compile it."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Any

from .codec import BusTiming, DbcError, MessageCodec, compile_message  # BusTiming: re-exported
from .identity import identity_of
from .inputs import INPUT_LIMIT, InputError, read_input
from .semantics import check_semantics

DEFAULT_DBC = Path(__file__).with_name("dyrac.dbc")


class NodeState(enum.IntEnum):
    """Lifecycle state of a node (DBC value table ``NodeState``)."""

    BOOT = 0
    DISABLED = 1
    READY = 2
    ENABLED = 3
    FAULT = 4


class NodeCommand(enum.IntEnum):
    """Lifecycle request (DBC value table ``NodeCommand``)."""

    NONE = 0
    CONFIGURE = 1
    ENABLE = 2
    DISABLE = 3
    FAULT_RESET = 4
    IDENTIFY = 5  #: send the identity frame (no state change)


class NodeTarget(enum.IntEnum):
    """Addressee of a lifecycle request (DBC value table ``NodeTarget``)."""

    ALL = 0
    ACTUATOR = 2
    HANDLE = 3


class Fault(enum.IntFlag):
    """Fault bits carried in the ``Faults`` signal of every status frame."""

    SETPOINT_TIMEOUT = 1 << 0
    E2E_ERROR = 1 << 1
    SYNC_LOST = 1 << 2
    SETPOINT_LIMIT = 1 << 3
    INTERNAL = 1 << 4
    FEEDBACK_STALE = 1 << 5
    NODE_LOST = 1 << 6

    def describe(self) -> str:
        """The bits by name, ``|``-separated, or ``no faults``: the one way faults are written."""
        return "|".join(str(f.name) for f in Fault if f & self) or "no faults"


_FD_LENGTHS = frozenset(range(9)) | {12, 16, 20, 24, 32, 48, 64}

#: message name -> payload signal names the code uses, in frame order
REQUIRED: dict[str, tuple[str, ...]] = {
    "SYNC": ("Cycle",),
    "NODE_CTRL": ("Target", "Command"),
    "ENV_CFG": ("WallPos", "WallEnable"),
    "JOINT_CMD": ("PosSet",),
    "STIFF_CMD": ("KSet", "BSet"),
    "HANDLE_CMD": ("TorqueCmd",),
    "JOINT_STATE": ("MotorPos", "ToolPos", "ToolVel", "SpringTorque"),
    "STIFF_STATE": ("K", "B"),
    "HANDLE_STATE": ("Pos", "Vel", "Torque"),
    "MASTER_STATUS": ("State", "Faults"),
    "ACTUATOR_STATUS": ("State", "Faults"),
    "HANDLE_STATUS": ("State", "Faults"),
    "ACTUATOR_IDENTITY": ("ProtocolMajor", "ProtocolMinor", "DbcHash", "FirmwareVersion"),
    "HANDLE_IDENTITY": ("ProtocolMajor", "ProtocolMinor", "DbcHash", "FirmwareVersion"),
}

#: the SYNC-bound messages: each carries the SYNC cycle it belongs to (SyncCycle, bytes 3-4)
FRESH = ("JOINT_CMD", "STIFF_CMD", "HANDLE_CMD", "JOINT_STATE", "STIFF_STATE", "HANDLE_STATE")

#: message name -> (signal, enum) whose DBC value table must match the enum
_VALUE_TABLES = {
    "NODE_CTRL": (("Target", NodeTarget), ("Command", NodeCommand)),
    "MASTER_STATUS": (("State", NodeState),),
    "ACTUATOR_STATUS": (("State", NodeState),),
    "HANDLE_STATUS": (("State", NodeState),),
}


class Protocol:
    """The compiled DBC: one :class:`MessageCodec` per message.

    Codecs are attributes named after the messages (``protocol.JOINT_CMD``)
    and also listed in ``messages`` and ``by_id``. Fetch them once at set-up.
    """

    SYNC: MessageCodec
    NODE_CTRL: MessageCodec
    ENV_CFG: MessageCodec
    JOINT_CMD: MessageCodec
    STIFF_CMD: MessageCodec
    HANDLE_CMD: MessageCodec
    JOINT_STATE: MessageCodec
    STIFF_STATE: MessageCodec
    HANDLE_STATE: MessageCodec
    MASTER_STATUS: MessageCodec
    ACTUATOR_STATUS: MessageCodec
    HANDLE_STATUS: MessageCodec
    ACTUATOR_IDENTITY: MessageCodec
    HANDLE_IDENTITY: MessageCodec

    def __init__(self, db: Any, path: Path, budget: bool = True) -> None:
        self.path = path
        self.database = db
        self.messages: tuple[MessageCodec, ...] = tuple(compile_message(m, db) for m in db.messages)
        self.by_id: dict[int, MessageCodec] = {m.frame_id: m for m in self.messages}
        by_name = {m.name: m for m in self.messages}
        for name, signals in REQUIRED.items():
            codec = by_name.get(name)
            if codec is None:
                raise DbcError(f"{path.name}: message {name} is missing")
            if codec.signal_names != signals:
                raise DbcError(f"{path.name}: message {name} must carry signals {', '.join(signals)} "
                               f"(has {', '.join(codec.signal_names) or 'none'})")
            if codec.fresh != (name in FRESH):
                raise DbcError(f"{path.name}: message {name} must {'' if name in FRESH else 'not '}carry "
                               "SyncCycle (bits 24-39, after the Counter): the SYNC cycle it belongs to")
            setattr(self, name, codec)
        for name, tables in _VALUE_TABLES.items():
            codec = by_name[name]
            for signal, enum_type in tables:
                info = codec.signals[codec.signal_names.index(signal)]
                expected = {m.value: m.name for m in enum_type}
                if info.choices != expected:
                    raise DbcError(f"{path.name}: {name}.{signal} value table must be {expected}")
        attrs = db.dbc.attributes if db.dbc else {}

        def net(name: str, default: Any) -> Any:
            if name in attrs:
                return attrs[name].value
            definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
            return definition.default_value if definition is not None else default

        fd = str(net("BusType", "CAN")).replace(" ", "").upper() == "CANFD"
        bitrate = int(net("Baudrate", 500_000))
        data_bitrate = int(net("BaudrateCANFD", bitrate)) if fd else bitrate
        if bitrate <= 0 or data_bitrate <= 0:
            raise DbcError(f"{path.name}: Baudrate and BaudrateCANFD must be positive")
        for m in self.messages:
            if m.is_fd and not fd:
                raise DbcError(f"{path.name}: message {m.name} is CAN FD but BusType is not CAN FD")
            if m.is_fd and m.length not in _FD_LENGTHS:
                raise DbcError(f"{path.name}: message {m.name} has {m.length} bytes, not a CAN FD length")
            if not m.is_fd and m.length > 8:
                raise DbcError(f"{path.name}: message {m.name} has {m.length} bytes on classic CAN")
        self.timing = BusTiming(fd=fd, bitrate=bitrate, data_bitrate=data_bitrate)
        check_semantics(self, budget)  # what it means: ids, units, bit rates, load, cycles, version
        #: the loop's period, s: SYNC's cycle time (check_semantics refuses a DBC without one)
        self.period: float = float(self.SYNC.cycle_time_s or 0.0)
        self.identity = identity_of(self)  #: what a node built from this DBC announces

    def __repr__(self) -> str:
        return f"Protocol({self.path.name}, {len(self.messages)} messages)"


#: the largest DBC read (the shipped one is 10 kB)
DBC_LIMIT = INPUT_LIMIT


def _read_dbc(p: Path) -> str:
    """The DBC's text (cp1252, cantools' default), read by the rule every input is read by
    (:func:`~dyrac.dbc.inputs.read_input`)."""
    try:
        data = read_input(p, "DBC", DBC_LIMIT)
    except InputError as exc:
        raise DbcError(str(exc)) from None
    try:
        return data.decode("cp1252")
    except UnicodeDecodeError as exc:
        raise DbcError(f"{p}: does not parse as DBC: byte {exc.start} is not cp1252 text") from None


def load_protocol(path: str | Path | None = None, budget: bool = True) -> Protocol:
    """Parse and compile a DBC file (the shipped one by default).

    Raises :class:`DbcError` with a one-line message naming the file and the
    problem when it does not parse, lacks what the bench needs, or means
    something the bench cannot run on (:func:`~dyrac.dbc.semantics.check_semantics`;
    ``budget=False`` lets a bus load over the budget through, for ``dyrac busload``).
    """
    import cantools  # imported here: only set-up pays for it

    p = Path(path) if path is not None else DEFAULT_DBC
    text = _read_dbc(p)
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several types; all mean "does not parse"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbcError(f"{p}: does not parse as DBC: {first}") from None
    return Protocol(db, p, budget)
