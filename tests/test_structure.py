"""The shape of the house: one installed name, layers that only import downwards, no circles."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: each layer's folder and its rank; a module may import its own folder and lower ranks only
LAYERS = {
    "dbc": 0,
    "hal": 1,
    "sim_ecu": 2, "loop": 2,
    "harness": 3,
    "telemetry": 4, "sysid": 4, "conformance": 4,
    "experiment": 5,
    "dyrac": 6,  # the command line (dyrac/cli) and the package root
}
#: same-rank imports that are allowed (none today: sim_ecu and loop never see each other)
SIDEWAYS: set[tuple[str, str]] = set()
#: the floors of experiment/ and which of the others each may import (its own always): the study's
#: domain <- the participants <- the simulation <- the runs; the analysis reads the domain's store
EXPERIMENT_ROOMS: dict[str, set[str]] = {
    "domain": set(),
    "participants": {"domain"},
    "simulation": {"domain", "participants"},
    "analysis": {"domain"},
    "runs": {"domain", "participants", "simulation", "analysis"},
}
OLD_NAMES = {"dbc", "hal", "sim_ecu", "loop", "harness", "telemetry", "sysid", "experiment",
             "conformance"}


def _modules() -> dict[str, Path]:
    """Every module of the distribution by its dotted name (dyrac.hal.bus -> hal/bus.py)."""
    out = {}
    for folder in LAYERS:
        base = "dyrac" if folder == "dyrac" else f"dyrac.{folder}"
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([base, *parts])] = path
    return out


def _folder_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in LAYERS and parts[1] != "dyrac":
        return parts[1]
    return "dyrac"


def _imports(name: str, path: Path) -> list[tuple[str, int]]:
    """(imported dyrac module, line) for every import in the file, lazy ones included."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.append((mod, node.lineno))
            for a in node.names:  # "from . import paths" imports a module
                found.append((f"{mod}.{a.name}", node.lineno))
    return found


@pytest.mark.slow
def test_no_module_imports_an_old_top_level_name():
    bad = []
    for name, path in _modules().items():
        for mod, line in _imports(name, path):
            if mod.split(".")[0] in OLD_NAMES:
                bad.append(f"{path.relative_to(ROOT)}:{line}: import {mod}")
    for extra in ("tests", "benchmarks"):
        for path in (ROOT / extra).rglob("*.py"):
            for mod, line in _imports(f"{extra}.{path.stem}", path):
                if mod.split(".")[0] in OLD_NAMES:
                    bad.append(f"{path.relative_to(ROOT)}:{line}: import {mod}")
    assert not bad, "\n".join(bad)


@pytest.mark.slow
def test_layers_import_only_downwards():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        here = _folder_of(name)
        for mod, line in _imports(name, path):
            if not mod.startswith("dyrac.") or mod not in modules:
                continue
            there = _folder_of(mod)
            if there == here:
                continue
            if LAYERS[there] > LAYERS[here] or (LAYERS[there] == LAYERS[here]
                                                and (here, there) not in SIDEWAYS):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {here} imports {mod} ({there})")
    assert not bad, "\n".join(bad)


def _room_of(module: str) -> str | None:
    """``dyrac.experiment.runs.study`` -> ``runs``; None outside experiment's floors."""
    parts = module.split(".")
    return parts[2] if len(parts) >= 3 and parts[1] == "experiment" else None


@pytest.mark.slow
def test_experiment_floors_import_only_downwards():
    modules = _modules()
    rooms = {m for m in (_room_of(n) for n in modules) if m}
    assert rooms == set(EXPERIMENT_ROOMS), f"experiment/ holds {sorted(rooms)}: name each in EXPERIMENT_ROOMS"
    loose = [n for n in modules if n.startswith("dyrac.experiment.") and n.count(".") == 2
             and n.split(".")[2] not in EXPERIMENT_ROOMS]
    assert not loose, f"modules outside experiment's floors: {loose}"
    bad = []
    for name, path in modules.items():
        here = _room_of(name)
        if here is None:
            continue
        for mod, line in _imports(name, path):
            there = _room_of(mod) if mod in modules else None
            if there is not None and there != here and there not in EXPERIMENT_ROOMS[here]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: experiment.{here} imports {mod} ({there})")
    assert not bad, "\n".join(bad)


