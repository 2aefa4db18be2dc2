"""Packaging and the command as a module: version, licence, python -m dyrac, optional parts."""

from __future__ import annotations

import importlib.metadata
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from dyrac.dbc import load_protocol

ROOT = Path(__file__).resolve().parents[1]


def run_py(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_version_names_the_dbc_and_its_identity():
    out = subprocess.run([sys.executable, "-m", "dyrac", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    ident = load_protocol().identity
    assert out.stdout.strip() == (f"dyrac-bench {importlib.metadata.version('dyrac-bench')} "
                                  f"(dyrac.dbc {ident.major}.{ident.minor}, protocol identity "
                                  f"0x{ident.dbc_hash:08x})")


@pytest.mark.slow
def test_python_m_dyrac_is_the_dyrac_command():
    a = subprocess.run([sys.executable, "-m", "dyrac", "sim", "--duration", "0.2", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert a.returncode == 0, a.stderr
    b = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "sim", "--duration", "0.2", "--json"],
                       capture_output=True, text=True, timeout=120)
    keep = ("mode", "cycles", "final", "peaks", "node_states")
    ja, jb = json.loads(a.stdout), json.loads(b.stdout)
    assert {k: ja[k] for k in keep} == {k: jb[k] for k in keep}
    bad = subprocess.run([sys.executable, "-m", "dyrac", "nosuch"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def test_spdx_licence_and_its_file():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert any(r.startswith("setuptools>=77") for r in meta["build-system"]["requires"])
    assert importlib.metadata.metadata("dyrac-bench")["License-Expression"] == "MIT"


# A missing optional part: the import is made to fail in a fresh interpreter (sys.modules[name] =
# None makes `import name` raise ImportError), as if the extra had not been installed.
WITHOUT = "import sys; sys.modules[{mod!r}] = None; from dyrac.cli.main import main; sys.exit(main(sys.argv[1:]))"


@pytest.mark.slow
def test_without_rerun_only_telemetry_is_disabled(tmp_path):
    code = WITHOUT.format(mod="rerun")
    ok = run_py(code, "sim", "--duration", "0.1")
    assert ok.returncode == 0, ok.stderr
    for argv in (["sim", "--duration", "0.1", "--rrd", str(tmp_path / "x.rrd")],
                 ["monitor", "--log", str(tmp_path / "none.blf")]):
        out = run_py(code, *argv)
        assert out.returncode == 2, out.stderr
        assert out.stderr.count("\n") == 1 and "pip install 'dyrac-bench[rerun]'" in out.stderr, out.stderr
    assert not (tmp_path / "x.rrd").exists()


@pytest.mark.slow
def test_without_matplotlib_only_the_figures_are_disabled(tmp_path):
    code = WITHOUT.format(mod="matplotlib")
    out = run_py(code, "sysid", "--mode", "L", "--out", str(tmp_path))
    assert out.returncode == 2 and "pip install 'dyrac-bench[plot]'" in out.stderr, out.stderr
    assert out.stderr.count("\n") == 1
    ok = run_py(code, "busload")
    assert ok.returncode == 0, ok.stderr


@pytest.mark.slow
def test_without_asammdf_mf4_is_refused_and_the_rest_works(tmp_path):
    code = WITHOUT.format(mod="asammdf")
    out = run_py(code, "sim", "--duration", "0.1", "--log", str(tmp_path / "x.mf4"))
    assert out.returncode == 2 and "pip install 'dyrac-bench[mf4]'" in out.stderr, out.stderr
    ok = run_py(code, "sim", "--duration", "0.1", "--log", str(tmp_path / "x.blf"))
    assert ok.returncode == 0, ok.stderr


@pytest.mark.parametrize("extra", ["rerun", "plot", "mf4"])
def test_extras_are_declared(extra):
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert extra in meta["project"]["optional-dependencies"]
