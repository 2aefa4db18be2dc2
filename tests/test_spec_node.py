"""A node written from the specification alone passes the suite, and each of its deliberate
deviations from a MUST fails the check named for it (tests/spec_node/README.md).

The node (tests/spec_node/actuator_node.py, python-can and cantools only) runs in its own
process on a ``unixcan`` channel; ``dyrac conformance --clock lockstep --json`` runs in another.
Lockstep waits for every answer, and a node counts as silent only after ``--deadline`` s (20)
of wall time without one; the checks timed on the node's own clock (SYNC supervision, the idle
heartbeat) run with its SYNC timeout relaxed to 5 s and 2 s of slack, as the vcan tier's.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE = ROOT / "tests" / "spec_node" / "actuator_node.py"

#: each defect of the node that breaks a MUST, and the check that must fail on it (its name's start)
CAUGHT_BY = {
    "safe-damping-kept": "safe state: FAULT goes to the safe damping",
    "watchdog-stiff-only": "watchdog: STIFF_CMD without JOINT_CMD does not feed it",
    "freshness-counter-only": "watchdog: set points of another SYNC cycle",
    "status-cycle-12": "status: ACTUATOR_STATUS every 10 ms",
    "resync-immediate": "e2e: a new JOINT_CMD counter sequence is taken at its third frame",
    "delta2-refused": "e2e: JOINT_CMD with a counter step of 2",
    "sync-unchecked": "e2e: a SYNC with a bad CRC is not answered",
    "ctrl-replay-obeyed": "e2e: a replayed NODE_CTRL",
    "identify-other-target": "lifecycle: a request for HANDLE",
    "fault-bits-kept": "lifecycle: FAULT --FAULT_RESET--> DISABLED (allowed)",
    "stale-no-anomaly": "e2e: set points 256 periods late",
    "stale-ahead-harmless": "e2e: set points of a cycle not yet begun",
    "range-clamped": "range: JOINT_CMD.PosSet above the DBC maximum",
    "hold-last-setpoint": "safe state: FAULT holds the joint",
    "ready-setpoint-kept": "safe state: set points received before the ENABLE",
    "fault-bits-swapped": "watchdog: FAULT within 10 ms without set points",
    "identity-dbc-only": "identity: announced on IDENTIFY and equal to the DBC's",
    "counter-shared": "e2e: the node's own frames pass E2E",
    "sequences-kept": "e2e: after the SYNC timeout, a new master's first SYNC is answered",
}
#: defects against a SHOULD the suite does not judge (ACT-ENV-1, ACT-ENV-2: a hardware
#: actuator ignores ENV_CFG, and the suite cannot tell it from a simulated one)
NOT_JUDGED = ("env-cfg-enabled-only", "wall-pulls")
#: the SHOULDs the node does not follow, as the suite's warnings (WARN) name them
WARNED = [["NODE-FRESH-3"]]


def _defects() -> dict[str, str]:
    """{defect: the requirement it breaks}, as the node lists them."""
    out = subprocess.run([sys.executable, str(NODE), "--list-defects"], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    return {line.split()[0]: line.split()[1].rstrip(":") for line in out.splitlines() if line.strip()}


def _conformance(defect: str | None) -> dict:
    """Start the node (with ``defect``), run the suite against it, stop the node."""
    # a short folder of its own: a Unix socket's path has at most 107 bytes
    with tempfile.TemporaryDirectory(prefix="dyrac-sn-", dir="/tmp") as folder:
        return _conformance_in(folder, defect)


def _conformance_in(folder: str, defect: str | None) -> dict:
    env = dict(os.environ, DYRAC_UNIXCAN_DIR=folder)
    channel = f"sn-{uuid.uuid4().hex[:6]}"
    node = [sys.executable, str(NODE), "--interface", "unixcan", "--channel", channel,
            "--relaxed-timing", "--sync-timeout", "5", *(["--defect", defect] if defect else [])]
    # as at a bench: the suite listens first and starts the node (so it sees the boot); the SYNC
    # timeout relaxed to 5 s on both sides (a loaded machine's pause between two lockstep SYNCs
    # is no lost SYNC), and the wall-clock checks given 2 s of slack
    run = subprocess.run([sys.executable, "-m", "dyrac", "conformance", "--node", "actuator",
                          "--interface", "unixcan", "--channel", channel, "--clock", "lockstep",
                          "--deadline", "20", "--relaxed-timing", "--sync-timeout", "5",
                          "--timing-slack", "2", "--watch-boot", "120", "--launch", shlex.join(node),
                          "--json"], capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode in (0, 1), run.stderr
    doc = json.loads(run.stdout)
    assert doc["passed"] == (run.returncode == 0)
    return doc


def test_every_must_defect_has_its_check():
    defects = _defects()
    assert set(defects) == set(CAUGHT_BY) | set(NOT_JUDGED)
    assert all(defects[d].startswith(("ACT-ENV-",)) for d in NOT_JUDGED)


@pytest.mark.slow
def test_the_node_from_the_page_passes_every_check():
    doc = _conformance(None)
    failed = [(c["name"], c["detail"]) for c in doc["checks"] if c["verdict"] == "FAIL"]
    assert failed == [] and doc["passed"]
    assert len(doc["checks"]) >= 70  # the boot's included: none is skipped
    # a SHOULD it does not follow is a warning (README: it never moves the sequence on a late frame)
    assert [c["requirements"] for c in doc["checks"] if c["verdict"] == "WARN"] == WARNED


@pytest.mark.slow
@pytest.mark.parametrize("defect", sorted(CAUGHT_BY))
def test_each_deviation_from_a_must_fails_its_named_check(defect):
    broken = _defects()[defect]
    doc = _conformance(defect)
    failed = {c["name"]: c["requirements"] for c in doc["checks"] if not c["passed"]}
    named = [name for name in failed if name.startswith(CAUGHT_BY[defect])]
    assert named, (defect, sorted(failed))
    assert any(broken in failed[name] for name in named), (defect, broken, {n: failed[n] for n in named})


@pytest.mark.slow
@pytest.mark.parametrize("defect", NOT_JUDGED)
def test_a_should_the_suite_cannot_observe_is_not_judged(defect):
    doc = _conformance(defect)
    assert [c["name"] for c in doc["checks"] if c["verdict"] == "FAIL"] == [] and doc["passed"]
