"""dyrac sweep: the grid, the folder (resume, lock, mismatch), the laws it writes, a Dask cluster."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.experiment.runs.sweep import (SweepDir, SweepMismatch, SweepOptions, grid_points, run_sweep,
                                    search_points)
from dyrac.harness.config import ConfigError, load_config
from dyrac.harness.parts import law_from

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]
# a small sweep: the baselines and one peak-hold law, two participants, one pair of trials
GRID = {"hold_decay": [0.3]}
OPTS = dict(participants=(1, 2), trials=2, seed=2, jobs=1, width=8, chunk=8)


@pytest.fixture(scope="module")
def protocol():
    return load_study_protocol()


@pytest.fixture(scope="module")
def reference(tmp_path_factory, protocol):
    out = tmp_path_factory.mktemp("sweep-ref")
    s = run_sweep(out, load_config(), protocol, grid_points(GRID), SweepOptions(**OPTS))
    return out, s


def _rows(path):
    with open(path, newline="") as f:
        return sorted(csv.DictReader(f), key=lambda r: (r["point"], r.get("participant", ""),
                                                       r.get("task", "")))


def test_grid_has_the_baselines_and_every_combination():
    pts = grid_points({"a": [3.0, 6.0], "hold_decay": [0.1, 0.2], "stiffness_cutoff_hz": [10.0, 20.0]})
    keys = {p.key for p in pts}
    for fc in ("10", "20"):
        assert {f"H:fixed:stiffness_cutoff_hz={fc}", f"L:fixed:stiffness_cutoff_hz={fc}",
                f"A:exponential:stiffness_cutoff_hz={fc}"} <= keys
    assert sum(p.law == "exponential" for p in pts) == 2 * 2 + 2  # a x fc, plus the paper's at each fc
    assert sum(p.law == "peak_hold" for p in pts) == 2 * 2 * 2
    s1, s2 = search_points({"a": (2.0, 9.0)}, 3, seed=4), search_points({"a": (2.0, 9.0)}, 3, seed=4)
    assert [p.key for p in s1] == [p.key for p in s2] and len(s1) == 3 + 6


def test_a_point_outside_the_configuration_ranges_is_refused(protocol, tmp_path):
    with pytest.raises(ConfigError, match="v_min: must be less than impedance.v_max"):
        run_sweep(tmp_path, load_config(), protocol, grid_points({"v_min": [7.0]}), SweepOptions(**OPTS))


@pytest.mark.slow
def test_sweep_table_plot_markers_and_resume(reference, protocol):
    out, s = reference
    table = {r["point"]: r for r in _rows(out / "points.csv")}
    assert {r["marker"] for r in table.values()} >= {"H", "L", "paper"}
    assert all(r["participants"] == "2" for r in table.values())
    for r in table.values():
        assert float(r["travel_time_ms"]) > 0 and float(r["output_velocity"]) > 0
    assert any(r["pareto"] == "1" for r in table.values())
    assert (out / "pareto.png").stat().st_size > 10_000
    units = _rows(out / "units.csv")
    assert len(units) == 4 * 2 * 2 and s.units_run == 16
    # the same command again: nothing to run, the same table
    again = run_sweep(out, load_config(), protocol, grid_points(GRID), SweepOptions(**OPTS))
    assert again.units_run == 0 and again.units_skipped == 16
    assert _rows(out / "points.csv") == list(table.values())


@pytest.mark.slow
def test_each_point_has_its_ci_over_participants_and_its_paired_difference_from_h(protocol, tmp_path):
    """The CI brackets the median; H's difference from itself is not given; a point's difference
    from H is the median of the participants' paired differences in units.csv."""
    opts = SweepOptions(**{**OPTS, "participants": (1, 2, 3, 4, 5)})
    run_sweep(tmp_path, load_config(), protocol, grid_points(GRID), opts)
    table = {r["marker"] or r["point"]: r for r in _rows(tmp_path / "points.csv")}
    units = _rows(tmp_path / "units.csv")
    for r in table.values():
        for col in ("travel_time_ms", "output_velocity"):
            assert float(r[col + "_lo"]) <= float(r[col]) <= float(r[col + "_hi"]), (r["point"], col)
    assert table["H"]["output_velocity_vs_h"] == "" and table["H"]["output_velocity_vs_h_p"] == ""
    paper = table["paper"]
    v = {(u["point"], u["participant"]): float(u["output_velocity"]) for u in units if u["task"] == "dynamic"}
    h_key = table["H"]["point"]
    d = sorted(v[(paper["point"], str(i))] - v[(h_key, str(i))] for i in range(1, 6))
    assert float(paper["output_velocity_vs_h"]) == pytest.approx(d[2], abs=1e-3)
    assert 0.0 < float(paper["output_velocity_vs_h_p"]) <= 1.0


