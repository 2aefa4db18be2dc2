"""Lint and types: ruff over the tree, mypy over the package, both with zero findings.

mypy reads the package as it is installed (``dyrac.hal`` is ``hal/``, ...):
the source folders are not laid out as ``dyrac/...``, so the check runs on a
mirror of symbolic links made from ``pyproject.toml``'s package-dir mapping
(``build/typecheck/dyrac/hal -> hal/``), which stays the same between runs
and lets mypy's cache serve the next one. The options are in
``pyproject.toml`` (``[tool.mypy]``: strict on dbc, hal, loop, sim_ecu and
harness). Run alone: ``.venv/bin/python -m pytest tests/test_lint.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tool(name: str) -> str:
    path = BIN / name
    if not path.exists():
        pytest.fail(f"{name} is not installed in {BIN} (scripts/setup installs it with the test extra)")
    return str(path)


def mirror(base: Path) -> Path:
    """``base/dyrac``: the installed layout, one symbolic link per file of ``dyrac/`` and one per
    mapped layer folder; the folder holding it is what mypy is run in."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    mapping = meta["tool"]["setuptools"]["package-dir"]
    pkg = base / "dyrac"
    pkg.mkdir(parents=True, exist_ok=True)
    want: dict[str, Path] = {p.name: p for p in (ROOT / "dyrac").iterdir() if p.name != "__pycache__"}
    for name, folder in mapping.items():
        if name != "dyrac":
            want[name.split(".", 1)[1]] = ROOT / folder
    for entry in pkg.iterdir():
        if entry.name not in want or not entry.is_symlink() or Path(os.readlink(entry)) != want[entry.name]:
            entry.unlink() if entry.is_symlink() or entry.is_file() else None
    for name, target in want.items():
        if not (pkg / name).is_symlink():
            (pkg / name).symlink_to(target)
    return base


def test_ruff_finds_nothing():
    r = subprocess.run([_tool("ruff"), "check", "--no-cache", "--output-format", "concise", "."],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]


#: the packages mypy checks (the strict ones are listed in pyproject.toml; of conformance, all but
#: its mutants, see there)
CHECKED = ("dyrac.dbc", "dyrac.hal", "dyrac.loop", "dyrac.sim_ecu", "dyrac.harness", "dyrac.sysid",
           "dyrac.telemetry", "dyrac.experiment", "dyrac.conformance", "dyrac.cli", "dyrac._mf4",
           "dyrac.__main__")


def test_mypy_finds_nothing():
    base = mirror(ROOT / "build" / "typecheck")
    packages = [a for p in CHECKED for a in ("-p", p)]
    r = subprocess.run([_tool("mypy"), "--config-file", str(ROOT / "pyproject.toml"),
                        "--cache-dir", str(base / ".mypy_cache"), "--python-executable", sys.executable,
                        *packages], cwd=base, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-8000:] + r.stderr[-2000:]
    assert "Success: no issues found" in r.stdout
