"""The parts of a rig, each built from the one configuration.

Every application (the CLI, the experiment, sysid, telemetry, the tests and
benchmarks) builds its protocol, bus settings, controller, loop settings,
limits, fault plan and simulated nodes here, so the same configuration gives
the same parts everywhere. :mod:`dyrac.harness.rig` puts them together.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dyrac.dbc import DbcError, Protocol, load_protocol
from dyrac.hal.bus import BusConfig
from dyrac.hal.endpoint import Endpoint
from dyrac.hal.events import SafetyLog
from dyrac.hal.faults import FaultPlan, FaultSpecError
from dyrac.loop.controller import ControllerParams, TeleopController
from dyrac.loop.impedance import ImpedanceParams, Law, make_law
from dyrac.loop.limits import CommandLimiter, Limits
from dyrac.loop.runner import LoopSettings
from dyrac.sim_ecu.operators import Operator, make_operator

from .config import ConfigError

if TYPE_CHECKING:  # the simulated nodes are imported where they are built (a loop alone needs none)
    from dyrac.sim_ecu.actuator import ActuatorNode
    from dyrac.sim_ecu.handle import HandleNode
    from dyrac.sim_ecu.model import ActuatorParams


def protocol_from(cfg: dict[str, Any]) -> Protocol:
    protocol = load_protocol(cfg["bus"]["dbc"] or None)
    check_against_dbc(cfg, protocol)
    return protocol


def _signal(protocol: Protocol, message: str, name: str) -> Any:
    codec = getattr(protocol, message)
    return codec.signals[codec.signal_names.index(name)]


#: configured values that go into a frame: key -> (message, signal)
CARRIED_BY: dict[str, tuple[str, str]] = {
    "impedance.k_high": ("STIFF_CMD", "KSet"), "impedance.k_low": ("STIFF_CMD", "KSet"),
    "impedance.k_max": ("STIFF_CMD", "KSet"), "impedance.k_min": ("STIFF_CMD", "KSet"),
    "impedance.b_high": ("STIFF_CMD", "BSet"), "impedance.b_low": ("STIFF_CMD", "BSet"),
    "impedance.b_max": ("STIFF_CMD", "BSet"),
    "limits.halt_stiffness": ("STIFF_CMD", "KSet"), "limits.halt_damping": ("STIFF_CMD", "BSet"),
    "actuator.safe_stiffness": ("STIFF_STATE", "K"), "actuator.safe_damping": ("STIFF_STATE", "B"),
    "limits.handle_torque": ("HANDLE_CMD", "TorqueCmd"),
    "handle.torque_limit": ("HANDLE_STATE", "Torque"),
    "limits.joint_min": ("JOINT_CMD", "PosSet"), "limits.joint_max": ("JOINT_CMD", "PosSet"),
    "environment.wall_position": ("ENV_CFG", "WallPos"),
}
#: operator positions the simulated handle reports (HANDLE_STATE.Pos)
_OPERATOR_POSITIONS = ("target", "start_position")


def check_against_dbc(cfg: dict[str, Any], protocol: Protocol) -> None:
    """Reject settings the frames cannot carry or that are not safe (one-line :class:`ConfigError`).

    * Every configured value that ends up in a frame (:data:`CARRIED_BY`) lies
      within that signal's range in the DBC (torque limits: their magnitude).
    * Every figure of the safety envelope (:func:`check_envelope`) holds.
    * The handle torque saturation is within the device's limit
      (``limits.handle_torque <= handle.torque_limit``).
    * Operator positions lie within HANDLE_STATE.Pos's range.
    """
    from .config import get

    for key, (message, name) in CARRIED_BY.items():
        sig = _signal(protocol, message, name)
        v = get(cfg, key)
        if not sig.minimum <= v <= sig.maximum:
            raise ConfigError(f"{key}: {v:g} is outside {message}.{name}'s range "
                              f"[{sig.minimum:g}, {sig.maximum:g}] {sig.unit} in {protocol.path.name}")
    lim = cfg["limits"]
    check_envelope(cfg, protocol)
    if lim["handle_torque"] > cfg["handle"]["torque_limit"]:
        raise ConfigError(f"limits.handle_torque: {lim['handle_torque']:g} N m is more than the "
                          f"handle device's torque_limit ({cfg['handle']['torque_limit']:g} N m)")
    pos = _signal(protocol, "HANDLE_STATE", "Pos")
    for profile, params in cfg["operator"].items():
        if not isinstance(params, dict):
            continue
        for key in _OPERATOR_POSITIONS:
            v = params.get(key)
            if v is not None and not pos.minimum <= v <= pos.maximum:
                raise ConfigError(f"operator.{profile}.{key}: {v:g} rad is outside HANDLE_STATE.Pos's "
                                  f"range [{pos.minimum:g}, {pos.maximum:g}]")
    if protocol.SYNC.cycle_time_s is None:
        raise DbcError(f"{protocol.path.name}: SYNC needs a GenMsgCycleTime (the loop period)")


#: configured values that may only be stricter than an envelope figure: key -> (figure, kind)
#: kind "max": value <= figure; "min": value >= -figure; "abs": |value| <= figure
ENVELOPE_BOUNDS: tuple[tuple[str, str, str], ...] = (
    ("bus.max_delta_counter", "timing.max_delta_counter", "max"),
    ("limits.halt_stiffness", "actuator.soft_stiffness", "max"),
    ("actuator.safe_stiffness", "actuator.soft_stiffness", "max"),
    ("actuator.stiffness_min", "actuator.soft_stiffness", "max"),
    ("limits.halt_damping", "actuator.soft_damping", "max"),
    ("actuator.safe_damping", "actuator.soft_damping", "max"),
    ("impedance.k_high", "actuator.stiffness_max", "max"),
    ("impedance.k_low", "actuator.stiffness_max", "max"),
    ("impedance.k_max", "actuator.stiffness_max", "max"),
    ("impedance.b_high", "actuator.damping_max", "max"),
    ("impedance.b_low", "actuator.damping_max", "max"),
    ("impedance.b_max", "actuator.damping_max", "max"),
    ("limits.joint_min", "actuator.joint_limit", "min"),
    ("limits.joint_max", "actuator.joint_limit", "max"),
    ("limits.joint_slew_rate", "actuator.slew_rate", "max"),
    ("limits.handle_torque", "handle.torque_limit", "max"),
)
#: timing figures a test on a bus without hardware may relax (safety.relaxed_timing), bounded
#: by the envelope's [override] table: key -> (figure, override figure)
RELAXABLE: tuple[tuple[str, str, str], ...] = (
    ("loop.stale_cycles", "timing.stale_cycles", "override.stale_cycles"),
    ("actuator.watchdog_timeout", "timing.watchdog_timeout", "override.watchdog_timeout"),
    ("handle.watchdog_timeout", "timing.watchdog_timeout", "override.watchdog_timeout"),
)
#: interfaces that reach no hardware (a vcan channel of socketcan neither)
_VIRTUAL_INTERFACES = ("inproc", "virtual", "unixcan")


def hardware_free(cfg: dict[str, Any]) -> bool:
    """Whether the configured bus can reach no hardware: inproc, virtual, unixcan, or a vcan channel."""
    b = cfg["bus"]
    interface, channel = str(b.get("interface") or ""), str(b.get("channel") or "")
    return interface in _VIRTUAL_INTERFACES or (interface == "socketcan" and channel.startswith("vcan"))


def relaxed(cfg: dict[str, Any]) -> list[str]:
    """The timing figures this configuration relaxes beyond the envelope (stated in the summary)."""
    from dyrac.dbc.envelope import load_envelope

    from .config import get

    env = load_envelope()
    out = []
    for key, figure, _ in RELAXABLE:
        limit = getattr(env, figure.replace(".", "_"))
        if get(cfg, key) > limit:
            out.append(f"{key} = {get(cfg, key):g} (envelope {figure} = {limit:g})")
    return out


def check_relaxable(name: str, v: float, figure: str, override: str, cfg: dict[str, Any],
                    switch: str = "safety.relaxed_timing", error: type[Exception] = ConfigError,
                    sep: str = ": ", hint: bool = False) -> None:
    """One relaxable timing figure within the envelope (one line naming the figure, otherwise).

    ``v`` at most the envelope's ``figure``; with the relax ``switch`` on (the
    configuration's ``safety.relaxed_timing``) and on a bus that reaches no
    hardware, at most its ``override`` figure. ``name`` and ``switch`` are how
    the user set them (a configuration key, or a command-line option); ``hint``
    names the switch in the first refusal.
    """
    from dyrac.dbc.envelope import load_envelope

    env = load_envelope()
    limit = getattr(env, figure.replace(".", "_"))
    if v <= limit:
        return
    top = getattr(env, override.replace(".", "_"))
    if not cfg.get("safety", {}).get("relaxed_timing", False):
        more = f" ({switch} on a bus without hardware allows up to {top:g})" if hint else ""
        raise error(f"{name}{sep}{v:g} is beyond {env.figure(figure)}: must be at most {limit:g}{more}")
    if not hardware_free(cfg):
        raise error(f"{name}{sep}{v:g} is beyond {env.figure(figure)}; {switch} applies only on a bus "
                    f"without hardware (inproc, virtual, unixcan, vcan), not "
                    f"{cfg['bus']['interface']} {cfg['bus']['channel']}")
    if v > top:
        raise error(f"{name}{sep}{v:g} is beyond {env.figure(override)}, even with {switch}")


def check_envelope(cfg: dict[str, Any], protocol: Protocol) -> None:
    """Refuse, in one line naming the figure, any setting looser than the safety envelope.

    * each of :data:`ENVELOPE_BOUNDS` is at most (or, for a lower limit, at least) its figure;
    * the timing of :data:`RELAXABLE` is within the envelope, or, with
      ``safety.relaxed_timing = true`` on a bus that reaches no hardware, within its
      ``[override]`` figures;
    * the DBC can carry every safe value: the handle's safe torque, the soft stiffness and
      damping and the joint limit lie within their signals' ranges.
    """
    from dyrac.dbc.envelope import load_envelope

    from .config import get

    env = load_envelope()
    for key, figure, kind in ENVELOPE_BOUNDS:
        v = get(cfg, key)
        limit = getattr(env, figure.replace(".", "_"))
        if (kind == "max" and v > limit) or (kind == "min" and v < -limit):
            bound = f"at least {-limit:g}" if kind == "min" else f"at most {limit:g}"
            raise ConfigError(f"{key}: {v:g} is beyond {env.figure(figure)}: must be {bound}")
    for key, figure, override in RELAXABLE:
        check_relaxable(key, get(cfg, key), figure, override, cfg)
    for message, signal, value, what in (
            ("HANDLE_CMD", "TorqueCmd", env.handle_safe_torque, "handle.safe_torque"),
            ("STIFF_CMD", "KSet", env.actuator_soft_stiffness, "actuator.soft_stiffness"),
            ("STIFF_CMD", "BSet", env.actuator_soft_damping, "actuator.soft_damping"),
            ("JOINT_CMD", "PosSet", env.actuator_joint_limit, "actuator.joint_limit"),
            ("JOINT_CMD", "PosSet", -env.actuator_joint_limit, "actuator.joint_limit")):
        sig = _signal(protocol, message, signal)
        if not sig.minimum <= value <= sig.maximum:
            raise DbcError(f"{protocol.path.name}: {message}.{signal}'s range [{sig.minimum:g}, "
                           f"{sig.maximum:g}] {sig.unit} cannot carry {value:g}, "
                           f"{env.figure(what)}")


def bus_config(cfg: dict[str, Any], protocol: Protocol | None = None) -> BusConfig:
    """The configured bus; bit rates from the DBC unless the configuration sets them.

    :raises ConfigError: the bus is opened classic (``bus.fd = false``,
        ``--no-fd``) but the DBC's frames are CAN FD.
    """
    b = cfg["bus"]
    timing = protocol.timing if protocol is not None else None
    if protocol is not None and not b["fd"]:
        fd_frames = [m for m in protocol.messages if m.is_fd]
        if fd_frames:
            longest = max(fd_frames, key=lambda m: m.length)
            raise ConfigError(f"bus.fd: the bus is opened as classic CAN, but {protocol.path.name}'s "
                              f"frames are CAN FD ({longest.name}: {longest.length} bytes); drop --no-fd")
    bitrate = b.get("bitrate") or (timing.bitrate if timing else None)
    data_bitrate = b.get("data_bitrate") or (timing.data_bitrate if timing and timing.fd else None)
    return BusConfig(interface=b["interface"], channel=b["channel"], fd=b["fd"],
                     bitrate=bitrate, data_bitrate=data_bitrate if b["fd"] else None,
                     options=dict(b.get("options", {})),
                     sample_point=b.get("sample_point", 80.0),
                     data_sample_point=b.get("data_sample_point", 80.0))


def make_controller(cfg: dict[str, Any], mode: str | None = None) -> TeleopController:
    c = cfg["controller"]
    params = ControllerParams(cm_kp=c["cm_kp"], cm_ki=c["cm_ki"], c1=c["c1"], c2=c["c2"],
                              velocity_filter=c["velocity_filter"],
                              velocity_cutoff_hz=c["velocity_cutoff_hz"])
    return TeleopController(params, law_from(cfg, mode))


def law_from(cfg: dict[str, Any], mode: str | None = None) -> Law:
    """The impedance law of ``mode`` (default: ``impedance.mode``), named by ``impedance.law``."""
    i = cfg["impedance"]
    params = ImpedanceParams(**{k: v for k, v in i.items() if k not in ("mode", "law")})
    return make_law(mode or i["mode"], params, i["law"])


def loop_settings(cfg: dict[str, Any], realtime: bool) -> LoopSettings:
    from dyrac.dbc.envelope import load_envelope

    env = load_envelope()
    lp = cfg["loop"]
    return LoopSettings(
        # real time: a deadline after SYNC; lockstep: no deadline, a bound on a node's silence
        read_timeout=lp["read_timeout_realtime"] if realtime else 0.0,
        node_timeout=0.0 if realtime else lp["read_timeout_lockstep"],
        stale_cycles=lp["stale_cycles"], startup_timeout=lp["startup_timeout"],
        halt_stiffness=cfg["limits"]["halt_stiffness"], halt_damping=cfg["limits"]["halt_damping"],
        wall_enabled=cfg["environment"]["wall_enabled"],
        wall_position=cfg["environment"]["wall_position"],
        position_limit=env.motion_position_limit, velocity_limit=env.motion_velocity_limit,
        tracking_error=env.motion_tracking_error)


def make_operator_from(cfg: dict[str, Any], name: str | None = None) -> Operator:
    name = name or cfg["operator"]["profile"]
    try:
        return make_operator(name, cfg["operator"].get(name, {}))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def limiter_from(cfg: dict[str, Any], period: float) -> CommandLimiter:
    i, lim = cfg["impedance"], cfg["limits"]
    return CommandLimiter(Limits(k_min=i["k_min"], k_max=i["k_max"], b_max=i["b_max"],
                                 joint_min=lim["joint_min"], joint_max=lim["joint_max"],
                                 joint_slew_rate=lim["joint_slew_rate"],
                                 handle_torque=lim["handle_torque"]), period)


def fault_plan(protocol: Protocol, specs: list[str] | tuple[str, ...] | None) -> FaultPlan:
    try:
        return FaultPlan.parse(list(specs or ()), protocol)
    except FaultSpecError as exc:
        raise ConfigError(str(exc)) from None


def actuator_params(cfg: dict[str, Any]) -> ActuatorParams:
    """The simulated actuator's physics from the ``[actuator]`` table."""
    from dyrac.sim_ecu.model import ActuatorParams

    a = cfg["actuator"]
    return ActuatorParams(inertia=a["inertia"], joint_cutoff_hz=a["joint_cutoff_hz"],
                          stiffness_cutoff_hz=a["stiffness_cutoff_hz"],
                          stiffness_min=a["stiffness_min"], stiffness_max=a["stiffness_max"],
                          damping_max=a["damping_max"],
                          wall_stiffness=a["wall_stiffness"], wall_damping=a["wall_damping"],
                          contact_substeps=a["contact_substeps"])


