"""System identification: the closed loop's resonances against the analytic model, and the outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from dyrac.cli.main import main
from dyrac.harness.config import load_config
from dyrac.sysid.estimate import frf, peak
from dyrac.sysid.experiment import Excitation, identify
from dyrac.sysid.model import LoopModel

#: short sweeps around each resonance: fast, and still fine enough in frequency
FAST_L = Excitation(amplitude=0.005, f0=2.0, f1=8.0, sweep_time=6.0, tail=4.0, resolution=0.1)
FAST_H = Excitation(amplitude=0.02, f0=5.0, f1=30.0, sweep_time=8.0, tail=1.0, resolution=0.1)


@pytest.mark.slow
def test_low_impedance_resonance_is_at_4_5_hz():
    r = identify("L", FAST_L)
    assert not r.clipped and r.cycles == round(FAST_L.duration * 1000)
    natural = math.sqrt(10.0 / 0.0125) / (2 * math.pi)  # 4.50 Hz
    assert r.resonance_hz == pytest.approx(4.5, rel=0.03)
    assert r.resonance_hz == pytest.approx(natural, rel=0.01)
    assert r.analytic_resonance_hz == pytest.approx(natural, rel=0.002)
    assert r.tool_resonance_hz == pytest.approx(natural, rel=0.01)
    # the measured response follows the model around the resonance (within 10 % in magnitude;
    # right at the peak a 10 s record smears the 0.014-damped resonance over a few bins)
    f = r.impedance.f
    band = (f > 3.0) & (f < 7.0) & (np.abs(f - natural) > 0.45)
    model = np.abs(r.model.impedance(f[band]))
    assert np.allclose(r.impedance.magnitude[band], model, rtol=0.1)
    assert np.all(r.impedance.coherence[band] > 0.95)


@pytest.mark.slow
def test_high_impedance_resonance_matches_the_model():
    r = identify("H", FAST_H)
    assert not r.clipped
    assert r.resonance_hz == pytest.approx(r.analytic_resonance_hz, rel=0.03)
    assert r.tool_resonance_hz == pytest.approx(r.analytic_tool_resonance_hz, rel=0.03)
    # damping ratio 0.36: the impedance peak sits above sqrt(k/m)/2pi = 14.2 Hz, the
    # tool/handle peak below it
    assert r.model.natural_hz == pytest.approx(14.235, abs=1e-3)
    assert r.analytic_resonance_hz > r.model.natural_hz > r.analytic_tool_resonance_hz


def test_model_asymptotes():
    cfg = load_config()
    m = LoopModel.from_config(cfg, "L", 0.001)
    f = np.array([0.05, 0.1])
    # the tool follows the handle at low frequency, and feels like the tool's inertia
    assert np.abs(m.tool_over_handle(f)) == pytest.approx(1.0, abs=1e-3)
    assert peak(*_grid(m), (1.0, 30.0)) == pytest.approx(m.natural_hz, rel=1e-3)
    with pytest.raises(ValueError):
        LoopModel.from_config(cfg, "A", 0.001)


def _grid(model):
    f = np.geomspace(1, 30, 20000)
    return f, np.abs(model.impedance(f))


def test_welch_estimate_recovers_a_known_resonance():
    fs, f0, zeta = 1000.0, 7.3, 0.02
    b, a = signal.cont2discrete(([1.0], [1.0, 2 * zeta * 2 * np.pi * f0, (2 * np.pi * f0) ** 2]),
                                1 / fs, method="bilinear")[:2]
    rng = np.random.default_rng(1)
    x = rng.standard_normal(120_000)
    y = signal.lfilter(b.ravel(), a, x)
    h = frf(x, y, fs, resolution=0.05)
    assert peak(h.f, h.magnitude, (1, 30)) == pytest.approx(f0, rel=0.005)


@pytest.mark.slow
def test_cli_writes_bode_png_and_csv_and_prints_json(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["sysid", "--mode", "L", "A", "--f0", "2", "--f1", "12", "--sweep-time", "6",
            "--tail", "3", "--resolution", "0.1", "--out", str(out), "--json"]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    low = s["modes"]["L"]
    assert low["resonance_hz"] == pytest.approx(4.5, rel=0.03)
    assert low["analytic_resonance_hz"] == pytest.approx(4.5, rel=0.03)
    adaptive = s["modes"]["A"]
    assert "analytic_resonance_hz" not in adaptive and adaptive["paper_resonance_hz"] == 6.5
    # A: stiff when slow, soft when fast: it resonates between L's 4.5 Hz and H's 14.2 Hz
    assert 4.5 < adaptive["resonance_hz"] < 14.2
    png = (out / "bode.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    data = np.genfromtxt(out / "bode.csv", delimiter=",", names=True)
    assert {"f_hz", "L_z_mag", "L_z_mag_model", "L_tool_mag", "A_z_mag", "A_z_coherence"} \
        <= set(data.dtype.names)
    assert data["f_hz"][0] >= 2.0 and data["f_hz"][-1] <= 12.0
    i = np.argmax(data["L_z_mag"])
    assert data["f_hz"][i] == pytest.approx(4.5, abs=0.1)


def test_cli_usage_errors(tmp_path, capsys):
    for argv, text in [(["sysid", "--f0", "5", "--f1", "2"], "--f0 must be below --f1"),
                       (["sysid", "--amplitude", "-1"], "--amplitude"),
                       (["sysid", "--resolution", "0"], "--resolution"),
                       (["sysid", "--out", "/proc/nope/x"], "--out: cannot create")]:
        assert main(argv + ["--mode", "L"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("dyrac sysid: error: ") and text in err and err.count("\n") == 1, err


@pytest.mark.slow
def test_cli_refuses_a_folder_another_run_is_writing(tmp_path, capsys):
    from dyrac.hal.files import exclusive

    out = tmp_path / "out"
    out.mkdir()
    with exclusive(out):
        status = main(["sysid", "--mode", "L", "--f0", "2", "--f1", "12", "--sweep-time", "2",
                       "--tail", "1", "--resolution", "0.5", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and "another run is writing" in err, err
    assert list(out.iterdir()) == []
