"""The protocol's normative requirements, read from ``dyrac.requirements.toml``.

Each requirement has a stable id (``NODE-WD-1``, ``ACT-SAFE-3``, ``MST-SP-1``), a level
(MUST, SHOULD, MAY), the node it binds (``every``, ``actuator``, ``handle``, ``master``),
its section and its text. The conformance checks name the ids they verify
(:class:`dyrac.conformance.suite.CheckResult.reqs`); ``docs/protocol/requirements.md`` is
rendered from this file by :func:`requirements_page` (``python -m dyrac.conformance.pages``).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

REQUIREMENTS_PATH = Path(__file__).with_name("dyrac.requirements.toml")
LEVELS = ("MUST", "SHOULD", "MAY")
NODES = ("every", "actuator", "handle", "master")
_ID = re.compile(r"^(NODE|ACT|HDL|MST)-[A-Z0-9]+-[0-9]+$")


@dataclass(frozen=True)
class Requirement:
    id: str
    level: str  #: MUST, SHOULD or MAY
    node: str  #: every, actuator, handle, master
    section: str  #: a section key
    text: str  #: markdown
    outside: str = ""  #: never for a MUST of a node: every one has a check (trace.gaps names it)
    tests: tuple[str, ...] = ()  #: a master MUST: the test files that hold it

    def applies_to(self, kind: str) -> bool:
        """Whether it binds node ``kind`` ("actuator" or "handle")."""
        return self.node in ("every", kind)


@dataclass(frozen=True)
class Section:
    key: str
    title: str
    intro: str


@dataclass(frozen=True)
class Spec:
    sections: tuple[Section, ...]
    requirements: tuple[Requirement, ...]

    @property
    def by_id(self) -> dict[str, Requirement]:
        return {r.id: r for r in self.requirements}


@lru_cache(maxsize=1)
def load_spec(path: Path = REQUIREMENTS_PATH) -> Spec:
    """Read and check the requirements file (ids unique and well formed, levels and sections known)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    sections = tuple(Section(s["key"], s["title"], s.get("intro", "").strip()) for s in data["section"])
    keys = {s.key for s in sections}
    reqs = []
    seen: set[str] = set()
    for r in data["req"]:
        req = Requirement(r["id"], r["level"], r["node"], r["section"], " ".join(r["text"].split()),
                          " ".join(r.get("outside", "").split()), tuple(r.get("tests", ())))
        problems = [what for what, bad in (
            ("a malformed id", not _ID.match(req.id)), ("a repeated id", req.id in seen),
            ("an unknown level", req.level not in LEVELS), ("an unknown node", req.node not in NODES),
            ("an unknown section", req.section not in keys)) if bad]
        if problems:
            raise ValueError(f"{path.name}: requirement {req.id!r} has {', '.join(problems)}")
        seen.add(req.id)
        reqs.append(req)
    return Spec(sections, tuple(reqs))


_WHO = {"every": "every node", "actuator": "the actuator", "handle": "the handle", "master": "the master"}


def requirements_page(spec: Spec | None = None) -> str:
    """``docs/protocol/requirements.md``, rendered from the requirements file."""
    spec = spec or load_spec()
    n = {lvl: sum(r.level == lvl for r in spec.requirements) for lvl in LEVELS}
    out = [
        "# Requirements",
        "",
        "<!-- Generated from dbc/dyrac.requirements.toml by `python -m dyrac.conformance.pages`: do not edit. -->",
        "",
        "What a node on the Dyrac bench bus must do, and what the master (the loop) guarantees in",
        "return. Every statement has a stable id; MUST, SHOULD and MAY mean what RFC 2119 says",
        "they mean. The frames, signals, scales, ranges, cycle times, E2E data ids and the protocol",
        "identity are in the [frame reference](frames.md), generated from the DBC; the fixed figures",
        "(the watchdog, the safe impedance, the limits) are the safety envelope",
        "(`dbc/dyrac.envelope.toml`), part of the protocol identity. Which conformance check verifies",
        "each requirement, and which deliberately broken node fails that check, is the",
        "[traceability table](traceability.md).",
        "",
        "Figures: T is the SYNC period, 1 ms (SYNC's `GenMsgCycleTime`); W is the set-point",
        "watchdog, 10 ms = 10 T (the envelope's `timing.watchdog_timeout`). A node states stricter",
        "figures if it has them (`dyrac conformance --watchdog-timeout`, `--safe-stiffness`,",
        "`--sync-timeout`), never looser ones.",
        "",
        "Every MUST of a node is verified by a `dyrac conformance` check. Those of the boot",
        "(NODE-LC-5, NODE-ID-2) need the suite to see the node start: with `--sim` it builds the",
        "simulated node itself; over a bus, `--launch COMMAND` makes it start the node's process once",
        "it listens, and `--watch-boot SECONDS` makes it listen first and tell you when to power the",
        "node on, then wait up to SECONDS for its first frame. Without either the suite meets a node",
        "already running, and reports the boot checks as not run (`SKIP`, never passed). SYNC supervision and the idle heartbeat (NODE-SYNC-3,",
        "NODE-ST-4) are judged by letting time pass without SYNC: wall time over a bus, the",
        "simulated node's own clock with `--sim`.",
        "",
        f"{len(spec.requirements)} requirements: {n['MUST']} MUST, {n['SHOULD']} SHOULD, {n['MAY']} MAY.",
        "",
    ]
    for sec in spec.sections:
        reqs = [r for r in spec.requirements if r.section == sec.key]
        if not reqs:
            continue
        out += [f"## {sec.title}", ""]
        if sec.intro:
            out += [sec.intro, ""]
        for r in reqs:
            out.append(f"**{r.id}** ({r.level}, {_WHO[r.node]}). {r.text}")
            if r.outside:
                out.append(f"*Not observable by the conformance suite:* {r.outside}.")
            if r.tests:
                out.append("*Held by:* " + ", ".join(f"`{t}`" for t in r.tests) + ".")
            out.append("")
    return "\n".join(out).rstrip() + "\n"
