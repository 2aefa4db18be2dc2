"""The C reference actuator firmware against the Python side, bit for bit (host tier).

The firmware is built with its own build command (``make -C firmware``) and
its core is loaded through ``libdyracfw.so`` (tests/firmware.py). Every
message's codec, the E2E receiver, the actuator model and the whole actuator
node are compared with dyrac.dbc and dyrac.sim_ecu. The same firmware runs as
a SocketCAN process in tests/test_firmware_vcan.py.
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dyrac.dbc import Fault, NodeState, load_protocol
from dyrac.dbc.codec import EncodeError
from dyrac.dbc.e2e import LATE_CYCLES, E2EReceiver as PyReceiver, crc16
from dyrac.hal.endpoint import Endpoint, Frame
from dyrac.harness.rig import SimRig
from dyrac.sim_ecu.actuator import ActuatorNode as PyNode
from dyrac.sim_ecu.model import ActuatorModel as PyModel, ActuatorParams

from . import firmware as fw
from .helpers import second_run
from .golden.make_traces import case_config

PROTOCOL = load_protocol()
MESSAGES = {m.name: m for m in PROTOCOL.messages}


@pytest.fixture(scope="module", autouse=True)
def built():
    fw.build()


@pytest.mark.slow
def test_the_build_embeds_the_identity_python_computes():
    ident = PROTOCOL.identity
    assert fw.identity() == (ident.major, ident.minor, ident.dbc_hash)
    out = subprocess.run([str(fw.NODE_BINARY), "--identity"], capture_output=True, text=True, check=True)
    py = subprocess.run([sys.executable, "-m", "dyrac.dbc"], capture_output=True, text=True,
                        check=True)
    assert out.stdout == py.stdout == f"{ident.major} {ident.minor} 0x{ident.dbc_hash:08x}\n"


@pytest.mark.parametrize("args,needle", [
    ((), "--channel is required"),
    (("--channel",), "--channel needs an interface name"),
    (("--channel", "nosuch0"), "no such network interface"),
    (("--channel", "lo", "--sync-timeout", "0"), "--sync-timeout needs a positive number"),
    (("--channel", "lo", "--duration", "nan"), "--duration needs a positive number"),
    (("--channel", "lo", "--idle-heartbeat", "inf"), "--idle-heartbeat needs a positive number"),
    (("--channel", "lo", "--watchdog-timeout", "0.001"), "at least two SYNC periods"),
    (("--channel", "lo", "--max-delta-counter", "128"), "--max-delta-counter must be in 2..2 (NODE-E2E-4 and the safety envelope's"),
    (("--channel", "lo", "--max-delta-counter", "1"), "--max-delta-counter must be in 2..2"),
    (("--channel", "lo", "--max-delta-counter", "3"), "timing.max_delta_counter), got 3"),
    (("--channel", "lo", "--max-delta-counter", "99999999999999999999"), "--max-delta-counter must be in 2..2"),
    # every time option bounded by the envelope: no value reaches an integer conversion unbounded
    (("--channel", "lo", "--watchdog-timeout", "1e300"), "beyond the safety envelope's timing.watchdog_timeout"),
    (("--channel", "lo", "--sync-timeout", "0.05"), "--sync-timeout 0.05 is beyond the safety envelope's"),
    (("--channel", "lo", "--relaxed-timing", "--watchdog-timeout", "6"), "applies only on a vcan"),
    (("--channel", "lo", "--idle-heartbeat", "1e300"), "--idle-heartbeat must be at most 1 s"),
    (("--channel", "lo", "--duration", "1e300"), "--duration must be at most 1e7 s"),
    (("--bogus",), "unknown argument --bogus"),
])
def test_the_linux_node_rejects_bad_input_in_one_line_exit_2(args, needle):
    out = subprocess.run([str(fw.NODE_BINARY), *args], capture_output=True, text=True, timeout=10)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and needle in out.stderr and out.stderr.startswith("dyrac-actuator: error:")


def test_the_c_codec_covers_every_message_of_the_dbc():
    assert fw.library().dyrac_ffi_frame_count() == len(PROTOCOL.messages)
    for codec in PROTOCOL.messages:
        data = codec.encode(0, *(s.minimum for s in codec.signals))
        assert fw.decode(codec.frame_id, data) == codec.decode(data)


def _value(sig):
    span = sig.maximum - sig.minimum
    scale = sig.scale
    lo_n, hi_n = math.floor(sig.minimum / scale) - 3, math.ceil(sig.maximum / scale) + 3
    return st.one_of(
        st.floats(sig.minimum - 0.1 * span, sig.maximum + 0.1 * span),
        st.integers(lo_n, hi_n).map(lambda n: (n + 0.5) * scale),  # rounding ties
        st.integers(lo_n, hi_n).map(lambda n: n * scale),
        st.sampled_from([sig.minimum, sig.maximum, 0.0, -0.0, math.inf, -math.inf]),
    )


def _frame_values(codec):
    return st.tuples(st.integers(0, 255), st.tuples(*(_value(s) for s in codec.signals)))


@pytest.mark.parametrize("name", list(MESSAGES))
@pytest.mark.slow
def test_c_encoding_with_e2e_is_bytewise_the_python_codec(name):
    codec = MESSAGES[name]

    @settings(max_examples=150, deadline=None)
    @given(_frame_values(codec))
    def check(cv):
        counter, values = cv
        c = fw.encode(codec.frame_id, counter, values)
        assert c == codec.encode(counter, *values), (counter, values)
        assert fw.decode(codec.frame_id, c) == codec.decode(c)

    check()


@pytest.mark.parametrize("name", list(MESSAGES))
def test_c_decoding_of_any_payload_is_the_python_decoding(name):
    codec = MESSAGES[name]

    @settings(max_examples=100, deadline=None)
    @given(st.binary(min_size=codec.length, max_size=codec.length))
    def check(data):
        assert fw.decode(codec.frame_id, data) == codec.decode(data)

    check()


def test_nan_is_refused_by_both_and_a_wrong_length_by_c():
    codec = PROTOCOL.JOINT_CMD
    with pytest.raises(EncodeError):
        codec.encode(0, math.nan)
    assert fw.encode(codec.frame_id, 0, (math.nan,)) == -2
    assert fw.decode(codec.frame_id, codec.encode(0, 0.1)[:-1]) < 0


def test_the_comparison_sees_one_ulp_and_one_lsb():
    # the check above can fail: a value one LSB off changes the bytes
    codec = PROTOCOL.JOINT_STATE
    a = fw.encode(codec.frame_id, 7, (0.1, 0.2, 0.3, 0.4))
    b = codec.encode(7, 0.1 + 1e-6, 0.2, 0.3, 0.4)
    assert a != b and a == codec.encode(7, 0.1, 0.2, 0.3, 0.4)


# -- E2E ------------------------------------------------------------------------------

_OPS = st.lists(st.tuples(st.sampled_from(["next", "same", "skip", "jump", "crc", "len", "id", "reset"]),
                          st.integers(0, 255)), min_size=1, max_size=80)


@settings(max_examples=300, deadline=None)
@given(_OPS, st.integers(1, 5), st.integers(1, 4))
@pytest.mark.slow
def test_c_e2e_receiver_gives_the_python_statuses(ops, max_delta, resync):
    codec = PROTOCOL.JOINT_CMD
    other = PROTOCOL.STIFF_CMD
    py = PyReceiver(codec.length, codec.data_id, max_delta, resync)
    c = fw.E2EReceiver(codec.length, codec.data_id, max_delta, resync)
    counter = 0
    for op, arg in ops:
        if op == "reset":
            py.reset()
            c.reset()
            continue
        if op == "next":
            counter = (counter + 1) & 0xFF
        elif op == "skip":
            counter = (counter + 1 + arg % 3) & 0xFF
        elif op == "jump":
            counter = arg
        data = bytearray(codec.encode(counter, arg * 1e-3))
        if op == "crc":
            data[3 + arg % 4] ^= 1 << (arg % 8)
        elif op == "len":
            data = data[:-1] if arg % 2 else data + b"\0"
        elif op == "id":  # another message's data id
            body = bytes(data[2:])
            crc = crc16(body, other.data_id.to_bytes(2, "little"))
            data[0], data[1] = crc & 0xFF, crc >> 8
        assert c.check(bytes(data)) == py.check(bytes(data)), (op, arg, counter)


def test_the_e2e_comparison_can_fail():
    codec = PROTOCOL.JOINT_CMD
    py = PyReceiver(codec.length, codec.data_id, 2)
    c = fw.E2EReceiver(codec.length, codec.data_id, 3)  # a receiver set up differently
    got = [(c.check(codec.encode(n, 0.0)), py.check(codec.encode(n, 0.0))) for n in (0, 3)]
    assert got[0] == (0, 0) and got[1][0] != got[1][1]


# -- the actuator model ---------------------------------------------------------------

CASES = [(m, o) for m in ("H", "L", "A") for o in ("step", "reach", "strike")]
TOLERANCE = 1e-9


def _setpoints(mode: str, operator: str):
    """The set points the loop sent in the golden run of this case (tests/golden)."""
    golden = np.load(Path(__file__).parent / "golden" / "traces.npz")
    col = {str(c): i for i, c in enumerate(golden["columns"])}
    d = golden[f"{mode}_{operator}"]
    env = case_config(mode, operator)["environment"]
    return (d[:, col["joint_pos_set"]], d[:, col["k_set"]], d[:, col["b_set"]],
            env["wall_enabled"], env["wall_position"])


def _python_states(params, q, k, b, wall, xw):
    m = PyModel(params, 0.001, 10.0, 0.5)
    m.reset(0.0, 10.0, 0.5)
    m.wall_enabled, m.wall_position = wall, xw
    out = np.empty((len(q), len(fw.STATE_COLUMNS)))
    for i in range(len(q)):
        m.step(q[i], k[i], b[i])
        out[i] = (m.x, m.v, m.motor_position, m.motor_velocity, m.stiffness, m.damping,
                  m.spring_torque, float(m.contact))
    return out


def _c_states(params, q, k, b, wall, xw):
    m = fw.ActuatorModel(params, 0.001, 10.0, 0.5)
    m.reset(0.0, 10.0, 0.5)
    m.set_wall(wall, xw)
    return m.run(q, k, b)


@pytest.fixture(scope="module")
def setpoints():
    return {case: _setpoints(*case) for case in CASES}


@pytest.mark.parametrize("case", CASES, ids=[f"{m}-{o}" for m, o in CASES])
def test_c_model_states_match_sim_ecu_within_1e9(case, setpoints):
    q, k, b, wall, xw = setpoints[case]
    params = ActuatorParams()
    py = _python_states(params, q, k, b, wall, xw)
    c = _c_states(params, q, k, b, wall, xw)
    err = np.max(np.abs(py - c), axis=0)
    assert np.all(err <= TOLERANCE), dict(zip(fw.STATE_COLUMNS, err))
    assert np.array_equal(py[:, 7], c[:, 7])  # contact in the same cycles
    if wall:
        assert py[:, 7].any()  # the strike reached the wall: the contact paths ran


def test_the_model_comparison_can_fail(setpoints):
    q, k, b, wall, xw = setpoints[("A", "strike")]
    py = _python_states(ActuatorParams(), q, k, b, wall, xw)
    c = _c_states(ActuatorParams(contact_margin=0.01), q, k, b, wall, xw)  # sub-steps start later
    assert np.max(np.abs(py - c)) > TOLERANCE


# -- the whole node: the frames the Python actuator received, replayed into the C node --------

class _Tap:
    """Between the Python actuator node's endpoint and its bus: records what crosses."""

    def __init__(self, bus) -> None:
        self.bus = bus
        self.events: list[tuple[str, int, bytes]] = []

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None and not msg.is_error_frame:
            self.events.append(("rx", msg.arbitration_id, bytes(msg.data)))
        return msg

    def send(self, msg, timeout=None):
        self.events.append(("tx", msg.arbitration_id, bytes(msg.data)))
        return self.bus.send(msg, timeout)


