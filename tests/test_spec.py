"""The specification and the suite traced to it: every MUST has a check, every check a mutant,
and the generated pages are what their sources give now."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest

from dyrac.cli.main import main
from dyrac.conformance.pages import DOCS, suite_runs
from dyrac.conformance.trace import gaps, traceability_page
from dyrac.dbc.spec import Spec, load_spec, requirements_page

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def runs():
    """The suite against both simulated nodes and every mutant (about 20 s, once)."""
    return suite_runs()


@pytest.mark.slow
def test_every_must_has_a_check_and_every_check_a_mutant(runs):
    results, rows = runs
    assert all(r.passed for res in results.values() for r in res)
    assert gaps(results, rows, root=ROOT) == []


@pytest.mark.slow
def test_the_generated_pages_are_fresh(runs):
    results, rows = runs
    assert (DOCS / "requirements.md").read_text() == requirements_page(), \
        "docs/protocol/requirements.md is stale: python -m dyrac.conformance.pages"
    assert (DOCS / "traceability.md").read_text() == traceability_page(results, rows), \
        "docs/protocol/traceability.md is stale: python -m dyrac.conformance.pages"


@pytest.mark.slow
def test_gaps_names_what_is_missing(runs):
    """The rule can fail: a check without ids, a MUST without a check, a check no mutant fails."""
    results, rows = runs
    act = list(results["actuator"])
    act[0] = replace(act[0], reqs=())
    spec = load_spec()
    wd1 = spec.by_id["ACT-WD-1"]
    fewer = [r for r in act if "ACT-WD-1" not in r.reqs]
    out = gaps({"actuator": fewer, "handle": results["handle"]}, rows, spec)
    assert "ACT-WD-1 (MUST, actuator) has no check" in out
    out = gaps({"actuator": act, "handle": results["handle"]}, rows, spec)
    assert any("names no requirement" in line for line in out)
    damping = "safe state: FAULT goes to the safe damping"
    no_killer = [r for r in rows if damping not in r["failed"]]
    assert len(rows) - len(no_killer) >= 2  # the mutant meant for it, and stiff-safe-state
    out = gaps(results, no_killer, spec)
    assert "actuator check 'safe state: FAULT goes to the safe damping' is failed by no mutant" in out
    orphan = Spec(spec.sections, spec.requirements + (replace(wd1, id="ACT-WD-99"),))
    assert "ACT-WD-99 (MUST, actuator) has no check" in gaps(results, rows, orphan)
    # a MUST of a node cannot be put outside the suite: it still needs its check
    lc5 = spec.by_id["NODE-LC-5"]
    aside = Spec(spec.sections, tuple(replace(r, outside="the suite cannot boot it") if r is lc5 else r
                                      for r in spec.requirements))
    assert gaps(results, rows, aside) == ["NODE-LC-5 (MUST of a node) is said to be outside the suite: "
                                          "every MUST of a node needs a check"]


def test_requirement_ids_are_stable_and_answer_the_open_questions():
    spec = load_spec()
    ids = spec.by_id
    # ids the checks and the docs cite
    for rid in ("NODE-E2E-4", "NODE-E2E-5", "NODE-E2E-6", "NODE-WD-1", "NODE-WD-3", "ACT-WD-1",
                "NODE-ST-4", "NODE-SYNC-3", "NODE-ST-5", "NODE-SP-1", "ACT-SAFE-1", "ACT-SAFE-3",
                "NODE-ID-3", "ACT-ENV-1", "ACT-ENV-2", "NODE-LC-3", "NODE-MST-1", "MST-FLT-1"):
        assert rid in ids, rid
    assert "OK_SOME_LOST" in ids["NODE-E2E-4"].text
    assert "10 ms" in ids["NODE-WD-1"].text and "c + 10" in ids["NODE-WD-1"].text


@pytest.mark.slow
def test_check_ids_in_text_json_and_junit(tmp_path, capsys):
    xml = tmp_path / "c.xml"
    assert main(["conformance", "--node", "actuator", "--sim", "--mutant", "damped-safe-state",
                 "--junit", str(xml)]) == 1
    out = capsys.readouterr().out
    assert "FAIL  safe state: FAULT goes to the safe damping [ACT-SAFE-3]: B 0.800 -> 0.800" in out
    assert "-> breaks ACT-SAFE-3: the safe state keeps another damping" in out
    cases = ET.parse(xml).getroot().findall(".//testcase")
    failed = [c for c in cases if c.find("failure") is not None]
    assert len(failed) == 1
    props = [(p.get("name"), p.get("value")) for p in failed[0].iter("property")]
    assert props == [("requirement", "ACT-SAFE-3"), ("level", "MUST"), ("verdict", "FAIL")]
    assert failed[0].find("failure").get("message").startswith("breaks ACT-SAFE-3: ")
    assert all(c.find("properties") is not None for c in cases)

    assert main(["conformance", "--node", "actuator", "--sim", "--mutant", "watchdog-joint-only", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    bad = [c for c in doc["checks"] if not c["passed"]]
    assert [c["requirements"] for c in bad if c["name"].startswith("watchdog:")] == [["ACT-WD-1"]]
    assert all(c["requirements"] for c in doc["checks"])


def test_an_env_cfg_out_of_range_is_ignored(cfg):
    """ACT-ENV-1: a valid ENV_CFG is rendered; one whose values leave their DBC range is ignored."""
    import struct

    from dyrac.conformance.sim import SimTarget
    from dyrac.dbc.e2e import crc16
    from dyrac.hal.endpoint import Endpoint, Frame

    with SimTarget("actuator", cfg) as target:
        p = target.protocol
        ep = Endpoint(target.tester_bus)
        tx = ep.transmitter(p.ENV_CFG)
        ep.send([tx.message(0.3, 1)])
        target.pump()
        model = target.node.model
        assert (model.wall_position, model.wall_enabled) == (pytest.approx(0.3), True)
        for raw_pos, enable in ((5_000_000, 1), (100_000, 2)):  # 5 rad; WallEnable 2
            body = struct.pack("<BiB", tx.counter, raw_pos, enable)
            tx.counter += 1
            crc = crc16(body, p.ENV_CFG.data_id_le)
            ep.send([Frame(p.ENV_CFG.frame_id, bytes((crc & 0xFF, crc >> 8)) + body, True, True)])
            target.pump()
            assert (model.wall_position, model.wall_enabled) == (pytest.approx(0.3), True)
            assert target.node.state.name == "DISABLED"
