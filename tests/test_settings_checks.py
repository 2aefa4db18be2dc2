"""Every setting checked against the frame carrying it and for safety; the fault grammar; operators."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from dyrac.cli.main import main
from dyrac.dbc import load_protocol
from dyrac.hal.faults import FaultSpecError, parse_fault
from dyrac.harness.config import ConfigError, load_config
from dyrac.harness.parts import CARRIED_BY, check_against_dbc
from dyrac.sim_ecu.operators import make_operator


@pytest.fixture(scope="module")
def protocol():
    return load_protocol()


def _checked(over: dict, protocol) -> None:
    check_against_dbc(load_config(None, over), protocol)


@pytest.mark.parametrize("key,value,message", [
    ("limits.handle_torque", 31.0, "limits.handle_torque: 31 is outside HANDLE_CMD.TorqueCmd's range"),
    ("handle.torque_limit", 1000.0, "handle.torque_limit: 1000 is outside HANDLE_STATE.Torque's range"),
    ("limits.halt_stiffness", 500.0, "limits.halt_stiffness: 500 is outside STIFF_CMD.KSet's range"),
    ("limits.halt_damping", 5.0, "limits.halt_damping: 5 is outside STIFF_CMD.BSet's range"),
    ("actuator.safe_damping", 50.0, "actuator.safe_damping: 50 is outside STIFF_STATE.B's range"),
    ("environment.wall_position", 3.5, "environment.wall_position: 3.5 is outside ENV_CFG.WallPos"),
    ("impedance.b_max", 2.5, "impedance.b_max: 2.5 is outside STIFF_CMD.BSet's range"),
])
def test_values_outside_their_signal(protocol, key, value, message) -> None:
    with pytest.raises(ConfigError, match=message.replace(".", r"\.").replace("(", r"\(")):
        _checked({key: value}, protocol)


def test_every_carried_key_is_a_setting_and_in_range_by_default(protocol) -> None:
    cfg = load_config()
    check_against_dbc(cfg, protocol)
    from dyrac.harness.config import get
    for key in CARRIED_BY:
        get(cfg, key)  # each names a real setting


def test_halt_and_safe_impedance_must_be_soft(protocol) -> None:
    for key in ("limits.halt_stiffness", "actuator.safe_stiffness"):
        with pytest.raises(ConfigError, match=rf"{key}: 100 is beyond the safety envelope's "
                           r"actuator\.soft_stiffness = 10 \(dyrac\.envelope\.toml\)"):
            _checked({key: 100.0}, protocol)
        # no setting loosens it, whatever else the file says (the low-impedance mode included)
        with pytest.raises(ConfigError, match="soft_stiffness"):
            _checked({key: 100.0, "impedance.k_low": 100.0}, protocol)
    _checked({"limits.halt_stiffness": 10.0}, protocol)  # as soft as the envelope: fine
    _checked({"limits.halt_stiffness": 5.0, "actuator.safe_damping": 0.2}, protocol)  # stricter: fine


@pytest.mark.parametrize("key,value,figure", [
    ("limits.halt_damping", 0.8, "actuator.soft_damping = 0.5"),
    ("actuator.safe_damping", 0.6, "actuator.soft_damping = 0.5"),
    ("actuator.stiffness_min", 20.0, "actuator.soft_stiffness = 10"),
    ("impedance.k_high", 140.0, "actuator.stiffness_max = 100"),
    ("limits.joint_max", 3.0, "actuator.joint_limit = 2.5"),
    ("limits.joint_min", -3.0, "actuator.joint_limit = 2.5"),
    ("limits.joint_slew_rate", 100.0, "actuator.slew_rate = 30"),
    ("bus.max_delta_counter", 20, "timing.max_delta_counter = 2"),
    ("loop.stale_cycles", 10000, "timing.stale_cycles = 10"),
    ("actuator.watchdog_timeout", 0.05, "timing.watchdog_timeout = 0.01"),
    ("handle.watchdog_timeout", 1.0, "timing.watchdog_timeout = 0.01"),
])
def test_settings_beyond_the_envelope_are_refused(protocol, key, value, figure) -> None:
    with pytest.raises(ConfigError, match=rf"^{key}: {value:g} is beyond the safety envelope's "
                       + figure.replace(".", r"\.")):
        _checked({key: value}, protocol)


def test_relaxed_timing_only_without_hardware_and_bounded(protocol) -> None:
    relax = {"loop.stale_cycles": 10000, "safety.relaxed_timing": True}
    _checked(relax, protocol)  # inproc: no hardware to move
    _checked({**relax, "bus.interface": "socketcan", "bus.channel": "vcan0"}, protocol)
    with pytest.raises(ConfigError, match="applies only on a bus without hardware.*socketcan can0"):
        _checked({**relax, "bus.interface": "socketcan", "bus.channel": "can0"}, protocol)
    with pytest.raises(ConfigError, match=r"override\.watchdog_timeout = 5 .*even with"):
        _checked({"actuator.watchdog_timeout": 9.0, "safety.relaxed_timing": True}, protocol)


def test_a_dbc_that_cannot_carry_the_safe_torque_is_refused(tmp_path: Path) -> None:
    from dyrac.dbc import DbcError

    text = Path(load_protocol().path).read_text()
    bad = text.replace('SG_ TorqueCmd : 40|16@1- (0.001,0) [-30|30]', 'SG_ TorqueCmd : 40|16@1- (0.001,0) [5|30]')
    assert bad != text
    p = tmp_path / "zero.dbc"
    p.write_text(bad)
    with pytest.raises(DbcError, match=r"HANDLE_CMD\.TorqueCmd's range \[5, 30\] N\.m cannot carry 0, "
                       r"the safety envelope's handle\.safe_torque = 0"):
        check_against_dbc(load_config(None, {"limits.handle_torque": 10.0}), load_protocol(p))
    conf = tmp_path / "c.toml"
    conf.write_text(f'[bus]\ndbc = "{p}"\n')
    code, err = _run(["sim", "--duration", "0.01", "--config", str(conf)])
    assert code == 2 and err.count("\n") == 1 and "cannot carry 0" in err


def test_torque_saturation_within_the_device(protocol) -> None:
    with pytest.raises(ConfigError, match="more than the handle device's torque_limit"):
        _checked({"limits.handle_torque": 8.0, "handle.torque_limit": 5.0}, protocol)
    _checked({"limits.handle_torque": 8.0, "handle.torque_limit": 25.0}, protocol)
    # a device that could take more is still commanded within the envelope
    with pytest.raises(ConfigError, match="handle.torque_limit = 10"):
        _checked({"limits.handle_torque": 20.0, "handle.torque_limit": 25.0}, protocol)


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def test_wall_beyond_the_frame_is_refused_not_clamped() -> None:
    code, err = _run(["sim", "--wall", "4", "--duration", "0.01"])
    assert code == 2 and "ENV_CFG.WallPos" in err and len(err.splitlines()) == 1


def test_nan_and_inf_options(tmp_path: Path) -> None:
    for argv in (["sim", "--duration", "nan"], ["sim", "--wall", "nan", "--duration", "0.01"],
                 ["busload", "--limit", "nan"], ["sysid", "--tail", "inf", "--out", str(tmp_path)],
                 ["replay", "x.blf", "--interface", "virtual", "--channel", "c", "--speed", "inf"]):
        code, err = _run(argv)
        assert code == 2, (argv, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("spec,message", [
    ("drop:JOINT_CMD@nan", "must be a finite number"),
    ("drop:JOINT_CMD@1-nan", "must be a finite number"),
    ("drop:JOINT_CMD@inf", "must be a finite number"),
    ("drop:JOINT_CMD,every=nan", "every must be an integer"),
    ("drop:JOINT_CMD,every=inf", "every must be an integer"),
    ("drop:JOINT_CMD,every=1.5", "every must be an integer"),
    ("drop:JOINT_CMD,every=2,every=3", "option 'every' given twice"),
    ("delay:JOINT_CMD,ms=nan", "must be a finite number"),
    ("delay:JOINT_CMD,ms=1e9", "ms must be > 0 and <= 10000"),
    ("babble:0x050,rate=1000000000", "rate must be 1..100"),
    ("flip:JOINT_CMD,bit=96", "bit must be 0..95"),
    ("flip:JOINT_CMD,bit=-1", "bit must be 0..95"),
    ("drop:0x123", "id 0x123 is not a message"),
    ("masquerade:JOINT_CMD,as=0x555", "id 0x555 is not a message"),
    ("masquerade:JOINT_CMD,as=JOINT_CMD", "never acts"),
    ("drop:JOINT_CMD,node=actuator", "JOINT_CMD is sent by loop, never by actuator"),
    ("drop:HANDLE_STATE,node=loop", "never by loop"),
])
def test_fault_grammar_refuses(protocol, spec, message) -> None:
    with pytest.raises(FaultSpecError, match=message):
        parse_fault(spec, protocol)


def test_fault_grammar_accepts(protocol) -> None:
    for spec in ("drop:JOINT_CMD@1.0-1.2", "babble:0x050@2-2.2,rate=50", "drop:JOINT_CMD@1-inf",
                 "flip:HANDLE_STATE@0.5-2,every=10", "masquerade:JOINT_CMD@1-1.1,as=STIFF_CMD",
                 "delay:JOINT_STATE@1-2,ms=3", "drop:*@1", "flip:JOINT_CMD,bit=55"):
        parse_fault(spec, protocol)


@pytest.mark.parametrize("name,params,message", [
    ("step", {"rise_time": -0.1}, "operator.step.rise_time: must be > 0"),
    ("step", {"start": -1.0}, "operator.step.start: must be >= 0"),
    ("reach", {"arm_stiffness": -40.0}, "operator.reach.arm_stiffness: must be >= 0"),
    ("strike", {"strike_time": 0.0}, "operator.strike.strike_time: must be > 0"),
    ("hold", {"arm_damping": float("nan")}, "operator.hold.arm_damping: must be a finite number"),
    ("chirp", {"f0": float("inf")}, "operator.chirp.f0: must be a finite number"),
])
def test_operator_parameters(name, params, message) -> None:
    with pytest.raises(ValueError, match=message):
        make_operator(name, params)


def test_operator_parameters_in_configuration(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[operator.reach]\nreaction_time = -0.2\n")
    code, err = _run(["sim", "--config", str(p), "--operator", "reach", "--duration", "0.01"])
    assert code == 2 and "operator.reach.reaction_time: must be >= 0" in err
    p.write_text("[operator.strike]\ntarget = 7.0\n")
    code, err = _run(["sim", "--config", str(p), "--operator", "strike", "--duration", "0.01"])
    assert code == 2 and "operator.strike.target: 7 rad is outside HANDLE_STATE.Pos" in err


def test_experiment_refuses_before_touching_the_folder(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[limits]\nhalt_stiffness = 80.0\n")
    out = tmp_path / "study"
    code, err = _run(["experiment", "--config", str(p), "--out", str(out), "--participants", "1"])
    assert code == 2 and "beyond the safety envelope's actuator.soft_stiffness" in err
    assert not out.exists()


def test_a_counter_jump_below_the_protocols_is_refused(protocol) -> None:
    """NODE-E2E-4: a step of 2 (one lost frame) MUST be taken, so 1 is no stricter setting: a node
    configured with it would fail conformance. The range refuses it in one line."""
    with pytest.raises(ConfigError, match=r"^bus\.max_delta_counter: must be >= 2 and <= 127, got 1$"):
        load_config(None, {"bus.max_delta_counter": 1})