NODE_CASES = [("H", "step", ()), ("L", "reach", ()), ("A", "strike", ()),
              ("A", "step", ("drop:JOINT_CMD@0.8-0.9",)),          # watchdog -> FAULT, the loop halts
              ("H", "step", ("flip:STIFF_CMD@0.6-0.7,every=4",)),  # corrupted set points refused
              ("H", "step", ("flip:STIFF_CMD@0.6-0.7,every=2",)),  # repeated: FAULT (E2E_ERROR)
              ("A", "reach", ("dup:JOINT_CMD@0.6-0.7", "freeze:SYNC@0.9-0.95"))]


def _record(mode, operator, faults):
    """A Python run: the Python actuator's boot identity frame, every frame it received and sent."""
    cfg = case_config(mode, operator)
    with SimRig(cfg, faults=list(faults)) as rig:
        ident = rig.actuator.identity_values()
        tap = _Tap(rig.actuator.endpoint.bus)
        rig.actuator.endpoint.bus = tap
        result = rig.run(cfg, 1.2)
    py_boot = [(PROTOCOL.ACTUATOR_IDENTITY.frame_id, PROTOCOL.ACTUATOR_IDENTITY.encode(0, *ident))]
    return result, py_boot, tap.events, rig.actuator


def _replay(mode, operator, faults):
    result, py_boot, events, py_node = _record(mode, operator, faults)
    node = fw.ActuatorNode()
    boot = node.boot()
    py_groups, c_groups = [], []
    for kind, fid, data in events:
        if kind == "rx":
            py_groups.append([])
            c_groups.append(node.frame(fid, data))
        else:
            py_groups[-1].append((fid, data))
    return result, py_groups, c_groups, node, py_node, boot, py_boot


