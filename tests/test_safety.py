"""Safety under faults, measured in lockstep: blackout, stale feedback, corruption, limits, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dyrac.dbc import E2EStatus, Fault, NodeState
from dyrac.harness.rig import SimRig
from dyrac.harness.config import ConfigError, load_config
from dyrac.hal.faults import FaultSpecError, parse_fault
from dyrac.loop.controller import Commands
from dyrac.loop.limits import CommandLimiter, Limits
from dyrac.loop.trace import Trace

PERIOD = 0.001


def run(faults, seconds=2.0, operator="step", mode="A", **over):
    cfg = load_config(overrides={"operator.profile": operator, **over})
    trace = Trace()
    rig = SimRig(cfg, faults=faults)
    try:
        result = rig.run(cfg, seconds, mode=mode, trace=trace)
    finally:
        rig.close()
    return rig, result, trace.as_dict()


def events(result, kind, node=None):
    return [e for e in result.safety_events if e["kind"] == kind and (node is None or e["node"] == node)]


@pytest.mark.parametrize("what", [["JOINT_CMD"], ["STIFF_CMD"], ["JOINT_CMD", "STIFF_CMD"]])
@pytest.mark.slow
def test_setpoint_blackout_safe_state_within_10ms_and_latched(what):
    rig, result, d = run([f"drop:{w}@1.0-1.3" for w in what])
    act = rig.actuator
    fault_t = next(t for t, s, f in act.transitions if s == NodeState.FAULT)
    # the last valid set point went out in cycle 999 (t = 0.999 s)
    assert fault_t - 0.999 <= 0.010 + 1e-9
    assert Fault.SETPOINT_TIMEOUT in act.faults
    # latched: set points came back after the window (the loop's halt commands), still FAULT
    assert act.state == NodeState.FAULT
    assert "actuator FAULT (SETPOINT_TIMEOUT)" in result.stop_reason
    assert events(result, "fault_injected")[0]["t"] == pytest.approx(1.0)
    safe = events(result, "safe_state", "actuator")
    assert safe and safe[0]["t"] - 0.999 <= 0.010 + 1e-9


@pytest.mark.slow
def test_latched_until_fault_reset_and_reenable():
    cfg = load_config(overrides={"operator.profile": "hold"})
    with SimRig(cfg, faults=["drop:HANDLE_CMD@0.5-0.6"]) as rig:
        r1 = rig.run(cfg, 1.0)
        assert rig.handle.state == NodeState.FAULT and "handle FAULT" in r1.stop_reason
        # a new run without FAULT_RESET cannot enable the node
        cfg2 = load_config(overrides={"operator.profile": "hold", "loop.startup_timeout": 0.05})
        r2 = rig.run(cfg2, 0.3)
        assert r2.stop_reason.startswith("handle FAULT") or "start-up" in r2.stop_reason
        assert rig.handle.state == NodeState.FAULT
        from dyrac.dbc import NodeCommand, NodeTarget
        # an explicit fault reset, seen through before the next run starts
        rig.master.request(NodeTarget.ALL, NodeCommand.FAULT_RESET)
        rig.master.write(0, None)
        rig.service_nodes()
        rig.master.read(0)
        assert rig.handle.state == NodeState.DISABLED
        r3 = rig.run(cfg2, 0.3)
        assert r3.stop_reason is None
        assert rig.handle.state == NodeState.DISABLED  # enabled during the run, disabled after


@pytest.mark.parametrize("what", ["JOINT_STATE", "HANDLE_STATE", "STIFF_STATE"])
@pytest.mark.slow
def test_stale_feedback_detected_within_3_cycles(what):
    rig, result, d = run([f"drop:{what}@1.0-1.5"])
    assert result.stop_reason.startswith("feedback stale") and what in result.stop_reason
    halt = events(result, "safe_state", "loop")[0]
    assert halt["t"] <= 1.0 + 3 * PERIOD + 1e-9  # cycles 1000, 1001, 1002 missing -> halt at 1002
    assert events(result, "detected", "loop")[0]["detail"] == f"NO_NEW_DATA: {what}"
    # after the halt: zero handle torque, joint held, soft
    k_halt = int(round(halt["t"] / PERIOD))
    after = slice(k_halt + 1, None)
    assert np.all(d["handle_torque_cmd"][after] == 0.0)
    assert np.all(d["k_set"][after] == 10.0)
    assert np.ptp(d["joint_pos_set"][after]) == 0.0


# one rule per frame at a time (rules on the same frame compose: a copy of a frame whose
# original was corrupted is the genuine content arriving late, which no E2E profile can tell)
CORRUPTING = ["flip:*@1.75-1.95,every=9,node=loop", "flip:JOINT_STATE@0.6-1.6,every=5",
              "flip:HANDLE_STATE@0.6-0.95,every=7", "dup:JOINT_CMD@0.6-1.6,every=3",
              "dup:HANDLE_STATE@1.0-1.6", "freeze:STIFF_CMD@0.7-0.71",
              "freeze:JOINT_STATE@1.7-1.71",
              "masquerade:HANDLE_CMD@0.8-0.9,every=4,as=JOINT_CMD",
              "masquerade:HANDLE_STATE@1.65-1.66,as=JOINT_STATE",
              "reorder:STIFF_STATE@0.6-1.6,every=11"]


@pytest.mark.slow
def test_no_corrupted_replayed_or_masqueraded_frame_is_applied(monkeypatch):
    from dyrac.hal import endpoint as ep_mod

    seen: dict[int, tuple[E2EStatus, object]] = {}
    real_accept = ep_mod.RxFrame.accept

    def accept(self, msg):
        status = real_accept(self, msg)
        seen[id(msg)] = (status, msg)  # keeps msg alive: ids are not reused
        return status

    monkeypatch.setattr(ep_mod.RxFrame, "accept", accept)
    cfg = load_config(overrides={"operator.profile": "reach", "loop.stale_cycles": 50,
                                 "actuator.watchdog_timeout": 0.05, "handle.watchdog_timeout": 0.05,
                                 "safety.relaxed_timing": True})
    with SimRig(cfg, faults=CORRUPTING, track_faults=True) as rig:
        result = rig.run(cfg, 2.0, mode="H")
        produced = [m for b in rig.buses if getattr(b, "produced", None) for m in b.produced]
        received_ids = {rx.codec.frame_id for ep in (rig.master.endpoint, rig.actuator.endpoint,
                                                     rig.handle.endpoint) for rx in ep._rx.values()}
        assert len(produced) > 1000
        statuses = []
        for m in produced:
            entry = seen.get(id(m))
            if entry is None or entry[1] is not m:
                # only frames nobody receives (the loop's own heartbeat) reach no receiver
                assert m.arbitration_id not in received_ids, m
                continue
            statuses.append(entry[0])
        assert len(statuses) > 1000
        applied = [s for s in statuses if s <= E2EStatus.OK_SOME_LOST]
        assert applied == []  # not one frame a fault made was applied
        assert {"ERROR", "REPEATED"} <= {s.name for s in statuses}
    # repeated anomalies on one message (a bit flipped in every fifth JOINT_STATE) halt the run
    assert result.stop_reason.startswith("E2E anomalies: ") or "E2E_ERROR" in result.stop_reason
    counts = rig.actuator.endpoint.e2e_counts()
    assert counts["JOINT_CMD"]["ERROR"] > 0  # masquerade: wrong data id
    assert events(result, "detected")


@pytest.mark.slow
def test_duplicates_change_nothing():
    _, base, a = run([], seconds=1.5, operator="reach")
    _, dup, b = run(["dup:*@0.2-1.4,node=loop", "dup:*@0.2-1.4,node=actuator",
                     "dup:*@0.2-1.4,node=handle"], seconds=1.5, operator="reach")
    for col in a:
        assert np.array_equal(a[col], b[col]), col


def test_a_late_frame_is_missing_in_its_cycle_and_refused_when_it_comes():
    # JOINT_STATE of cycle 1000 arrives 2 ms late, after the one of cycle 1001
    rig, result, d = run(["delay:JOINT_STATE@1.0-1.001,ms=2"], seconds=1.5, mode="H")
    assert result.stop_reason is None
    assert result.missing_inputs == 1
    counts = rig.master.endpoint.e2e_counts()["JOINT_STATE"]
    assert counts["OK_SOME_LOST"] == 1 and counts["STALE"] == 1  # it carries cycle 1000


@pytest.mark.parametrize("message", ["JOINT_CMD", "STIFF_CMD", "HANDLE_CMD", "JOINT_STATE", "HANDLE_STATE"])
@pytest.mark.parametrize("ms", [256, 768])
def test_frames_delayed_by_whole_counter_periods_are_never_fresh_and_halt_the_run(message, ms):
    """A frame delayed by a whole number of 256 ms counter periods carries the counter a fresh
    one would; the SYNC cycle it carries does not match, so it is refused (STALE) and never
    applied, and three such frames of one message within eight put the receiver's owner into its
    safe state: the loop halts, an enabled node goes to FAULT (E2E_ERROR) and the loop halts on it."""
    rig, result, d = run([f"delay:{message}@0.3-1.2,ms={ms},every=2"], seconds=1.6, mode="H")
    sender_is_loop = message.endswith("_CMD")
    node = rig.handle if message == "HANDLE_CMD" else rig.actuator
    where = node.endpoint if sender_is_loop else rig.master.endpoint
    counts = where.e2e_counts()[message]
    assert counts.get("STALE", 0) >= 3  # the late frames that arrived were refused as stale
    assert "REPEATED" not in counts and "WRONG_SEQUENCE" not in counts  # the sequence never moved
    first_late = 0.3 + ms / 1000  # the first delayed frame arrives then
    halts = events(result, "safe_state", "loop")
    assert halts and halts[0]["t"] <= first_late + 0.008  # 3 anomalies in 6 frames, +1 cycle
    if sender_is_loop:
        assert result.stop_reason == f"{node.target.name.lower()} FAULT (E2E_ERROR)"
    else:
        assert result.stop_reason == f"E2E anomalies: {message} 3 in its last 8 frames (last STALE)"
    # until then the genuine frames were applied: no torque flipping between the limits
    torque = np.asarray(d["handle_torque_cmd"])
    assert np.sum(np.abs(np.diff(torque[300:round(first_late * 1000)])) > 5.0) == 0


@pytest.mark.slow
def test_a_frame_a_few_cycles_late_is_no_anomaly():
    # late by 5 ms, every second frame for 0.2 s: missing in its cycle, never an anomaly
    rig, result, d = run(["delay:JOINT_STATE@1.0-1.2,ms=5,every=2"], seconds=1.5, mode="H")
    assert result.stop_reason is None
    assert rig.master.endpoint.e2e_counts()["JOINT_STATE"]["STALE"] > 50


def test_three_late_cycles_are_stale_feedback():
    rig, result, d = run(["delay:JOINT_STATE@1.0-1.002,ms=3"], seconds=1.5, mode="H")
    assert result.stop_reason == "feedback stale: JOINT_STATE missing for 3 cycles"


@pytest.mark.slow
def test_babbling_node_and_bad_frames_are_counted_not_fatal():
    rig, result, d = run(["babble:0x050@1.0-1.2,rate=30"], seconds=2.0, mode="H")
    # an unknown id is filtered or counted: not fatal
    assert result.stop_reason is None
    assert d["handle_pos"][-1] == pytest.approx(0.3, abs=2e-3)
    # wrong-length garbage under a known id is refused, and repeated it is an anomaly: the
    # actuator goes to its safe state at the next SYNC, the loop halts on it
    rig, result, d = run(["babble:JOINT_CMD@1.3-1.35,rate=5"], seconds=2.0, mode="H")
    counts = rig.actuator.endpoint.e2e_counts()
    assert counts["JOINT_CMD"]["ERROR"] >= 3
    assert result.stop_reason == "actuator FAULT (E2E_ERROR)"
    safe = events(result, "safe_state", "actuator")
    assert safe and 1.3 <= safe[0]["t"] <= 1.302


def test_bad_fault_specs(protocol):
    for spec, msg in [("explode:JOINT_CMD", "must start with one of"), ("drop:NOPE", "unknown message"),
                      ("drop:JOINT_CMD@2-1", "window"), ("delay:JOINT_CMD,ms=x", "ms must be a number"),
                      ("masquerade:JOINT_CMD", "needs as="), ("drop:*,node=moon", "node must be"),
                      ("babble:*", "babble needs one id"), ("drop:0x900", "not an 11-bit id")]:
        with pytest.raises(FaultSpecError, match=msg):
            parse_fault(spec, protocol)
    with pytest.raises(ConfigError):
        SimRig(load_config(), faults=["drop:NOPE"])


# --- limits after the controller -------------------------------------------------------

LIMITS = Limits()
anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308]))


@settings(max_examples=10_000, deadline=None)
@given(tau=anything, q=anything, k=anything, b=anything, last=st.floats(-2.5, 2.5))
@pytest.mark.slow
def test_limited_commands_never_leave_their_limits(tau, q, k, b, last):
    lim = CommandLimiter(LIMITS, PERIOD, initial_joint=last)
    out = lim.apply(Commands(tau, q, k, b))
    if not all(math.isfinite(x) for x in (tau, q, k, b)):
        assert out is None  # the safe state instead
        return
    assert out is not None
    assert all(math.isfinite(x) for x in out)
    assert -LIMITS.handle_torque <= out.handle_torque <= LIMITS.handle_torque
    assert LIMITS.joint_min <= out.joint_pos_set <= LIMITS.joint_max
    assert abs(out.joint_pos_set - last) <= LIMITS.joint_slew_rate * PERIOD + 1e-12
    assert LIMITS.k_min <= out.k_set <= LIMITS.k_max
    assert 0.0 <= out.b_set <= LIMITS.b_max


@settings(max_examples=2_000, deadline=None)
@given(seq=st.lists(st.tuples(anything, anything, anything, anything), min_size=1, max_size=40))
@pytest.mark.slow
def test_limits_hold_over_sequences(seq):
    lim = CommandLimiter(LIMITS, PERIOD)
    prev = lim.last_joint
    for c in seq:
        out = lim.apply(Commands(*c))
        if out is None:
            continue
        assert abs(out.joint_pos_set - prev) <= LIMITS.joint_slew_rate * PERIOD + 1e-12
        prev = out.joint_pos_set


def test_nan_out_of_the_controller_halts_into_the_safe_state(monkeypatch):
    from dyrac.loop import controller as ctl_mod

    real = ctl_mod.TeleopController.update

    def poisoned(self, s, m, t, dt):
        state, cmd = real(self, s, m, t, dt)
        if t >= 1.0:
            cmd = cmd._replace(handle_torque=math.nan)
        return state, cmd

    monkeypatch.setattr(ctl_mod.TeleopController, "update", poisoned)
    rig, result, d = run([], seconds=1.5)
    assert "not finite" in result.stop_reason
    assert np.all(np.isfinite(d["handle_torque_cmd"]))
    assert np.all(d["handle_torque_cmd"][d["t"] >= 1.0] == 0.0)
    assert events(result, "safe_state", "loop")[0]["t"] == pytest.approx(1.0)


def test_an_exception_in_the_cycle_never_escapes(monkeypatch):
    from dyrac.loop import controller as ctl_mod

    real = ctl_mod.TeleopController.update

    def broken(self, s, m, t, dt):
        if t >= 0.7:
            raise ZeroDivisionError("boom")
        return real(self, s, m, t, dt)

    monkeypatch.setattr(ctl_mod.TeleopController, "update", broken)
    rig, result, d = run([], seconds=1.5)
    assert "internal error in cycle 700: ZeroDivisionError: boom" == result.stop_reason
    assert rig.actuator.state == NodeState.DISABLED  # the shutdown still disabled it


def test_no_new_data_is_counted(protocol):
    rig, result, d = run(["drop:JOINT_STATE@1.0-1.001"], seconds=1.2)
    rx = rig.master.actuator.rx_joint
    assert rx.e2e.counts[E2EStatus.NO_NEW_DATA] == 1
    assert result.stop_reason is None


@pytest.mark.parametrize("toml,mode,needle", [
    # the handle driven out of its range
    ("[operator.step]\namplitude = 3.0\nrise_time = 0.3\n", "A", "motion.position_limit"),
    # a step faster than any hand: the handle beyond its velocity limit
    ("[operator.step]\namplitude = 2.0\nrise_time = 0.01\n", "L", "motion.velocity_limit"),
    # slow enough to stay below every velocity limit: the tracking error grows beyond 2 rad
    ("[operator.step]\namplitude = 2.4\nrise_time = 0.2\n[limits]\njoint_slew_rate = 0.5\n", "H",
     "tracking error"),
])
def test_motion_beyond_the_envelope_halts_the_run(tmp_path, capsys, toml, mode, needle):
    import json

    from dyrac.cli.main import main

    conf = tmp_path / "c.toml"
    conf.write_text(toml)
    code = main(["sim", "--mode", mode, "--operator", "step", "--duration", "3", "--config", str(conf),
                 "--json"])
    out, err = capsys.readouterr()
    s = json.loads(out)
    assert code == 1 and s["stop_reason"].startswith("motion beyond the safety envelope: ")
    assert needle in s["stop_reason"] and "stopped: motion beyond the safety envelope" in err
    halts = [e for e in s["safety_events"] if e["kind"] == "safe_state" and e["node"] == "loop"]
    assert halts and "motion beyond the safety envelope" in halts[0]["detail"]
    assert s["cycles"] < 3000  # halted, not completed


def test_relaxed_timing_is_stated_in_the_summary(tmp_path, capsys):
    import json

    from dyrac.cli.main import main

    conf = tmp_path / "c.toml"
    conf.write_text("[loop]\nstale_cycles = 50\n[safety]\nrelaxed_timing = true\n")
    assert main(["sim", "--duration", "0.1", "--config", str(conf), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    overrides = [e for e in s["safety_events"] if e["kind"] == "override"]
    assert [e["detail"] for e in overrides] == [
        "relaxed timing (safety.relaxed_timing): loop.stale_cycles = 50 (envelope timing.stale_cycles = 10)"]
    conf.write_text("[loop]\nstale_cycles = 50\n")
    assert main(["sim", "--duration", "0.1", "--config", str(conf)]) == 2
    assert "loop.stale_cycles: 50 is beyond the safety envelope's timing.stale_cycles = 10" in \
        capsys.readouterr().err
