"""What the output files are to the tools that read them: the trace's units, every file's mode.

The trace CSV carries its units in a schema beside it (a Frictionless Table Schema) and reads
into pandas as it is; every file a command writes, whether streamed or written whole through a
temporary file, gets the mode a plain ``open()`` gives (0666 less the umask).
"""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.loop.trace import COLUMN_INFO, COLUMNS, INTEGER_COLUMNS, schema_path, table_schema

DYRAC = [sys.executable, "-m", "dyrac"]


def _dyrac(*args, cwd=None):
    out = subprocess.run(DYRAC + list(args), capture_output=True, text=True, timeout=300, cwd=cwd)
    assert out.returncode in (0, 1), out.stderr
    return out


@pytest.mark.slow
def test_trace_units_sit_beside_it_and_pandas_reads_both(tmp_path):
    pd = pytest.importorskip("pandas")
    csv = tmp_path / "run.csv"
    _dyrac("sim", "--operator", "step", "--duration", "1.0", "--trace", str(csv))
    schema = json.loads(schema_path(csv).read_text())
    assert schema_path(csv) == tmp_path / "run.schema.json"
    assert schema["$schema"].endswith("table-schema.json") and schema["primaryKey"] == "cycle"
    fields = {f["name"]: f for f in schema["fields"]}
    frame = pd.read_csv(csv, dtype={n: ("int64" if f["type"] == "integer" else "float64")
                                    for n, f in fields.items()})
    assert list(frame.columns) == [f["name"] for f in schema["fields"]] == list(COLUMNS)
    assert len(frame) == 1000 and frame["cycle"].tolist() == list(range(1000))
    assert fields["tool_vel"]["unit"] == "rad/s" and fields["b"]["unit"] == "N m s/rad"
    assert fields["t"]["unit"] == "s" and fields["missing"]["type"] == "integer"
    assert all(fields[c]["unit"] == COLUMN_INFO[c][0] for c in COLUMNS)
    assert {c for c, f in fields.items() if f["type"] == "integer"} == set(INTEGER_COLUMNS)
    assert frame["tool_pos"].iloc[-1] == pytest.approx(0.3, abs=0.02)  # values, not text


def test_schema_matches_the_documented_table():
    readme = (Path(__file__).parents[1] / "docs" / "cli" / "outputs.md").read_text()
    for f in table_schema()["fields"]:
        unit = "-" if f["unit"] == "1" else f["unit"]
        assert f"| `{f['name']}` | {unit} |" in readme, f["name"]


def _plain_mode(folder: Path) -> int:
    probe = folder / "probe"
    probe.write_text("")
    mode = stat.S_IMODE(probe.stat().st_mode)
    probe.unlink()
    return mode


@pytest.mark.slow
def test_every_output_has_the_mode_of_a_plain_file(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _dyrac("sim", "--operator", "step", "--duration", "0.2", "--trace", str(out / "run.csv"),
           "--log", str(out / "run.blf"), "--rrd", str(out / "run.rrd"))
    _dyrac("sysid", "--mode", "L", "--sweep-time", "2", "--tail", "0.5", "--resolution", "0.5", "--quiet",
           "--out", str(out / "sysid"))
    _dyrac("conformance", "--node", "handle", "--sim", "--junit", str(out / "handle.xml"))
    files = sorted(p for p in out.rglob("*") if p.is_file())
    names = {p.relative_to(out).as_posix() for p in files}
    assert {"run.csv", "run.schema.json", "run.blf", "run.rrd", "sysid/bode.png", "sysid/bode.csv",
            "handle.xml"} <= names, names
    want = _plain_mode(out)
    modes = {p.relative_to(out).as_posix(): oct(stat.S_IMODE(p.stat().st_mode)) for p in files}
    assert set(modes.values()) == {oct(want)}, modes


def test_the_atomic_writers_give_the_plain_mode(tmp_path):
    from dyrac.cli.outputs import atomic_folder, atomic_path
    from dyrac.conformance.report import write_junit

    with atomic_path(tmp_path / "a.png") as tmp:
        tmp.write_bytes(b"\x89PNG")
    with atomic_folder(tmp_path / "f") as tmp:
        (tmp / "t.md").write_text("x")
    write_junit(tmp_path / "j.xml", b"<x/>")
    want = _plain_mode(tmp_path)
    for p in (tmp_path / "a.png", tmp_path / "f" / "t.md", tmp_path / "j.xml"):
        assert stat.S_IMODE(p.stat().st_mode) == want, p
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.png", "f", "j.xml"]


def _clipped(fig) -> list[str]:
    """What of ``fig`` a reader would find cut: the drawing past the figure's edge (matplotlib's
    own tight box: only what is drawn counts), a point's label past its axes' frame."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    tight, page = fig.get_tightbbox(renderer), fig.bbox_inches
    out = []
    if tight.x0 < page.x0 - 0.01 or tight.y0 < page.y0 - 0.01 or tight.x1 > page.x1 + 0.01 \
            or tight.y1 > page.y1 + 0.01:
        out.append(f"the drawing {tight} goes past the figure {page}")
    for ax in fig.axes:  # a point's label inside its axes, clear of the frame and the next panel
        box = ax.bbox
        for t in ax.texts:
            e = t.get_window_extent(renderer)
            gap = 2  # px of clearance from the frame: a label touching it reads as cut
            if e.x0 < box.x0 + gap or e.x1 > box.x1 - gap or e.y0 < box.y0 + gap or e.y1 > box.y1 - gap:
                out.append(t.get_text())
    return out


@pytest.mark.slow
def test_pareto_plot_keeps_every_label_inside_the_figure():
    pytest.importorskip("matplotlib")
    from dyrac.experiment.runs.sweep import pareto_figure

    def row(law, marker, tt, ov, itae, gain, pareto=False):
        return {"law": law, "marker": marker, "travel_time_ms": tt, "output_velocity": ov,
                "itae_mrad_s2": itae, "gain": gain, "pareto": pareto}

    # the markers at the extremes of both panels (as H, L and the paper's A are in the first sweep)
    table = [row("fixed", "H", 305, 12.6, 2.85, 0.95, True), row("fixed", "L", 473, 13.0, 4.77, 1.03, True),
             row("exponential", "paper", 307, 10.4, 2.85, 0.74), row("peak_hold", "", 309, 11.7, 2.9, 0.9)]
    fig = pareto_figure(table, "a title")
    assert _clipped(fig) == []
    import matplotlib.pyplot as plt

    plt.close(fig)