@pytest.mark.parametrize("mode,operator,faults", NODE_CASES)
@pytest.mark.slow
def test_c_node_sends_the_python_nodes_frames_byte_for_byte(mode, operator, faults):
    result, py_groups, c_groups, node, py_node, boot, py_boot = _replay(mode, operator, faults)
    # 1.2 s: two state frames per cycle and the status (a run halted at 0.6 s: half of them)
    assert sum(map(len, py_groups)) > (1000 if "E2E_ERROR" in (result.stop_reason or "") else 1500)
    assert boot == py_boot  # the identity frame, at boot
    for i, (p, c) in enumerate(zip(py_groups, c_groups)):
        assert c == p, f"after received frame {i}"
    assert node.state == int(py_node.state) and node.faults == int(py_node.faults)
    assert node.rejected_requests == py_node.rejected_requests
    if faults and faults[0].startswith("drop"):
        assert result.stop_reason and "SETPOINT_TIMEOUT" in result.stop_reason


def test_c_node_identify_and_sync_lost():
    p = PROTOCOL
    node = fw.ActuatorNode()
    assert [i for i, _ in node.boot()] == [p.ACTUATOR_IDENTITY.frame_id]
    ident = node.frame(p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(0, 2, 5))
    assert [i for i, _ in ident] == [p.ACTUATOR_IDENTITY.frame_id]
    assert p.ACTUATOR_IDENTITY.decode(ident[0][1]) == (p.identity.major, p.identity.minor,
                                                       p.identity.dbc_hash, 1)
    assert node.frame(p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(1, 3, 5)) == []  # the handle's
    node.frame(p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(2, 0, 1))
    node.frame(p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(3, 0, 2))
    assert node.state == 3
    node._lib.dyrac_ffi_node_sync_lost(node._p)
    assert node.state == 4 and node.faults == 4
    assert p.ACTUATOR_STATUS.decode(node.take()[-1][1]) == (4, 4)


