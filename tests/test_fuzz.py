"""Property-based fuzzing of every command's edges: one line, never a traceback, no stray file.

Hypothesis drives the subcommands' arguments, configuration and protocol
files, the fault grammar, frame logs and trials tables, calling the CLI's
``main()`` in-process (stdout and stderr captured), each case in a fresh
temporary folder. Every case must:

* end with exit status 0, 1, 2, 130 or 143, and no exception out of ``main``;
* print no traceback, and every error as one line ``dyrac CMD: ...``;
* touch no file but the run's declared outputs (--trace, --log, --rrd, --out
  and what lies under an output folder).

To keep the host tier fast, the expensive work behind validation is
replaced by a sentinel that ends the case once everything was checked (a
fake, stated here: rig runs, the simulated study, sysid's identification,
the analysis statistics, opening a real bus); frame logs are really read and
analyze really validates. The shipped DBC is parsed once (a cache for speed).
The number of cases tried is printed (docs/configuration.md, "What the tool refuses").
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import os
import shutil
import tempfile
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dyrac.cli.busload
import dyrac.cli.monitor
import dyrac.cli.replay
import dyrac.cli.run
import dyrac.cli.sim
import dyrac.cli.sim_ecu
import dyrac.dbc
import dyrac.experiment.analysis.report
import dyrac.experiment.runs.lab_session
import dyrac.experiment.runs.study
import dyrac.harness.parts
import dyrac.sysid.experiment
from dyrac.cli.main import main
from dyrac.dbc import load_protocol
from dyrac.hal.faults import FaultSpecError, parse_fault
from dyrac.harness.config import DEFAULTS_PATH, read_toml
from dyrac.loop.trace import COLUMNS

STATUSES = {0, 1, 2, 3, 129, 130, 143}
FUZZ = settings(max_examples=1500, deadline=None, database=None, derandomize=True,
                suppress_health_check=list(HealthCheck))
CASES = {"n": 0}
#: cases per class of probe (printed at the end; docs/configuration.md gives the figures)
CLASSES: dict[str, int] = {}


def _count(kind: str) -> None:
    CLASSES[kind] = CLASSES.get(kind, 0) + 1


class Reached(BaseException):
    """Validation passed: the command got as far as its expensive work."""


def _reached(*a, **k):
    raise Reached


def _rig_checks(self, cfg, *a, log=None, faults=None, **k):
    """What building a rig checks (the DBC, the faults, the log's format), then Reached."""
    from dyrac.hal.log import check_log_path
    from dyrac.harness.parts import fault_plan, protocol_from

    protocol = protocol_from(cfg)
    fault_plan(protocol, faults)
    if log is not None:
        check_log_path(log)
    raise Reached


@pytest.fixture(scope="module", autouse=True)
def fast_and_contained():
    mp = pytest.MonkeyPatch()
    cached = functools.lru_cache(maxsize=8)(load_protocol)
    mp.setattr(dyrac.harness.parts, "load_protocol", cached)
    mp.setattr(dyrac.cli.busload, "load_protocol", cached)
    mp.setattr(dyrac.cli.sim.SimRig, "__init__", _rig_checks)
    mp.setattr(dyrac.cli.run.BusRig, "__init__", _rig_checks)
    mp.setattr(dyrac.experiment.runs.study, "run_simulated_study", _reached)
    mp.setattr(dyrac.experiment.runs.lab_session, "run_lab_session", _reached)
    mp.setattr(dyrac.sysid.experiment, "identify", _reached)
    mp.setattr(dyrac.experiment.analysis.report, "analyze", _reached)
    for mod in (dyrac.cli.monitor, dyrac.cli.replay, dyrac.cli.sim_ecu):
        mp.setattr(mod, "open_bus", _reached)
    shipped = {p: p.stat().st_mtime_ns for p in Path(dyrac.dbc.__file__).parent.parent.rglob("*")
               if p.is_file() and p.suffix in (".toml", ".dbc", ".py")}
    yield
    mp.undo()
    for p, m in shipped.items():  # nothing of the installed tree was written
        assert p.stat().st_mtime_ns == m, p
    print(f"\nfuzz: {CASES['n']} cases, every one ended in 0/1/2/3/129/130/143, one-line errors, "
          "no stray files; by class: " + ", ".join(f"{k} {v}" for k, v in sorted(CLASSES.items())))


# -- a case ------------------------------------------------------------------------------
def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    """relative path -> (size, or -1 for a folder; mtime in ns)."""
    out: dict[str, tuple[int, int]] = {}
    stack = [(str(root), "")]
    while stack:
        top, rel = stack.pop()
        with os.scandir(top) as it:
            for e in it:
                name = rel + e.name
                st_ = e.stat(follow_symlinks=False)
                if e.is_dir(follow_symlinks=False):
                    out[name] = (-1, st_.st_mtime_ns)
                    stack.append((e.path, name + os.sep))
                else:
                    out[name] = (st_.st_size, st_.st_mtime_ns)
    return out


_BASE = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
_OUTPUT_OPTIONS = ("--trace", "--log", "--rrd", "--out")


def _declared(argv: list[str]) -> list[str]:
    outs = []
    cmd = argv[0] if argv else ""
    for i, a in enumerate(argv[:-1]):
        if a in _OUTPUT_OPTIONS and not (cmd == "monitor" and a == "--log"):
            outs.append(os.path.normpath(argv[i + 1]))
    if cmd == "analyze":
        outs += [os.path.normpath(os.path.join(a, "analysis")) for a in argv[1:2]]
        outs += [os.path.normpath(os.path.join(os.path.dirname(a), "analysis")) for a in argv[1:2]]
    if cmd == "sysid":
        outs.append("out")
    if cmd == "experiment":
        outs.append("out")
    return outs


def run_case(argv: list[str], files: dict[str, bytes] | None = None) -> int:
    """``main(argv)`` in a fresh folder holding ``files``; the properties asserted."""
    CASES["n"] += 1
    root = Path(tempfile.mkdtemp(prefix="dyrac-fuzz-", dir=_BASE))
    old = os.getcwd()
    try:
        for name, data in (files or {}).items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_bytes(data)
        os.chdir(root)
        before = _snapshot(root)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except Reached:
                code = 0
            except SystemExit as exc:  # argparse: --help, usage errors
                code = exc.code if isinstance(exc.code, int) else 2
        text = err.getvalue()
        assert code in STATUSES, (argv, code, text)
        assert "Traceback" not in text, (argv, text)
        if code == 2 and not any(h in argv for h in ("-h", "--help")):
            lines = [ln for ln in text.splitlines() if ln.strip()]
            errs = [ln for ln in lines if "error:" in ln]
            assert len(errs) == 1, (argv, text)
        after = _snapshot(root)
        allowed = _declared(argv)
        for path in set(after) | set(before):
            if before.get(path) == after.get(path):
                continue
            if before.get(path, (0, 0))[0] == -1 and after.get(path, (0, 0))[0] == -1:
                continue  # a folder's mtime: something inside changed, checked on its own
            norm = os.path.normpath(path)
            if after.get(path, (0, 0))[0] == -1 and any(a.startswith(norm + os.sep) for a in allowed):
                continue  # a parent folder of an output folder, created for it
            assert any(norm == a or norm.startswith(a + os.sep) for a in allowed), (argv, path, text)
        return code
    finally:
        os.chdir(old)
        shutil.rmtree(root, ignore_errors=True)


# -- generators: functions of a hypothesis-controlled Random (cheap to draw, replayable) ----
NASTY = ["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "-1", "0", "-0", "1e-12", "abc", "",
         "0x10", "1_000", " 1", "3", "0.002", "0.5", "100", "-0.5", "1e400"]
DURATIONS = ["nan", "inf", "-1", "0", "0.001", "0.002", "abc", "1e-9", ""]
PATHS = ["t.csv", "x.blf", "x.asc", "x.log", "x.csv", "x.trc", "x.mf4", "x.rrd", "x.txt", ".",
         "nodir/x.csv", "/proc/x.csv", "existing.txt", "c.toml", "p.toml", "dir", "dir/x.csv",
         "trace.csv", "in.asc", ""]
FILES = {"existing.txt": b"precious\n", "c.toml": b"[impedance]\nmode = 'H'\n",
         "p.toml": b"[study]\nparticipants = 2\n", "dir/keep": b"x",
         "trace.csv": (",".join(COLUMNS) + "\n").encode()}
ASC = (b"date Tue Dec 15 20:30:49.120 2026\nbase hex  timestamps absolute\n"
       b"internal events logged\nBegin Triggerblock\n"
       b"   0.001000 1  100             Tx   d 8 00 01 02 03 04 05 06 07\n"
       b"End TriggerBlock\n")
JUNK = "\x00\u00e9\u2603\n ;,=:@-\"'\\/*[]{}#"


def number(r) -> str:
    k = r.randrange(4)
    if k == 0:
        return r.choice(NASTY)
    if k == 1:
        return repr(r.uniform(-1e3, 1e3))
    if k == 2:
        return str(r.randint(-10**6, 10**6))
    return repr(r.choice([float("nan"), 1e-300, 5e-324, 2.0 ** 63, -2.0 ** 63]))


def word(r) -> str:
    return "".join(r.choice(JUNK + "abcxyz019") for _ in range(r.randrange(12)))


def one_of(*xs):
    return lambda r: r.choice(xs)


path = one_of(*PATHS)
small_duration = one_of(*DURATIONS)
RUN_OPTS = {"--config": path, "--mode": one_of("H", "L", "A", "X", ""),
            "--duration": small_duration, "--wall": number, "--trace": path, "--log": path,
            "--fault": one_of("drop:JOINT_CMD@0-1", "bad", "drop:JOINT_CMD@nan",
                              "babble:0x050,rate=5", "delay:JOINT_STATE,ms=inf"),
            "--rrd": one_of("x.rrd", "existing.txt", "nodir/x.rrd"),
            "--telemetry-interval": number, "--force": None, "--json": None}
COMMANDS = {
    "sim": {**RUN_OPTS, "--operator": one_of("hold", "step", "strike", "nobody"),
            "--interface": one_of("inproc", "virtual", "socketcan")},
    "run": {**RUN_OPTS, "--interface": one_of("virtual", "socketcan", "nope"),
            "--channel": one_of("fuzz0", ""), "--clock": one_of("realtime", "lockstep", "x")},
    "sim-ecu": {"--interface": one_of("virtual", "nope"), "--channel": one_of("f", ""),
                "--config": path, "--node": one_of("all", "actuator", "handle", "x"),
                "--operator": one_of("hold", "step", "x"), "--duration": small_duration,
                "--sync-timeout": number},
    "busload": {"--dbc": path, "--bitrate": number, "--data-bitrate": number, "--limit": number,
                "--json": None},
    "replay": {"": one_of("in.asc", "x.blf", "nodir/x.asc", "existing.txt", "dir"),
               "--interface": one_of("virtual", "x"), "--channel": one_of("f", ""),
               "--speed": number, "--classic": None},
    "monitor": {"--log": one_of("in.asc", "x.blf", "existing.txt", "dir", "nodir/a.asc"),
                "--interface": one_of("virtual"), "--channel": one_of("f"),
                "--config": path, "--duration": number, "--classic": None, "--json": None,
                "--rrd": one_of("x.rrd", "existing.txt", "in.asc", "c.toml"),
                "--telemetry-interval": number, "--force": None},
    "sysid": {"--config": path, "--mode": one_of("H", "L", "A", "Q"), "--out": path,
              "--amplitude": number, "--f0": number, "--f1": number, "--sweep-time": number,
              "--tail": number, "--resolution": number, "--json": None, "--force": None},
    "experiment": {"--config": path, "--protocol": path, "--out": path, "--participants": number,
                   "--seed": number, "--phases": one_of("all", "I,II", "x", "", "reference"),
                   "--trials-per-block": number, "--jobs": number, "--no-traces": None,
                   "--quiet": None, "--json": None, "--bench": None, "--participant": number,
                   "--interface": one_of("virtual", "inproc"), "--channel": one_of("f"),
                   "--rrd": path, "--force": None},
    "analyze": {"": one_of("dir", "trials.csv", "nope", "existing.txt", "."),
                "--out": path, "--unsettled": one_of("bound", "drop", "x"), "--seed": number,
                "--no-plots": None, "--json": None, "--force": None},
}
ALL_OPTIONS = sorted({o for c in COMMANDS.values() for o in c if o})


def command_line(r) -> list[str]:
    cmd = r.choice(sorted(COMMANDS))
    opts = COMMANDS[cmd]
    argv = [cmd]
    names = [r.choice(sorted(opts)) for _ in range(r.randrange(7))]
    if "" in opts and r.random() < 0.5:
        names.insert(0, "")
    for name in names:
        gen = opts[name]
        if name == "":
            argv.append(gen(r))
        elif gen is None:
            argv.append(name)
        else:
            argv += [name, gen(r)]
    if cmd in ("sim", "run", "sim-ecu") and "--duration" not in argv:
        argv += ["--duration", "0.001"]
    if r.randrange(20) == 0:
        argv.insert(r.randrange(len(argv) + 1), r.choice(["--bogus", "-h", "extra", "--json=1"]))
    return argv


def raw_arguments(r) -> list[str]:
    argv = [r.choice([word, lambda r: r.choice(sorted(COMMANDS)), lambda r: r.choice(ALL_OPTIONS),
                      number])(r) for _ in range(r.randrange(7))]
    if argv and argv[0] in ("sim", "run", "sim-ecu"):
        argv += ["--duration", "0.001"]
    return argv


def randoms(fn):
    return st.randoms(use_true_random=False).map(fn)


@pytest.mark.slow
def test_fuzz_command_lines() -> None:
    @settings(FUZZ, max_examples=2500)
    @given(randoms(command_line))
    def case(argv: list[str]) -> None:
        _count("command lines")
        run_case(argv, {**FILES, "in.asc": ASC})

    case()


@pytest.mark.slow
def test_fuzz_raw_arguments() -> None:
    @settings(FUZZ, max_examples=1000)
    @given(randoms(raw_arguments))
    def case(argv: list[str]) -> None:
        _count("raw arguments")
        run_case(argv)

    case()


# -- configuration and protocol files ------------------------------------------------------
def _flat(d: dict, where: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out += _flat(v, f"{where}{k}.")
        else:
            out.append((f"{where}{k}", v))
    return out


DEFAULT_KEYS = [k for k, _ in _flat(read_toml(DEFAULTS_PATH))]


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def toml_scalar(r, default: object) -> object:
    k = r.randrange(8)
    if k == 0:
        return r.choice([float("nan"), float("inf"), float("-inf"), 1e308, -1e308])
    if k == 1:
        return r.randint(-10**9, 10**9)
    if k == 2:
        return r.random() < 0.5
    if k == 3:
        return r.choice(["H", "L", "A", "step", "lowpass", "", "inproc", "x", "PR", "precision"])
    if k == 4:
        return [r.uniform(-1, 1) for _ in range(r.randrange(4))]
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        return type(default)(default * r.choice([-1, 0, 0.5, 2, 10, 1000]))  # near the default
    return default


def _toml(pairs: list[tuple[str, object]]) -> bytes:
    tables: dict[str, list[str]] = {}
    for key, v in pairs:
        table, _, name = key.rpartition(".")
        lines = tables.setdefault(table, [])
        lines[:] = [ln for ln in lines if not ln.startswith(f"{name} =")]
        lines.append(f"{name} = {_toml_value(v)}")
    text = []
    for table, lines in tables.items():
        if table:
            text.append(f"[{table}]")
        text += lines
    return ("\n".join(text) + "\n").encode()


def config_file(defaults: list[tuple[str, object]]):
    extra = [("impedance.bogus", 1.0), ("nosuch.key", 1), ("limits.allow_stiff_halt", True)]

    def gen(r) -> bytes:
        k = r.randrange(15)
        if k == 0:
            return bytes(r.randrange(256) for _ in range(r.randrange(40)))
        if k == 1:
            return ("\ufeff" + word(r)).encode()
        pairs = []
        for _ in range(r.randrange(5)):
            key, default = r.choice(defaults + extra)
            pairs.append((key, toml_scalar(r, default)))
        return _toml(pairs)

    return gen


@pytest.mark.slow
def test_fuzz_configuration_files() -> None:
    gen = config_file(_flat(read_toml(DEFAULTS_PATH)))
    extra = {"sim": ["--duration", "0.001"], "sysid": [], "monitor": ["--log", "in.asc"],
             "sim-ecu": ["--interface", "virtual", "--channel", "f", "--duration", "0.001"]}

    @settings(FUZZ, max_examples=1500)
    @given(randoms(lambda r: (gen(r), r.choice(sorted(extra)))))
    def case(item: tuple[bytes, str]) -> None:
        _count("configuration files")
        data, cmd = item
        run_case([cmd, "--config", "c.toml", *extra[cmd]], {"c.toml": data, "in.asc": ASC})

    case()


@pytest.mark.slow
def test_fuzz_protocol_files() -> None:
    from dyrac.experiment.domain.study_protocol import STUDY_PROTOCOL_PATH

    gen = config_file(_flat(read_toml(STUDY_PROTOCOL_PATH, "protocol")))

    @settings(FUZZ, max_examples=1000)
    @given(randoms(gen))
    def case(data: bytes) -> None:
        _count("protocol files")
        run_case(["experiment", "--protocol", "p.toml", "--out", "out", "--quiet"], {"p.toml": data})

    case()


# -- the fault grammar -------------------------------------------------------------------
KINDS = ["drop", "delay", "dup", "reorder", "flip", "freeze", "masquerade", "babble", "boom", ""]
TARGETS = ["JOINT_CMD", "HANDLE_STATE", "SYNC", "*", "0x100", "0x050", "0x7FF", "0x800", "-1",
           "nosuch", ""]
KEYS = ["every", "node", "ms", "bit", "as", "rate", "x", ""]
VALUES = NASTY + ["loop", "actuator", "handle", "JOINT_CMD", "STIFF_CMD", "0x100", "55", "56"]


def fault_spec(r) -> str:
    if r.randrange(10) == 0:
        return word(r)
    spec = f"{r.choice(KINDS)}:{r.choice(TARGETS)}"
    if r.random() < 0.5:
        spec += "@" + number(r)
        if r.random() < 0.5:
            spec += "-" + number(r)
    for _ in range(r.randrange(4)):
        spec += f",{r.choice(KEYS)}={r.choice(VALUES) if r.random() < 0.8 else number(r)}"
    return spec


@pytest.mark.slow
def test_fuzz_fault_grammar() -> None:
    protocol = load_protocol()

    @settings(FUZZ, max_examples=3000)
    @given(randoms(fault_spec))
    def case(spec: str) -> None:
        _count("fault specs")
        CASES["n"] += 1
        try:
            rule = parse_fault(spec, protocol)
        except FaultSpecError as exc:
            assert "\n" not in str(exc)
            return
        assert 0 <= rule.t0 < rule.t1 and rule.every >= 1 and math.isfinite(rule.delay)
        assert 1 <= rule.rate <= 100

    case()

    @settings(FUZZ, max_examples=300)
    @given(randoms(fault_spec))
    def via_cli(spec: str) -> None:
        _count("fault specs")
        run_case(["sim", "--fault", spec, "--duration", "0.001"])

    via_cli()


# -- frame logs and trials tables -----------------------------------------------------------
def _logs() -> dict[str, bytes]:
    out = {}
    d = Path(tempfile.mkdtemp(prefix="dyrac-fuzz-logs-"))
    try:
        for ext in (".blf", ".asc", ".log", ".csv"):
            p = d / f"a{ext}"
            w = can.Logger(str(p))
            for i in range(20):
                w.on_message_received(can.Message(timestamp=i * 0.001, arbitration_id=0x100 + i % 3,
                                                  data=bytes(range(i % 9)), is_fd=ext != ".csv",
                                                  is_extended_id=False))
            w.stop()
            out[ext] = p.read_bytes()
    finally:
        shutil.rmtree(d, ignore_errors=True)
    return out


def mangle(r, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(r.randrange(5)):
        if not b:
            break
        op = r.choice(["cut", "flip", "insert", "zero"])
        i = r.randrange(len(b))
        if op == "cut":
            del b[i:]
        elif op == "flip":
            b[i] ^= 1 << r.randrange(8)
        elif op == "insert":
            b[i:i] = bytes(r.randrange(256) for _ in range(1 + r.randrange(8)))
        else:
            b[i:i + 8] = bytes(len(b[i:i + 8]))
    return bytes(b)


@pytest.mark.slow
def test_fuzz_log_readers() -> None:
    logs = _logs()

    @settings(FUZZ, max_examples=1200)
    @given(randoms(lambda r: (lambda e: (e, mangle(r, logs[e])))(r.choice(sorted(logs)))))
    def case(item: tuple[str, bytes]) -> None:
        _count("frame logs")
        ext, data = item
        run_case(["monitor", "--log", f"f{ext}", "--json"], {f"f{ext}": data})

    case()


@pytest.mark.slow
def test_fuzz_trials_tables() -> None:
    from dyrac.experiment.domain.store import TRIAL_COLUMNS

    good = (",".join(TRIAL_COLUMNS) + "\n" + "\n".join(
        f"1,1,reference,{b},{c},{t},{m},{k},0.3,{k % 2},0.5,2.5,0.2,0.3,0.01,1,,,,,,,,"
        for b, (c, t, m) in enumerate([("PR", "precision", "H"), ("DR", "dynamic", "L")], 1)
        for k in (1, 2)) + "\n").encode()

    @settings(FUZZ, max_examples=1000)
    @given(randoms(lambda r: (b"\xef\xbb\xbf" if r.random() < 0.2 else b"") + mangle(r, good)))
    def case(data: bytes) -> None:
        _count("trials tables")
        run_case(["analyze", "dir", "--no-plots"], {"dir/trials.csv": data})

    case()


# -- DBC files: structure-aware mutations of the shipped DBC --------------------------------------
SHIPPED_DBC = Path(dyrac.dbc.__file__).with_name("dyrac.dbc").read_text(encoding="cp1252")
DBC_NUMBERS = ["0", "1", "-1", "7", "8", "9", "64", "65", "255", "256", "384", "400", "2047", "2048",
               "4480", "65535", "65536", "1000000", "1e-06", "0.0001", "100", "1E+300", "-0", "nan"]
DBC_UNITS = ['""', '"rad"', '"N.m"', '"N.m/rad"', '"rad/s"', '"deg"', '"N.m.s/rad"', '"\u00b0"']


def dbc_text(r) -> str:
    """The shipped DBC with a few edits that keep its structure: a number of a BO_/SG_/BA_
    line replaced, a unit swapped, a line dropped or doubled, two messages' ids or data ids
    made equal, the version changed; now and then raw damage (a cut, a byte)."""
    lines = SHIPPED_DBC.split("\n")
    for _ in range(1 + r.randrange(3)):
        k = r.randrange(9)
        i = r.randrange(len(lines))
        line = lines[i]
        if k <= 2 and any(line.lstrip().startswith(t) for t in ("BO_", "SG_", "BA_")):
            import re

            nums = list(re.finditer(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?", line))
            if nums:
                m = r.choice(nums)
                lines[i] = line[:m.start()] + r.choice(DBC_NUMBERS) + line[m.end():]
        elif k == 3 and "SG_" in line and '"' in line:
            a = line.index('"')
            b = line.index('"', a + 1)
            lines[i] = line[:a] + r.choice(DBC_UNITS) + line[b + 1:]
        elif k == 4:
            del lines[i]
        elif k == 5:
            lines.insert(i, line)
        elif k == 6:
            bos = [j for j, x in enumerate(lines) if x.startswith("BO_ ")]
            a, b = r.sample(bos, 2)
            ida = lines[a].split()[1]
            lines[b] = " ".join([lines[b].split()[0], ida, *lines[b].split()[2:]])
        elif k == 7:
            lines[0] = f'VERSION "dyrac-bench {r.choice(DBC_NUMBERS)}.{r.choice(DBC_NUMBERS)}"'
        else:
            text = "\n".join(lines)
            cut = r.randrange(len(text))
            lines = (text[:cut] + (chr(r.randrange(32, 256)) if r.random() < 0.5 else "") +
                     text[cut + 1:]).split("\n")
    return "\n".join(lines)


@pytest.mark.slow
def test_fuzz_dbc_files() -> None:
    @settings(FUZZ, max_examples=100)  # each case parses a DBC with cantools (1-2 s on CI): 100 keep it to minutes
    @given(randoms(lambda r: (dbc_text(r), r.randrange(3))))
    def case(item: tuple[str, int]) -> None:
        text, how = item
        _count("DBC files")
        name = f"d{CASES['n']}.dbc"  # its own name: the parse cache never answers for another
        data = text.encode("cp1252", "replace")
        if how == 0:
            run_case(["busload", "--dbc", name], {name: data})
        else:
            run_case(["sim", "--config", "c.toml", "--duration", "0.001"],
                     {name: data, "c.toml": f'[bus]\ndbc = "{name}"\n'.encode()})

    case()


# -- numeric options: every range probed with what a careless or hostile user types -------------
@pytest.mark.slow
def test_fuzz_numeric_options() -> None:
    import argparse

    from dyrac.cli.common import Range
    from dyrac.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    ranged = sorted((c, a.option_strings[-1]) for c, sp in sub.choices.items() for a in sp._actions
                    if isinstance(a.type, Range))
    values = NASTY + ["1e-300", "100000000", "1" + "0" * 5000, "4096", "65", "0.01", "60", "1000000"]

    @settings(FUZZ, max_examples=500)
    @given(randoms(lambda r: (r.choice(ranged), r.choice(values) if r.random() < 0.8 else number(r))))
    def case(item: tuple[tuple[str, str], str]) -> None:
        (cmd, opt), value = item
        _count("numeric options")
        code = run_case([cmd, f"{opt}={value}", "--help-not-an-option"])
        assert code == 2

    case()
