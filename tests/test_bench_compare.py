"""benchmarks/bench_compare.py measures the tree it is asked to: the other checkout's own code.

A checkout whose layer folders are mapped into ``dyrac`` cannot be imported from
its folder alone while this tree is installed in editable mode (the install
supplies every ``dyrac.*`` module the other ``dyrac/`` lacks): the benchmark lays
it out as installed and refuses a run that imported the wrong tree.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_compare  # noqa: E402


def _copy_of_this_tree(dest: Path) -> Path:
    dest.mkdir()
    for name in ("pyproject.toml",):
        shutil.copy2(ROOT / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "build", "*.o")
    for folder in ("dyrac", "dbc", "hal", "loop", "sim_ecu", "harness", "conformance", "telemetry",
                   "sysid", "experiment"):
        shutil.copytree(ROOT / folder, dest / folder, ignore=ignore)
    return dest


@pytest.mark.slow
def test_the_other_tree_is_the_one_measured(tmp_path):
    before = _copy_of_this_tree(tmp_path / "before")
    layout = bench_compare.installed_layout(before, tmp_path / "layout")
    assert (layout / "dyrac" / "loop").resolve() == (before / "loop").resolve()
    wall, cpu = bench_compare.one_run(before, "A", 0.05, layout)
    assert wall > 0 and cpu > 0
    # without the layout the editable install of this tree fills in dyrac.loop: refused
    with pytest.raises(SystemExit, match="would measure the wrong tree"):
        bench_compare.one_run(before, "A", 0.05)