@pytest.mark.slow
def test_the_node_comparison_can_fail():
    # a C node with a slower watchdog does not send what the Python node sent
    result, py_groups, _, _, _, _, _ = _replay("A", "step", ("drop:JOINT_CMD@0.8-0.9",))
    cfg = case_config("A", "step")
    with SimRig(cfg, faults=["drop:JOINT_CMD@0.8-0.9"]) as rig:
        tap = _Tap(rig.actuator.endpoint.bus)
        rig.actuator.endpoint.bus = tap
        rig.run(cfg, 1.2)
    slow = fw.ActuatorNode(watchdog_timeout=0.05)
    slow.boot()
    c = [slow.frame(f, d) for k, f, d in tap.events if k == "rx"]
    assert len(c) == len(py_groups) and c != py_groups


# -- the whole node under property-generated frame sequences ----------------------------

class _ScriptBus:
    """Stands in for the Python node's bus: hands it one frame at a time, keeps what it sends."""

    def __init__(self) -> None:
        self.inbox: list = []
        self.sent: list[tuple[int, bytes]] = []

    def recv(self, timeout=None):
        return self.inbox.pop(0) if self.inbox else None

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data)))


def raw_frame(codec, counter: int, raws: tuple[int, ...]) -> bytes:
    """A frame with raw signal values as given (out of the DBC range if asked), E2E protected."""
    body = bytearray(struct.pack(codec.struct_format, 0, counter, *raws))
    crc = crc16(bytes(body[2:]), codec.data_id_le)
    body[0], body[1] = crc & 0xFF, crc >> 8
    return bytes(body)


