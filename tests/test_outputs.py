"""The shared output-path checker and atomic writers (dyrac/cli/outputs.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dyrac.cli.common import UsageError
from dyrac.cli.outputs import Output, atomic_folder, atomic_path, check_outputs
from dyrac.harness.config import DEFAULTS_PATH
from dyrac.loop.trace import COLUMNS


def _refused(outputs, inputs=(), force=False) -> str:
    with pytest.raises(UsageError) as e:
        check_outputs(outputs, inputs, force)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_folder_missing_parent_unwritable(tmp_path: Path) -> None:
    assert "is a folder" in _refused([Output("--trace", tmp_path, "trace")])
    assert "does not exist" in _refused([Output("--trace", tmp_path / "no" / "t.csv", "trace")])
    assert "cannot write" in _refused([Output("--trace", "/proc/t.csv", "trace")])
    assert "cannot" in _refused([Output("--out", "/proc/study", "study", folder=True)])
    check_outputs([Output("--trace", tmp_path / "t.csv", "trace")])  # a new file: fine
    assert list(tmp_path.iterdir()) == []  # the probe leaves nothing


def test_inputs_and_other_outputs(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("")
    assert "configuration" in _refused([Output("--trace", cfg, "trace")], [("configuration", cfg)])
    # the same file through another spelling
    rel = Path(os.path.relpath(cfg))
    assert "configuration" in _refused([Output("--log", rel, "log")], [("configuration", cfg)])
    assert "shipped configuration" in _refused([Output("--trace", DEFAULTS_PATH, "trace")])
    t = tmp_path / "x.csv"
    assert "both name" in _refused([Output("--trace", t, "trace"), Output("--log", t, "log")])


def test_overwrite_only_the_same_kind(tmp_path: Path) -> None:
    t = tmp_path / "t.csv"
    t.write_text(",".join(COLUMNS) + "\n0,0\n")
    check_outputs([Output("--trace", t, "trace")])  # a previous trace: overwritten
    other = tmp_path / "data.csv"
    other.write_text("a,b\n1,2\n")
    assert "--force" in _refused([Output("--trace", other, "trace")])
    check_outputs([Output("--trace", other, "trace")], force=True)
    empty = tmp_path / "e.csv"
    empty.write_text("")
    check_outputs([Output("--trace", empty, "trace")])  # nothing to lose
    blf = tmp_path / "l.blf"
    blf.write_bytes(b"LOGG" + bytes(100))
    check_outputs([Output("--log", blf, "log")])
    asc = tmp_path / "l.asc"
    asc.write_bytes(b"LOGG" + bytes(100))  # not an ASC file
    assert "frame log" in _refused([Output("--log", asc, "log")])


def test_folders(tmp_path: Path) -> None:
    study = tmp_path / "s"
    study.mkdir()
    (study / "notes.txt").write_text("mine")
    assert "--force" in _refused([Output("--out", study, "study", folder=True)])
    (study / "study.json").write_text("{}")
    check_outputs([Output("--out", study, "study", folder=True)])  # a study: resumed
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in _refused([Output("--out", f, "study", folder=True)])
    check_outputs([Output("--out", tmp_path / "a" / "b", "study", folder=True)])  # created later


def test_atomic_path_leaves_old_file_on_error(tmp_path: Path) -> None:
    p = tmp_path / "bode.csv"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            assert tmp.parent == p.parent and tmp.suffix == ".csv"
            tmp.write_text("half")
            raise RuntimeError
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bode.csv"]
    with atomic_path(p) as tmp:
        tmp.write_text("new")
    assert p.read_text() == "new"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bode.csv"]


def test_atomic_folder(tmp_path: Path) -> None:
    out = tmp_path / "analysis"
    with pytest.raises(RuntimeError):
        with atomic_folder(out) as tmp:
            (tmp / "tables.md").write_text("half")
            raise RuntimeError
    assert list(out.iterdir()) == []
    with atomic_folder(out) as tmp:
        (tmp / "tables.md").write_text("whole")
        (tmp / "plots").mkdir()
        (tmp / "plots" / "a.png").write_text("png")
    assert (out / "tables.md").read_text() == "whole"
    assert (out / "plots" / "a.png").read_text() == "png"
    assert sorted(x.name for x in out.iterdir()) == ["plots", "tables.md"]


def test_atomic_folder_refuses_a_second_writer(tmp_path: Path) -> None:
    from dyrac.hal.files import OutputError, exclusive

    out = tmp_path / "analysis"
    out.mkdir()
    (out / "tables.md").write_text("the first run's")
    with exclusive(out):  # another run writing the folder
        with pytest.raises(OutputError, match="another run is writing"):
            with atomic_folder(out) as tmp:
                (tmp / "tables.md").write_text("the second run's")
    assert (out / "tables.md").read_text() == "the first run's"
    assert sorted(x.name for x in out.iterdir()) == ["tables.md"]
    with atomic_folder(out) as tmp:  # let go: the next writer goes in
        (tmp / "tables.md").write_text("next")
    assert (out / "tables.md").read_text() == "next"
