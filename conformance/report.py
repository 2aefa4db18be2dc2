"""Output of a conformance run: lines for people, JUnit XML for CI servers."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from dyrac.hal import files

from .suite import CheckResult


def ids(r: CheckResult) -> str:
    """`` [NODE-WD-1, NODE-ST-5]``: the requirement ids a check verifies, as the text shows them."""
    return f" [{', '.join(r.reqs)}]" if r.reqs else ""


def broken(r: CheckResult) -> str:
    """``breaks NODE-WD-1: ``, the words before a failed check's reason (``falls short of
    NODE-FRESH-3 (SHOULD): `` for a warning)."""
    if not r.reqs:
        return ""
    if r.warning:
        return f"falls short of {', '.join(r.reqs)} (SHOULD): "
    return f"breaks {', '.join(r.reqs)}: "


def as_json(r: CheckResult) -> dict:
    """One check as ``--json`` prints it: ``passed`` false for a warning too, whose ``verdict`` is
    WARN (the run's own ``passed`` stays true)."""
    return {"name": r.name, "requirements": list(r.reqs), "level": r.level, "verdict": r.verdict,
            "passed": r.passed, "skipped": r.skipped, "figure": r.figure, "detail": r.detail}


def text(results: list[CheckResult], title: str) -> str:
    """One line per check: verdict, name, measured figure; failures say why."""
    lines = [title]
    for r in results:
        lines.append(f"{r.verdict}  {r.name}{ids(r)}: {r.figure}")
        if not r.passed and not r.skipped and r.detail:
            lines.append(f"      -> {broken(r)}{r.detail}")
    failed = sum(r.verdict == "FAIL" for r in results)
    warned = sum(r.warning for r in results)
    skipped = sum(r.skipped for r in results)
    ran = len(results) - skipped
    lines.append(f"{ran - failed - warned}/{ran} checks passed" + (f", {failed} failed" if failed else "") +
                 (f", {warned} SHOULD not met (WARN)" if warned else "") +
                 (f", {skipped} not run (SKIP)" if skipped else ""))
    return "\n".join(lines)


def conforms(results: list[CheckResult]) -> bool:
    """Every MUST check that ran passed (a check not run is neither, a SHOULD check that failed
    is a warning; the text says which)."""
    return all(r.passed or r.skipped or r.warning for r in results)


def junit(results: list[CheckResult], suite_name: str) -> bytes:
    """A JUnit XML document: one testsuite, one testcase per check (classname = its group), the
    requirement ids it verifies as ``<property name="requirement">``, and in a failure's message;
    its ``level`` (MUST, SHOULD) and ``verdict`` (PASS, FAIL, WARN, SKIP) as properties too. A
    warning (a SHOULD check failed) is no failure: its reason is in the testcase's output."""
    failed = sum(r.verdict == "FAIL" for r in results)
    skipped = sum(r.skipped for r in results)
    root = ET.Element("testsuites", name="dyrac conformance", tests=str(len(results)),
                      failures=str(failed), skipped=str(skipped))
    ts = ET.SubElement(root, "testsuite", name=suite_name, tests=str(len(results)),
                       failures=str(failed), errors="0", skipped=str(skipped),
                       time=f"{sum(r.seconds for r in results):.3f}")
    for r in results:
        tc = ET.SubElement(ts, "testcase", classname=f"{suite_name}.{r.group}", name=r.name,
                           time=f"{r.seconds:.3f}")
        props = ET.SubElement(tc, "properties")
        for req in r.reqs:
            ET.SubElement(props, "property", name="requirement", value=req)
        ET.SubElement(props, "property", name="level", value=r.level)
        ET.SubElement(props, "property", name="verdict", value=r.verdict)
        # a warning passes (JUnit has no warning): its verdict and reason are in its properties and output
        ET.SubElement(tc, "system-out").text = r.figure if not r.warning else \
            f"WARN: {broken(r)}{r.detail}\nmeasured: {r.figure}"
        if r.skipped:
            ET.SubElement(tc, "skipped", message=r.figure)
        elif r.verdict == "FAIL":
            f = ET.SubElement(tc, "failure", message=broken(r) + (r.detail or "failed"), type="NonConformance")
            f.text = f"{r.detail}\nmeasured: {r.figure}"
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def write_junit(path: str | Path, data: bytes) -> None:
    """Write the XML whole or not at all (a temporary file beside it, then a rename)."""
    files.write_atomic(path, data)