_STEP = st.one_of(
    st.tuples(st.just("sync"), st.integers(1, 4)),
    st.tuples(st.just("ctrl"), st.tuples(st.sampled_from([0, 2, 3, 1]), st.integers(0, 7))),
    st.tuples(st.just("joint"), st.integers(-4_000_000, 4_000_000)),
    st.tuples(st.just("stiff"), st.tuples(st.integers(0, 65535), st.integers(0, 65535))),
    st.tuples(st.just("env"), st.tuples(st.integers(-4_000_000, 4_000_000), st.integers(0, 2))),
    st.tuples(st.just("bad"), st.sampled_from(["crc", "repeat", "skip", "stale", "late"])),
)


_ENABLE = [("ctrl", (0, 1)), ("ctrl", (2, 2)), ("sync", 1), ("joint", 100_000), ("stiff", (5000, 2000))]


@settings(max_examples=60, deadline=None)
@given(st.booleans(), st.lists(_STEP, min_size=1, max_size=100))
@pytest.mark.slow
def test_c_node_answers_any_frame_sequence_as_the_python_node(enable_first, steps):
    steps = (_ENABLE if enable_first else []) + steps
    p = PROTOCOL
    bus = _ScriptBus()
    py = PyNode(Endpoint(bus), p, p.SYNC.cycle_time_s)
    c = fw.ActuatorNode()
    assert c.boot() == bus.sent
    counters = {m: 0 for m in ("SYNC", "NODE_CTRL", "JOINT_CMD", "STIFF_CMD", "ENV_CFG")}
    cycle = 0
    last = None
    frames: list[tuple[int, bytes]] = []
    for kind, arg in steps:
        if kind == "sync":
            for _ in range(arg):
                frames.append((p.SYNC.frame_id, raw_frame(p.SYNC, counters["SYNC"], (cycle,))))
                counters["SYNC"] = (counters["SYNC"] + 1) & 0xFF
                cycle += 1
            continue
        if kind == "bad":
            if last is None:
                continue
            fid, data = last
            if arg == "crc":
                frames.append((fid, bytes([data[0] ^ 0x40]) + data[1:]))
            elif arg == "repeat":
                frames.append(last)
            elif arg == "skip":  # a counter jump beyond max_delta
                codec = p.by_id[fid]
                frames.append((fid, raw_frame(codec, (data[2] + 9) & 0xFF,
                                              struct.unpack(codec.struct_format, data)[2:])))
            else:  # the next counter, but another SYNC cycle: 256 cycles back, or the one before
                codec = p.by_id[fid]
                if codec.fresh:
                    raws = struct.unpack(codec.struct_format, data)[3:]
                    back = 256 if arg == "stale" else 1
                    name = codec.name
                    frames.append((fid, raw_frame(codec, counters[name], ((cycle - 1 - back) & 0xFFFF, *raws))))
                    counters[name] = (counters[name] + 1) & 0xFF
            continue
        name = {"ctrl": "NODE_CTRL", "joint": "JOINT_CMD", "stiff": "STIFF_CMD", "env": "ENV_CFG"}[kind]
        codec = getattr(p, name)
        raws = arg if isinstance(arg, tuple) else (arg,)
        if codec.fresh:  # a set point belongs to the last SYNC sent
            raws = ((cycle - 1) & 0xFFFF, *raws)
        last = (codec.frame_id, raw_frame(codec, counters[name], raws))
        counters[name] = (counters[name] + 1) & 0xFF
        frames.append(last)
    for i, (fid, data) in enumerate(frames):
        bus.sent.clear()
        bus.inbox.append(Frame(fid, data, True, True))
        py.endpoint.poll(0.0)
        assert c.frame(fid, data) == bus.sent, f"frame {i}: 0x{fid:03X} {data.hex()}"
    assert (c.state, c.faults, c.rejected_requests) == (int(py.state), int(py.faults), py.rejected_requests)


