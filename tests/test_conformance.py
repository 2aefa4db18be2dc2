"""dyrac conformance: the suite passes the simulated nodes and fails every mutant on its own check."""

from __future__ import annotations

import ast
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from dyrac.cli.main import main
from dyrac.conformance import Suite, SuiteSettings, Tester, TesterSettings, run_suite
from dyrac.conformance.mutants import BY_NAME, MUTANTS
from dyrac.conformance.sim import SimTarget, run_against_sim
from dyrac.hal.bus import BusConfig, open_bus
from dyrac.harness.config import load_config
from dyrac.harness.parts import protocol_from
from dyrac.sim_ecu.runner import RunnerSettings

from .helpers import channel, second_run, serve_nodes

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("kind", ["actuator", "handle"])
@pytest.mark.slow
def test_the_simulated_nodes_pass_every_check(cfg, kind):
    results = run_against_sim(kind, cfg)
    failed = [f"{r.name}: {r.figure} ({r.detail})" for r in results if not r.passed]
    assert not failed, failed
    names = [r.name for r in results]
    # the whole node-state table, allowed and refused, plus the other groups
    assert sum(n.startswith("lifecycle: ") and "-->" in n for n in names) == 24
    for group in ("identity", "status", "sync", "watchdog", "e2e", "range", "safe state"):
        assert any(n.startswith(group + ":") for n in names), group


@pytest.mark.parametrize("mutant", MUTANTS, ids=[m.name for m in MUTANTS])
@pytest.mark.slow
def test_every_mutant_fails_the_check_meant_for_it(cfg, mutant):
    results = run_against_sim(mutant.node, cfg, mutant)
    failed = [r.name for r in results if not r.passed]
    assert any(n.startswith(mutant.meant) for n in failed), (mutant.name, failed)


@pytest.mark.parametrize("kind", ["actuator", "handle"])
def test_a_second_conformance_run_against_a_live_node_passes(cfg, kind):
    """The node forgot the first tester's counters when its SYNC stopped (NODE-E2E-9): the second
    tester's first SYNC is answered, so nothing is missed, and every check passes again (the boot
    checks are not run: the node was running before)."""
    with SimTarget(kind, cfg, powered=False) as target:
        first, second, tester = second_run(target, kind)
    assert tester.latency[0] is not None  # its very first SYNC
    assert all(r.passed for r in first), [r.name for r in first if not r.passed]
    assert [r.name for r in second if not r.passed and not r.skipped] == []
    assert [r.name for r in second if r.skipped] == [Suite.BOOT_IDENTITY, Suite.BOOT_STATE]
    answers = next(r for r in second if r.name.startswith("sync:"))
    assert answers.passed and "SYNCs answered" in answers.figure, answers.figure


def test_a_node_that_keeps_the_last_masters_counters_fails_the_second_run(cfg):
    """The same with the node of before (its sequences kept across masters): the second tester's
    first two SYNCs go unanswered."""
    with SimTarget("actuator", cfg, BY_NAME["sequences-kept"], powered=False) as target:
        _, second, tester = second_run(target, "actuator")
    assert tester.latency[:3] == [None, None, tester.latency[2]] and tester.latency[2] is not None
    assert any(r.name.startswith("sync:") for r in second if not r.passed)


