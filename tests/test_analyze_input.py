"""``dyrac analyze`` refuses bad trials tables with FILE:LINE, one line, exit 2."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest

from dyrac.cli.main import main
from dyrac.experiment.domain.store import TRIAL_COLUMNS

GOOD = {"participant": "1", "group": "1", "phase": "reference", "block": "1", "condition": "PR",
        "task": "precision", "mode": "H", "trial": "1", "target": "0.3", "counted": "0",
        "t_start": "0.5", "t_end": "2.5", "dead_time": "0.2", "travel_time": "0.3", "itae": "0.01",
        "settled": "1", "travel_time_bound": "", "itae_bound": "", "max_output_velocity": "",
        "max_handle_velocity": "", "gain": "", "impacted": "", "impact_time": "", "note": ""}


def _table(rows: list[dict[str, str]]) -> str:
    lines = [",".join(TRIAL_COLUMNS)]
    lines += [",".join(r[c] for c in TRIAL_COLUMNS) for r in rows]
    return "\n".join(lines) + "\n"


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def _rows(**changes: str) -> list[dict[str, str]]:
    second = {**GOOD, "trial": "2", "counted": "1"}
    return [dict(GOOD), {**second, **changes}]


@pytest.mark.parametrize("change,message", [
    ({"travel_time": "-0.2"}, "travel_time: must be >= 0"),
    ({"itae": "nan"}, "itae: must be finite"),
    ({"travel_time": "inf"}, "travel_time: must be finite"),
    ({"condition": "XX"}, "condition: unknown 'XX'"),
    ({"mode": "L"}, "condition PR is precision with H, not precision with L"),
    ({"phase": "warmup"}, "phase: unknown 'warmup'"),
    ({"trial": "1", "counted": "0"}, "block 1 PR trial 1 is already on line 2"),
    ({"trial": "two"}, "trial: 'two' is not an integer"),
    ({"participant": "0"}, "participant: must be >= 1"),
    ({"counted": "yes"}, "counted: 'yes' is not 0 or 1"),
    ({"t_end": "0.1"}, "t_end: 0.1 is before t_start"),
    ({"note": "a,b"}, "25 cells, the header has 24"),
])
def test_bad_rows_name_file_and_line(tmp_path: Path, change: dict, message: str) -> None:
    (tmp_path / "trials.csv").write_text(_table(_rows(**change)))
    code, err = _run(["analyze", str(tmp_path), "--no-plots"])
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1
    assert "trials.csv:3: " in err and message in err
    assert not (tmp_path / "analysis").exists()


def test_header_problems(tmp_path: Path) -> None:
    p = tmp_path / "trials.csv"
    p.write_text(",".join(TRIAL_COLUMNS + ("trial",)) + "\n")
    code, err = _run(["analyze", str(p)])
    assert code == 2 and "trials.csv:1: column 'trial' appears twice" in err
    p.write_bytes(b"\xff\xfe\x00garbage")
    code, err = _run(["analyze", str(p)])
    assert code == 2 and "not UTF-8" in err


def test_a_byte_order_mark_is_read(tmp_path: Path) -> None:
    (tmp_path / "trials.csv").write_text("\ufeff" + _table(_rows()), encoding="utf-8")
    code, err = _run(["analyze", str(tmp_path), "--no-plots"])
    assert code == 0, err
    assert (tmp_path / "analysis" / "tables.md").is_file()


def test_output_folder_checked(tmp_path: Path) -> None:
    (tmp_path / "trials.csv").write_text(_table(_rows()))
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    code, err = _run(["analyze", str(tmp_path), "--out", str(tmp_path / "mine"), "--no-plots"])
    assert code == 2 and "--force" in err
    code, err = _run(["analyze", str(tmp_path), "--out", str(tmp_path / "trials.csv")])
    assert code == 2 and "is the input of this run" in err