# -- the build: generated from the DBC, never stale -------------------------------------------

@pytest.mark.slow
def test_the_build_follows_the_dbc_and_refuses_stale_generated_code(tmp_path):
    dbc = tmp_path / "other.dbc"
    dbc.write_text(PROTOCOL.path.read_text().replace('BA_ "GenMsgCycleTime" BO_ 160 100;',
                                                     'BA_ "GenMsgCycleTime" BO_ 160 50;'))
    build = tmp_path / "build"
    make = ["make", "-C", str(fw.ROOT / "firmware"), "-s", "-j2", "OPT=-O0", f"BUILD={build}", f"DBC={dbc}"]
    subprocess.run(make, check=True, capture_output=True)
    ident = load_protocol(dbc).identity
    assert ident != PROTOCOL.identity
    out = subprocess.run([str(build / "dyrac-actuator"), "--identity"], capture_output=True, text=True)
    assert out.stdout == f"{ident.major} {ident.minor} 0x{ident.dbc_hash:08x}\n"
    assert "#define DYRAC_ENV_CFG_CYCLE_TIME_MS (50u)" in (build / "gen" / "dyrac.h").read_text()
    # a hand edit of generated code fails the build, and nothing is compiled from it
    frames = build / "gen" / "dyrac_frames.c"
    frames.write_text(frames.read_text().replace("rint(v / 1e-06)", "floor(v / 1e-06)", 1))
    out = subprocess.run(make, capture_output=True, text=True)
    assert out.returncode != 0
    assert "dyrac_frames.c is stale or edited by hand" in out.stderr