def test_the_judge_knows_no_simulated_node():
    """The suite and its tester read frames only: they import nothing of sim_ecu or harness."""
    for name in ("suite.py", "tester.py", "report.py", "__init__.py"):
        tree = ast.parse((ROOT / "conformance" / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert "sim_ecu" not in node.module and "harness" not in node.module, (name, node.module)
                assert node.module not in ("sim", "mutants"), name


@pytest.mark.slow
def test_a_node_served_by_its_own_thread_passes_without_a_pump():
    """No pump: the tester waits for the answers as it would for another process, and lets time
    without SYNC pass on the wall clock (the nodes' own clock here; their SYNC timeout is relaxed,
    so that a loaded machine's pauses between two SYNCs are not taken for a lost SYNC, and stated)."""
    cfg = load_config(None, {"bus.channel": channel("conf")})
    stop = threading.Event()
    nodes, th, errors = serve_nodes(cfg, stop, settings=RunnerSettings(sync_timeout=2.0))
    bus = open_bus(BusConfig(interface="virtual", channel=cfg["bus"]["channel"]))
    try:
        # the timing without SYNC is wall time here: judged with 1 s of slack (a loaded machine)
        results = run_suite(Tester(protocol_from(cfg), bus, "handle", TesterSettings(clock="lockstep", allowance=1.0)),
                            SuiteSettings(sync_timeout=2.0))
    finally:
        stop.set()
        th.join()
        bus.shutdown()
    assert not errors
    assert all(r.passed for r in results if not r.skipped), [r.name for r in results if not r.passed]
    # the boot was not watched (the node ran before the suite): said, not passed
    assert [r.name for r in results if r.skipped] == [Suite.BOOT_IDENTITY, Suite.BOOT_STATE]
    assert all(r.figure.startswith("skipped: ") and "--watch-boot" in r.figure for r in results if r.skipped)
    beat = next(r for r in results if r.name.startswith("status: idle heartbeat"))
    assert "2000 ms" in beat.name and beat.passed, beat.figure


def test_the_boot_of_a_node_started_when_told_is_watched_over_a_bus():
    """Over a bus the suite watches the boot when it can say when to start the node: its frames
    from the first on, in wall time (here a node served by its own thread, started on the cue)."""
    cfg = load_config(None, {"bus.channel": channel("boot")})
    stop = threading.Event()
    bus = open_bus(BusConfig(interface="virtual", channel=cfg["bus"]["channel"]))
    started: list = []
    try:
        tester = Tester(protocol_from(cfg), bus, "actuator", TesterSettings(clock="lockstep", boot_wait=30),
                        power_on=lambda: started.append(serve_nodes(cfg, stop, settings=RunnerSettings(
                            sync_timeout=2.0))))
        suite = Suite(tester)
        suite.boot()
    finally:
        stop.set()
        for _, th, _ in started:
            th.join()
        bus.shutdown()
    assert started and not started[0][2]
    assert [(r.name, r.passed, r.skipped) for r in suite.results] == [
        (Suite.BOOT_IDENTITY, True, False), (Suite.BOOT_STATE, True, False)], suite.results
    assert "first frame heard: identity" in suite.results[0].figure


@pytest.mark.slow
def test_cli_launches_the_node_and_watches_its_boot(capfd):
    """--launch: the suite starts the node's process once it listens (here `dyrac sim-ecu` on a
    unixcan channel, its SYNC timeout relaxed to 2 s and stated), runs every check, the boot's
    included, and stops the process at the end."""
    import json
    import sys

    ch = channel("launch")
    node = [sys.executable, "-m", "dyrac.cli.main", "sim-ecu", "--interface", "unixcan", "--channel", ch,
            "--node", "handle", "--relaxed-timing", "--sync-timeout", "2"]
    code = main(["conformance", "--node", "handle", "--interface", "unixcan", "--channel", ch, "--clock",
                 "lockstep", "--relaxed-timing", "--sync-timeout", "2", "--timing-slack", "1", "--json",
                 "--launch", " ".join(node)])
    out = capfd.readouterr()
    assert out.out.startswith("{"), (code, out.err)
    doc = json.loads(out.out)
    assert code == 0 and doc["passed"], [c for c in doc["checks"] if not c["passed"]]
    assert not any(c["skipped"] for c in doc["checks"])
    assert [c["passed"] for c in doc["checks"] if c["name"].startswith("boot: ")] == [True, True]
    assert "handle ended DISABLED" in out.err  # stopped by the suite, cleanly


def test_a_check_not_run_is_said_in_text_json_and_junit():
    from dyrac.conformance.report import as_json, conforms, junit, text
    from dyrac.conformance.suite import CheckResult

    res = [CheckResult("status: x", True, "fine", reqs=("NODE-ST-1",)),
           CheckResult("boot: y", False, "skipped: the boot was not watched", reqs=("NODE-ID-2",), skipped=True)]
    out = text(res, "title")
    assert "SKIP  boot: y [NODE-ID-2]: skipped: the boot was not watched" in out
    assert out.endswith("1/1 checks passed, 1 not run (SKIP)")
    assert conforms(res) and not conforms([*res, CheckResult("e2e: z", False, "-", "bad", reqs=("NODE-E2E-1",))])
    assert as_json(res[1])["skipped"] is True and as_json(res[1])["passed"] is False
    root = ET.fromstring(junit(res, "conformance.actuator"))
    suite = root.find("testsuite")
    assert suite.get("skipped") == "1" and suite.get("failures") == "0"
    case = [c for c in suite.findall("testcase") if c.get("name") == "boot: y"][0]
    assert case.find("skipped").get("message").startswith("skipped: ") and case.find("failure") is None


def test_a_should_not_met_is_a_warning_in_text_json_and_junit():
    """A SHOULD check that fails says WARN and why, and the node still conforms: the run's exit
    status and its JSON ``passed`` stay those of its MUST checks; JUnit counts no failure."""
    from dyrac.conformance.report import as_json, conforms, junit, text
    from dyrac.conformance.suite import CheckResult

    res = [CheckResult("status: x", True, "fine", reqs=("NODE-ST-1",)),
           CheckResult("e2e: late", False, "shows after 4 periods", "refused after late frames",
                       reqs=("NODE-FRESH-3",), level="SHOULD")]
    out = text(res, "title")
    assert "WARN  e2e: late [NODE-FRESH-3]: shows after 4 periods" in out
    assert "-> falls short of NODE-FRESH-3 (SHOULD): refused after late frames" in out
    assert out.endswith("1/2 checks passed, 1 SHOULD not met (WARN)")
    assert conforms(res)
    assert not conforms([*res, CheckResult("e2e: z", False, "-", "bad", reqs=("NODE-E2E-1",))])
    doc = as_json(res[1])
    assert (doc["verdict"], doc["level"], doc["passed"]) == ("WARN", "SHOULD", False)
    suite = ET.fromstring(junit(res, "conformance.actuator")).find("testsuite")
    assert suite.get("failures") == "0"
    case = [c for c in suite.findall("testcase") if c.get("name") == "e2e: late"][0]
    assert case.find("failure") is None and case.find("skipped") is None
    props = {p.get("name"): p.get("value") for p in case.iter("property")}
    assert props["verdict"] == "WARN" and props["level"] == "SHOULD"
    assert case.find("system-out").text.startswith("WARN: falls short of NODE-FRESH-3 (SHOULD): ")


def test_a_node_short_of_a_should_conforms_with_a_warning(cfg, capsys):
    """`--mutant handle-late-keeps-sequence` (NODE-FRESH-3 not followed): exit 0, WARN in the text."""
    assert main(["conformance", "--node", "handle", "--sim", "--mutant", "handle-late-keeps-sequence"]) == 0
    out = capsys.readouterr().out
    assert "WARN  e2e: HANDLE_CMD frames 1 cycle late move the counter sequence" in out and "FAIL" not in out
    assert "1 SHOULD not met (WARN)" in out.splitlines()[-1]


@pytest.mark.slow
def test_cli_exit_status_text_and_junit(tmp_path, capsys):
    xml = tmp_path / "c.xml"
    assert main(["conformance", "--node", "handle", "--sim", "--junit", str(xml)]) == 0
    out = capsys.readouterr().out
    assert "checks passed" in out and "FAIL" not in out
    suite = ET.parse(xml).getroot().find("testsuite")
    assert suite.get("failures") == "0" and len(suite.findall("testcase")) > 40

    assert main(["conformance", "--node", "actuator", "--sim", "--mutant", "skips-ready",
                 "--junit", str(xml)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  lifecycle: DISABLED --ENABLE--> DISABLED (refused)" in out
    failures = ET.parse(xml).getroot().findall(".//failure")
    assert len(failures) == 1 and "ENABLED" in failures[0].get("message")


@pytest.mark.slow
def test_cli_mutation_score(capsys):
    assert main(["conformance", "--node", "handle", "--mutants"]) == 0
    out = capsys.readouterr().out
    n = sum(m.node == "handle" for m in MUTANTS)
    assert f"mutation score {n}/{n}" in out


@pytest.mark.parametrize("args, needle", [
    (["--node", "actuator"], "--interface"),
    (["--node", "actuator", "--sim", "--interface", "virtual"], "takes no --interface"),
    (["--node", "actuator", "--mutant", "watchdog-off"], "--mutant needs --sim"),
    (["--node", "handle", "--sim", "--mutant", "watchdog-off"], "unknown handle mutant"),
    (["--node", "actuator", "--sim", "--deadline", "nan"], "--deadline must be a positive"),
    (["--node", "actuator", "--sim", "--watchdog-timeout", "-1"], "--watchdog-timeout must be"),
    (["--node", "actuator", "--sim", "--clock", "realtime"], "lockstep"),
    (["--node", "actuator", "--sim", "--watchdog-timeout", "0.05"],
     "--watchdog-timeout 0.05 is beyond the safety envelope's timing.watchdog_timeout = 0.01"),
    (["--node", "handle", "--sim", "--watchdog-timeout", "1e300"], "timing.watchdog_timeout"),
    (["--node", "actuator", "--sim", "--watchdog-timeout", "0.0015"], "less than two SYNC periods"),
    (["--node", "actuator", "--sim", "--safe-stiffness", "150"],
     "--safe-stiffness 150 is beyond the safety envelope's actuator.soft_stiffness = 10"),
    (["--node", "actuator", "--sim", "--junit", "/nonexistent/dir/x.xml"], "folder /nonexistent/dir does not exist"),
    (["--node", "actuator", "--sim", "--watch-boot", "5"], "watches its boot itself"),
    (["--node", "actuator", "--sim", "--launch", "true"], "--launch is for a bus"),
    (["--node", "actuator", "--interface", "virtual", "--channel", "x", "--launch", "a 'b"], "--launch: No closing"),
    (["--node", "actuator", "--interface", "virtual", "--channel", "x", "--launch", ""], "--launch needs a command"),
    (["--node", "actuator", "--sim", "--timing-slack", "1"], "takes no --timing-slack"),
    (["--node", "actuator", "--sim", "--sync-timeout", "0.5"], "--sync-timeout 0.5 is beyond the safety envelope's"),
])
def test_bad_input_is_one_line_exit_2(capsys, args, needle):
    assert main(["conformance", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_junit_is_a_directory(tmp_path, capsys):
    assert main(["conformance", "--node", "actuator", "--sim", "--junit", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