#: the module that installs signal handlers: every command's stop flag, and the signals a frame
#: log's drain holds until its lines are whole; elsewhere a process may only ignore SIGINT (a
#: worker or consumer process, whose parent decides when it ends)
SIGNAL_HANDLERS = {"dyrac.hal.interrupts"}


@pytest.mark.slow
def test_signal_handlers_are_installed_in_one_place():
    bad = []
    for name, path in _modules().items():
        if name in SIGNAL_HANDLERS:
            continue
        lines = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(lines), str(path))):
            if (isinstance(node, ast.Attribute) and node.attr == "signal"
                    and isinstance(node.value, ast.Name) and node.value.id == "signal"
                    and "SIG_IGN" not in lines[node.lineno - 1]):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    assert not bad, "signal handlers outside dyrac.hal.interrupts (use stop_on_signals):\n" + "\n".join(bad)


@pytest.mark.slow
def test_no_import_circles_between_modules():
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for mod, _ in _imports(name, path):
            if mod in modules and mod != name:
                # a package's __init__ re-exporting its modules is not a circle of code
                if name == mod.rpartition(".")[0] and path.name == "__init__.py":
                    continue
                graph[name].add(mod)
    # a module importing its own package's __init__ runs that __init__ first: count that edge only
    # when the __init__ itself imports something (plain docstring packages import nothing)
    colour: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(m: str) -> None:
        colour[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if colour.get(n, 0) == 0:
                visit(n)
            elif colour[n] == 1:
                circles.append(stack[stack.index(n):] + [n])
        stack.pop()
        colour[m] = 2

    for m in sorted(graph):
        if colour.get(m, 0) == 0:
            visit(m)
    assert not circles, "\n".join(" -> ".join(c) for c in circles)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(out),
                        str(ROOT)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = out.glob("*.whl")
    return whl


@pytest.mark.slow
def test_the_wheel_installs_only_dyrac(wheel, tmp_path):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    dist_info = [t for t in tops if t.endswith(".dist-info")]
    assert len(dist_info) == 1 and tops == {"dyrac", dist_info[0]}, tops
    for layer in ("dbc", "hal", "sim_ecu", "loop", "harness", "telemetry", "sysid", "experiment"):
        assert f"dyrac/{layer}/__init__.py" in names
    for room in EXPERIMENT_ROOMS:
        assert f"dyrac/experiment/{room}/__init__.py" in names
    assert "dyrac/dbc/dyrac.dbc" in names and "dyrac/harness/defaults.toml" in names
    for data in ("domain/study_protocol.toml", "domain/paper_results.toml",
                 "participants/participant_fit.toml"):
        assert f"dyrac/experiment/{data}" in names, data

    target = tmp_path / "target"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                        "--target", str(target), str(wheel)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    entries = {p.name for p in target.iterdir()}
    # pip --target puts the console script in bin/; nothing else besides dyrac and its dist-info
    assert entries - {"bin"} == {"dyrac", dist_info[0]}, entries
    assert {p.name for p in (target / "bin").iterdir()} == {"dyrac"}

    # dyrac sim from the installed copy (not from the source tree)
    env = dict(os.environ, PYTHONPATH=str(target))
    code = ("import sys, dyrac.hal, dyrac.cli.main as m; "
            f"assert dyrac.hal.__file__.startswith({str(target)!r}), dyrac.hal.__file__; "
            "sys.argv = ['dyrac', 'sim', '--duration', '0.2', '--json']; sys.exit(m.main())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert '"cycles": 200' in r.stdout

    # the experiment's data files are found beside their modules in the installed copy
    code = ("from dyrac.experiment.domain import paper, study_protocol as sp; "
            "from dyrac.experiment.participants import synthetic; "
            "paths = [sp.STUDY_PROTOCOL_PATH, paper.PATH, synthetic.FIT_PATH]; "
            f"assert all(str(p).startswith({str(target)!r}) and p.is_file() for p in paths), paths; "
            "sp.load_study_protocol(); print(len(paper.PAPER.raw))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