@pytest.mark.parametrize("back", [1, 2, 256, 512, 4096])
def test_c_node_never_applies_a_set_point_of_another_cycle(back):
    """Set points delayed by whole counter periods (256 cycles) carry the counter a fresh one
    would: the SYNC cycle they carry tells them apart, in the C node as in the Python node.
    Fed only such frames, an enabled node reaches its safe state on its watchdog (10 ms)."""
    p = PROTOCOL
    bus = _ScriptBus()
    py = PyNode(Endpoint(bus), p, p.SYNC.cycle_time_s)
    c = fw.ActuatorNode()
    c.boot()
    ctr = dict.fromkeys(("SYNC", "NODE_CTRL", "JOINT_CMD", "STIFF_CMD"), 0)

    def frame(name, *raws):
        codec = getattr(p, name)
        data = raw_frame(codec, ctr[name], raws)
        ctr[name] = (ctr[name] + 1) & 0xFF
        return codec.frame_id, data

    frames = [frame("NODE_CTRL", 0, 1), frame("NODE_CTRL", 0, 2)]
    for k in range(30):
        frames.append(frame("SYNC", k))
        carried = (k - back) & 0xFFFF if k >= 5 else k  # from cycle 5 on, every set point is late
        frames += [frame("JOINT_CMD", carried, 100_000), frame("STIFF_CMD", carried, 5000, 2000)]
    faulted_at = None
    for i, (fid, data) in enumerate(frames):
        bus.sent.clear()
        bus.inbox.append(Frame(fid, data, True, True))
        py.endpoint.poll(0.0)
        assert c.frame(fid, data) == bus.sent, f"frame {i}"
        if faulted_at is None and c.state == int(NodeState.FAULT):
            faulted_at = (i - 2) // 3  # the SYNC cycle
    assert c.faults == int(py.faults)
    assert py.endpoint.e2e_counts()["JOINT_CMD"]["STALE"] > 0
    if back <= LATE_CYCLES:  # only late: missing, and the watchdog sees to it
        assert c.faults == int(Fault.SETPOINT_TIMEOUT)
        assert faulted_at == 5 + 10 - 1  # the last fresh set point came in cycle 4: 10 ms later
    else:  # another cycle's frames: anomalies; three of one message (cycles 5, 6, 7) trip its
        assert c.faults == int(Fault.E2E_ERROR)  # window: FAULT at the next SYNC
        assert faulted_at == 8


def _c_suite(**node_options):
    from dyrac.conformance import Tester, TesterSettings, run_suite

    target = fw.CTarget(PROTOCOL, **node_options)
    try:
        return run_suite(Tester(PROTOCOL, target.tester_bus, "actuator", TesterSettings(), harness=target))
    finally:
        target.close()


def test_the_c_node_passes_the_whole_suite_on_a_simulated_clock():
    """The C core in this process, its own clock the harness's (as --sim does for the Python node):
    every check runs and passes, the boot, SYNC supervision and the idle heartbeat with their
    strict figures (no wall time, so no load can move them)."""
    results = _c_suite()
    failed = [f"{r.name}: {r.figure} ({r.detail})" for r in results if not r.passed]
    assert not failed, failed
    names = [r.name for r in results]
    assert len(names) == 70 and not any(r.skipped for r in results)
    for start in ("boot: the identity frame once", "boot: DISABLED by itself", "status: idle heartbeat",
                  "sync supervision: FAULT (SYNC_LOST) 10 ms"):
        assert any(n.startswith(start) for n in names), start


def test_a_second_conformance_run_against_the_live_c_node_passes():
    """The C core forgets the first tester's counters when its SYNC stops (NODE-E2E-9): a second
    tester, counters afresh, has its first SYNC answered and every check passes again."""
    target = fw.CTarget(PROTOCOL)
    try:
        first, second, tester = second_run(target, "actuator")
    finally:
        target.close()
    assert all(r.passed for r in first), [r.name for r in first if not r.passed]
    assert tester.latency[0] is not None
    assert [r.name for r in second if not r.passed and not r.skipped] == []


def test_a_c_node_with_a_long_sync_timeout_fails_sync_supervision():
    """The same checks fail the C core when its SYNC timeout is 30 ms, not the protocol's 10 ms."""
    failed = [r.name for r in _c_suite(sync_timeout=0.03) if not r.passed]
    assert any(n.startswith("sync supervision: FAULT (SYNC_LOST)") for n in failed), failed
    assert any(n.startswith("status: idle heartbeat") for n in failed), failed