def actuator_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any],
                  events: SafetyLog | None = None,
                  node_class: type[ActuatorNode] | None = None) -> ActuatorNode:
    from dyrac.sim_ecu.actuator import ActuatorNode, ActuatorNodeConfig

    a = cfg["actuator"]
    params = actuator_params(cfg)
    node_cfg = ActuatorNodeConfig(model=params, watchdog_timeout=a["watchdog_timeout"],
                                  safe_stiffness=a["safe_stiffness"], safe_damping=a["safe_damping"])
    return (node_class or ActuatorNode)(endpoint, protocol, protocol.period, node_cfg, events)


def handle_node(endpoint: Endpoint, protocol: Protocol, cfg: dict[str, Any],
                operator: Operator, events: SafetyLog | None = None,
                node_class: type[HandleNode] | None = None) -> HandleNode:
    from dyrac.sim_ecu.handle import HandleNode, HandleNodeConfig
    from dyrac.sim_ecu.model import HandleParams

    h = cfg["handle"]
    node_cfg = HandleNodeConfig(model=HandleParams(inertia=h["inertia"], torque_limit=h["torque_limit"]),
                                watchdog_timeout=h["watchdog_timeout"], operator=operator)
    return (node_class or HandleNode)(endpoint, protocol, protocol.period, node_cfg, events)


def cycles_for(duration: float, period: float) -> int:
    """Whole cycles in ``duration`` s (at least one)."""
    return max(1, round(duration / period))
