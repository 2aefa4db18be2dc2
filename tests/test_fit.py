"""The fit of the synthetic participants: only H and L are simulated, it is repeatable, its
command refuses bad input in one line, and it lowers the cost it reports."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from dyrac.cli.fit import seeds_arg
from dyrac.experiment.runs import fit
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.harness.config import load_config


def _setup(participants=2, trials=2):
    return fit.Setup(load_config(None, None), load_study_protocol(None).raw,
                     tuple(range(1, participants + 1)), trials, (11,))


@pytest.mark.slow
def test_an_evaluation_scores_only_h_and_l_and_is_repeatable(monkeypatch):
    from dyrac.experiment.simulation import batch

    seen = []
    real = batch.run_chains

    def spy(cfg, protocol, chains, **kw):
        seen.extend(job.spec.condition for chain in chains for job in chain)
        return real(cfg, protocol, chains, **kw)

    monkeypatch.setattr(batch, "run_chains", spy)
    scored = []
    real_summarise = fit.summarise

    def summarise(rows):
        scored.extend(r["condition"] for r in rows)
        return real_summarise(rows)

    monkeypatch.setattr(fit, "summarise", summarise)
    setup = _setup()
    x = {n: v[0] for n, v in fit.FREE.items()}
    a = fit.evaluate(setup, x)
    b = fit.evaluate(setup, x)
    # every condition is practised in the study's order; only H and L are scored
    assert set(seen) == {"PR", "PC", "PA", "DR", "DC", "DA"}
    assert set(scored) == set(fit.HL_CONDITIONS)
    assert a == b and set(a) == set(fit.MEASURES)
    assert all(v[0] > 0 for v in a.values())


@pytest.mark.slow
def test_the_fit_writes_its_best_point_and_never_a_worse_one(tmp_path):
    out = tmp_path / "fit.toml"
    setup = _setup()
    x, sim, cost = fit.fit(setup, 1, 1, log=open("/dev/null", "w"), out=out)
    start = fit.cost_of(fit.residuals(fit.evaluate(setup, {n: v[0] for n, v in fit.FREE.items()}),
                                      fit.paper_targets()))
    assert cost <= start
    written = fit.read_fit(out, strict=True)
    assert written == pytest.approx(x, rel=1e-5)
    assert f"{cost:.4f}" in out.read_text()


@pytest.mark.parametrize("argv, text", [
    (["--trials", "3"], "--trials must be even"),
    (["--participants", "1"], "--participants must be a number of participants, from 2 to 10000"),
    (["--jobs", "1000"], "--jobs must be worker processes, from 1 to 256"),
    (["--start", "/nonexistent/fit.toml"], "no such file"),
    (["--start", "/"], "Is a directory"),
    (["--out", "/nonexistent/dir/fit.toml"], "does not exist"),
    (["--out", "/"], "is a folder"),
    (["--out", "harness/defaults.toml"], "shipped configuration"),
    (["--out", "README.md"], "is not a fit's file"),
])
@pytest.mark.slow
def test_the_fit_command_refuses_bad_input(argv, text):
    r = subprocess.run([sys.executable, "-m", "dyrac", "fit", *argv], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 2
    assert text in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_failed_write_keeps_the_last_whole_file_and_no_scrap(tmp_path, monkeypatch):
    out = tmp_path / "fit.toml"
    out.write_text("[fitted]\nreach_time = 0.5\n")
    setup = _setup()
    sim = fit.evaluate(setup, {n: v[0] for n, v in fit.FREE.items()})

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(fit.files.os, "replace", full_disk)
        with pytest.raises(OSError):
            fit.write_fit(out, {"reach_time": 0.4}, sim, 1.0, setup)
    assert fit.read_fit(out) == {"reach_time": 0.5}
    assert [p.name for p in tmp_path.iterdir()] == ["fit.toml"]


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_start_value_that_is_not_a_number_is_refused(tmp_path, value):
    bad = tmp_path / "bad.toml"
    bad.write_text(f"[fitted]\nreach_time = {value}\n")
    with pytest.raises(ValueError, match="is outside"):
        fit.read_fit(bad, strict=True)


def test_a_start_file_must_name_free_parameters_within_their_bounds(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fitted]\nreach_time = 5.0\n")
    with pytest.raises(ValueError, match="reach_time = 5 is outside"):
        fit.read_fit(bad, strict=True)
    bad.write_text("[fitted]\nfoo = 1.0\n")
    with pytest.raises(ValueError, match="foo is not a free parameter"):
        fit.read_fit(bad, strict=True)


@pytest.mark.parametrize("sig, status, word", [("SIGINT", 130, "dyrac fit: interrupted (SIGINT): "),
                                                ("SIGTERM", 143, "dyrac fit: interrupted (SIGTERM): ")])
@pytest.mark.slow
def test_the_fit_stopped_mid_run_keeps_a_whole_file_and_says_so_in_one_line(tmp_path, sig, status, word):
    """SIGINT (Ctrl-C) or SIGTERM to the fit during its Jacobian: the best evaluation so far stays in a whole file, no scrap, one line, no worker left.
    The fit starts with SIGINT ignored, as a background job of a script does (Python would leave
    it so, and the fit would run on): Ctrl-C must still end it."""
    import os
    import signal
    import time

    out = tmp_path / "fit.toml"
    p = subprocess.Popen([sys.executable, "-m", "dyrac", "fit", "--out", str(out), "--participants",
                          "6", "--trials", "4", "--iterations", "50"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        deadline = time.monotonic() + 120
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # into the Jacobian, its workers busy
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == status
    lines = [x for x in err.splitlines() if not x.startswith(("   ", "start", "iteration"))]
    assert len(lines) == 1 and lines[0].startswith(word) and "Traceback" not in err
    assert fit.read_fit(out, strict=True)
    assert [x.name for x in tmp_path.iterdir()] == ["fit.toml"]


def test_every_value_the_fit_can_write_is_the_value_in_effect():
    """A free parameter's bounds lie within the population's clip range: a value outside it would
    be clipped when participants are drawn, written in the file but never simulated."""
    for name, (start, lo, hi, _) in fit.FREE.items():
        if name == "spread":
            continue
        assert lo <= start <= hi
        for value in (lo, hi):
            assert fit.population_for({name: value})[name][0] == value, name


def test_the_shipped_fit_is_within_its_bounds():
    from dyrac.experiment.participants.synthetic import FIT_PATH

    values = fit.read_fit(FIT_PATH, strict=True)
    assert set(values) == set(fit.FREE)


def test_the_fit_pools_several_samples_and_refuses_to_fit_one(monkeypatch, tmp_path):
    # every sample's participants are simulated in one batch and scored as one population (the
    # batch itself is stood in for: what it computes is the batch tests' business, and a study
    # of four participants would take minutes here)
    from dyrac.experiment.simulation import batch

    people = []

    def run_chains(cfg, protocol, chains, width, record_trace=True):
        people.extend(c[0].key for c in chains)
        assert width == len(chains) and not record_trace
        return []

    monkeypatch.setattr(batch, "run_chains", run_chains)
    setup = fit.Setup(load_config(None, None), load_study_protocol(None).raw, (1, 2), 2, (11, 12))
    fit.evaluate(setup, {n: v[0] for n, v in fit.FREE.items()})
    assert sorted(people) == [(11, 1), (11, 2), (12, 1), (12, 2)]
    # the command line takes lists and ranges of at least two seeds
    assert seeds_arg("101-104") == (101, 102, 103, 104)
    assert seeds_arg("5,7,7,9") == (5, 7, 9)
    for bad in ("1", "3,3", "4-2", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            seeds_arg(bad)
    # what a fit saw is recorded and read back, the earlier fits' samples with it
    out = tmp_path / "fit.toml"
    sim = {k: (1.0, 1.0) for k in fit.MEASURES}
    fit.write_fit(out, {n: v[0] for n, v in fit.FREE.items()}, sim, 0.5, setup, 1, None, (1,))
    assert fit.seen_seeds(out) == (11, 12, 1)


def test_the_shipped_fit_names_the_samples_it_saw():
    seen = fit.seen_seeds()
    assert len(seen) >= 2 and 1 in seen  # seed 1, the study's default, is not called held out


def test_a_start_fit_of_another_dbc_or_setup_is_refused(tmp_path, capsys):
    """A fit is keyed on the DBC's protocol identity and the configuration's and protocol's
    content: --start continues the same problem, or is refused in one line."""
    cfg = load_config(None, None)
    raw = load_study_protocol(None).raw
    setup = fit.Setup(cfg, raw, (1, 2), 2, (11, 12))
    out = tmp_path / "fit.toml"
    sim = {k: (1.0, 1.0) for k in fit.MEASURES}
    fit.write_fit(out, {n: v[0] for n, v in fit.FREE.items()}, sim, 0.5, setup)
    assert fit.check_start(out, setup) is None
    text = out.read_text()
    ident, _ = fit.setup_key(setup)
    other_dbc = tmp_path / "other.toml"
    other_dbc.write_text(text.replace(f'dbc_identity = "{ident}"', 'dbc_identity = "2.0 #00000000"'))
    with pytest.raises(ValueError, match="protocol identity 2.0 #00000000"):
        fit.check_start(other_dbc, setup)
    changed = fit.Setup({**cfg, "impedance": {**cfg["impedance"], "k_max": cfg["impedance"]["k_max"] / 2}},
                        raw, (1, 2), 2, (11, 12))
    with pytest.raises(ValueError, match="another configuration or study protocol"):
        fit.check_start(out, changed)
    old = tmp_path / "old.toml"
    old.write_text(text.split("[setup]")[0] + "[samples]" + text.split("[samples]")[1])
    assert "does not say which DBC" in fit.check_start(old, setup)
    # the command: one line, exit 2, before any evaluation
    from dyrac.cli.main import main

    assert main(["fit", "--start", str(other_dbc), "--out", str(tmp_path / "new.toml")]) == 2
    err = capsys.readouterr().err
    assert "protocol identity 2.0 #00000000" in err and len(err.strip().splitlines()) == 1, err