@pytest.mark.slow
def test_a_sweep_with_training_has_its_participants_learn_and_keeps_its_folder_apart(protocol, tmp_path):
    """With training the counted blocks differ from the untrained sweep's (the participants learned
    with each law), a rerun is equal, and a folder of the other kind is refused."""
    trained = run_sweep(tmp_path / "t", load_config(), protocol, grid_points(GRID),
                        SweepOptions(**{**OPTS, "training": True}))
    plain = run_sweep(tmp_path / "p", load_config(), protocol, grid_points(GRID), SweepOptions(**OPTS))
    assert trained.units_run == plain.units_run == 16
    t_units, p_units = _rows(tmp_path / "t" / "units.csv"), _rows(tmp_path / "p" / "units.csv")
    assert [u["output_velocity"] for u in t_units] != [u["output_velocity"] for u in p_units]
    again = run_sweep(tmp_path / "t2", load_config(), protocol, grid_points(GRID),
                      SweepOptions(**{**OPTS, "training": True, "chunk": 3}))
    assert again.units_run == 16 and _rows(tmp_path / "t2" / "units.csv") == t_units
    with pytest.raises(SweepMismatch, match="another training"):
        run_sweep(tmp_path / "p", load_config(), protocol, grid_points(GRID),
                  SweepOptions(**{**OPTS, "training": True}))


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_to_the_same_result(reference, protocol, tmp_path):
    out, _ = reference
    # a sweep cut short: the first five units and half a line
    lines = (out / "units.csv").read_text().splitlines()
    (tmp_path / "sweep.json").write_text((out / "sweep.json").read_text())
    (tmp_path / "units.csv").write_text("\n".join(lines[:6]) + "\n" + lines[6][:17])
    s = run_sweep(tmp_path, load_config(), protocol, grid_points(GRID), SweepOptions(**OPTS))
    assert s.units_run == 11 and s.units_skipped == 5
    assert _rows(tmp_path / "units.csv") == _rows(out / "units.csv")
    assert _rows(tmp_path / "points.csv") == _rows(out / "points.csv")


@pytest.mark.slow
def test_another_sweep_in_the_same_folder_is_refused(reference, protocol):
    out, _ = reference
    with pytest.raises(SweepMismatch, match="another points"):
        run_sweep(out, load_config(), protocol, grid_points({"hold_decay": [0.5]}), SweepOptions(**OPTS))
    held = SweepDir(out)
    held.open({})  # any meta: only the lock matters here
    try:
        with pytest.raises(SweepMismatch, match="another dyrac sweep is writing"):
            run_sweep(out, load_config(), protocol, grid_points(GRID), SweepOptions(**OPTS))
    finally:
        held.close()


@pytest.mark.slow
def test_a_law_from_the_sweep_runs_unchanged_on_the_bench(reference):
    out, _ = reference
    row = next(r for r in _rows(out / "points.csv") if r["law"] == "peak_hold")
    cfg = load_config(out / row["config"])
    law = law_from(cfg)
    assert law.describe() == {"law": "peak_hold", "mode": "A", "a": 6.0, "v_min": 1.0, "v_max": 6.0,
                              "k_min": 10.0, "k_max": 100.0, "d_min": 0.01, "d_max": 0.7,
                              "hold_decay": 0.3}
    # dyrac run reads the same file through the same configuration path; dyrac sim runs it here
    r = subprocess.run(DYRAC + ["sim", "--config", str(out / row["config"]), "--duration", "0.2",
                                "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_a_dask_cluster_gives_the_single_process_result(reference, protocol, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, _ = reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, worker_dashboard_address=None) as cluster:
        opts = SweepOptions(**{**OPTS, "cluster": cluster.scheduler_address})
        s = run_sweep(tmp_path, load_config(), protocol, grid_points(GRID), opts)
    assert s.units_run == 16
    assert _rows(tmp_path / "units.csv") == _rows(out / "units.csv")
    assert _rows(tmp_path / "points.csv") == _rows(out / "points.csv")


@pytest.mark.parametrize("argv,msg", [
    (["--grid", "speed=1,2"], "expected KEY=V1,V2"),
    (["--grid", "a=1,nan"], "must be finite"),
    (["--grid", "a=x"], "is not a number"),
    (["--search", "3"], "needs at least one --range"),
    (["--range", "a=1:2"], "--range goes with --search"),
    (["--search", "2", "--range", "a=3:1"], "need finite LO < HI"),
    (["--trials", "1"], "--trials must be trials per block, from 2 to 1000"),
    (["--search", "100000000", "--range", "a=1:2"], "--search must be random points per law, from 1 to 100000"),
    (["--law", "cubic"], "unknown law"),
    (["--grid", "k_min=200"], "k_min: must be less than"),
    (["--cluster", "tcp://127.0.0.1:9"], "cannot reach the scheduler|needs Dask"),
])
@pytest.mark.slow
def test_cli_refuses_bad_input_in_one_line(tmp_path, argv, msg):
    r = subprocess.run(DYRAC + ["sweep", "--out", str(tmp_path / "s"), "--participants", "1", "--trials", "2",
                                "--quiet", *argv], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in err
    import re
    assert re.search(msg, err), err


@pytest.mark.slow
def test_cli_refuses_a_file_as_the_folder(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    r = subprocess.run(DYRAC + ["sweep", "--out", str(f), "--participants", "1", "--trials", "2"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not a folder" in r.stderr
