"""The paper's measures on hand-made trajectories whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from dyrac.experiment.domain.measures import DynamicMeasure, PrecisionMeasure

DT = 0.001


def feed_precision(m: PrecisionMeasure, t, handle, tool):
    final_at = None
    for ti, h, x in zip(t, handle, tool):
        if m.update(float(ti), float(h), float(x)) and final_at is None:
            final_at = float(ti)
    return m.finish(), final_at


def ramp(t, t0, t1, x0, x1):
    return np.clip(x0 + (x1 - x0) * (t - t0) / (t1 - t0), min(x0, x1), max(x0, x1))


def test_precision_ramp_travel_time_and_itae_analytic():
    # handle and tool move together at 1 rad/s from 0.2 s to 0.5 s: 0 -> 0.3 rad
    t = np.arange(0, 2000) * DT
    x = ramp(t, 0.2, 0.5, 0.0, 0.3)
    r, final_at = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, x, x)
    onset = 0.23  # handle moved 0.03 rad
    entry = 0.471  # first sample with |x - 0.3| < 0.03 (at 0.470 it is exactly 0.03)
    assert r.settled
    assert r.onset == pytest.approx(onset, abs=1.1e-3)
    assert r.travel_time == pytest.approx(entry - onset, abs=1.1e-3)
    assert final_at == pytest.approx(entry + 0.5, abs=1.1e-3)  # result known after the hold
    # ITAE = int_0^T tau (0.27 - tau) dtau, tau from the onset
    T = r.travel_time
    expected = 0.27 * T ** 2 / 2 - T ** 3 / 3
    assert r.itae == pytest.approx(expected, rel=0.02)
    assert r.travel_time_bound is None and r.itae_bound is None


def test_precision_step_has_zero_travel_and_itae():
    t = np.arange(0, 1500) * DT
    x = np.where(t >= 0.3, 0.3, 0.0)
    r, _ = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, x, x)
    assert r.settled and r.onset == pytest.approx(0.3)
    assert r.travel_time == pytest.approx(0.0) and r.itae == pytest.approx(0.0)


def test_precision_overshoot_back_out_of_the_band_restarts_the_hold():
    t = np.arange(0, 2000) * DT
    handle = ramp(t, 0.1, 0.3, 0.0, 0.3)
    tool = handle.copy()
    # in the band from 0.3 s, out again (overshoot to 0.35) from 0.6 to 0.7 s, then back
    tool[(t >= 0.6) & (t < 0.7)] = 0.35
    r, _ = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, handle, tool)
    onset = 0.12
    assert r.settled
    assert r.travel_time == pytest.approx(0.7 - onset, abs=1.1e-3)
    # a shorter excursion than the hold would have settled at the first entry
    tool2 = handle.copy()
    tool2[(t >= 0.9) & (t < 0.95)] = 0.35  # after the 0.5 s hold already passed
    r2, _ = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, handle, tool2)
    first_entry = 0.1 + 0.27 / 0.3 * 0.2 + DT
    assert r2.travel_time == pytest.approx(first_entry - onset, abs=2.1e-3)  # both ends on a sample


def test_precision_never_settling_gives_no_measure_but_a_bound():
    t = np.arange(0, 2000) * DT
    handle = ramp(t, 0.1, 0.3, 0.0, 0.3)
    tool = handle + np.where(t > 0.3, 0.06 * np.sin(2 * np.pi * 4.5 * t), 0.0)  # rings forever
    r, final_at = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, handle, tool)
    assert final_at is None
    assert not r.settled and r.travel_time is None and r.itae is None
    assert r.onset == pytest.approx(0.12, abs=1.1e-3)
    # the last in-band run is shorter than the hold: the bound is where it began, or the end
    assert r.travel_time_bound is not None and 0.0 < r.travel_time_bound <= t[-1] - 0.12 + 1e-9
    assert r.itae_bound is not None and r.itae_bound > 0


def test_precision_in_band_at_the_end_but_too_short_bounds_at_its_entry():
    t = np.arange(0, 2000) * DT
    handle = ramp(t, 1.5, 1.7, 0.0, 0.3)  # a late move: in the band from about 1.68 s
    r, _ = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, handle, handle)
    assert not r.settled
    assert r.travel_time_bound == pytest.approx((1.5 + 0.9 * 0.2 + DT) - (1.5 + 0.02), abs=1.1e-3)


def test_precision_no_movement():
    t = np.arange(0, 2000) * DT
    z = np.zeros_like(t) + 0.01  # a drift below the 0.03 rad threshold
    r, _ = feed_precision(PrecisionMeasure(0.0, 0.3, 0.0), t, z, z)
    assert r.onset is None and not r.settled and r.travel_time is None
    assert r.travel_time_bound is None


def test_precision_onset_is_relative_to_where_the_handle_was():
    t = np.arange(0, 1000) * DT
    h = ramp(t, 0.2, 0.4, 0.5, 0.2)  # backward 0.3 rad from 0.5
    r, _ = feed_precision(PrecisionMeasure(0.0, 0.2, 0.5), t, h, h)
    assert r.onset == pytest.approx(0.2 + 0.02, abs=1.1e-3)
    assert r.settled


def test_precision_parameters_are_checked():
    with pytest.raises(ValueError):
        PrecisionMeasure(0.0, 0.3, 0.0, band=0.0)


def feed_dynamic(m: DynamicMeasure, t, hv, x, v):
    hit_at = None
    for row in zip(t, hv, x, v):
        if m.update(*map(float, row)) and hit_at is None:
            hit_at = float(row[0])
    return m.finish(), hit_at


def test_dynamic_peak_velocity_before_impact_and_gain():
    t = np.arange(0, 1000) * DT
    # backswing (negative velocities), then forward; the wall at 0.4 rad
    v = np.where(t < 0.3, -2.0, np.where(t < 0.6, 20.0 * (t - 0.3) / 0.3, 20.0))
    x = np.cumsum(v) * DT
    hv = v / 1.5  # the handle is 1.5x slower than the tool
    m = DynamicMeasure(0.0, 0.4)
    r, hit_at = feed_dynamic(m, t, hv, x, v)
    i = int(np.argmax(x >= 0.4))
    assert r.impacted and hit_at == pytest.approx(t[i])
    assert r.impact_time == pytest.approx(t[i])
    assert r.max_output_velocity == pytest.approx(v[:i].max())
    assert r.max_handle_velocity == pytest.approx(hv[:i].max())
    assert r.gain == pytest.approx(1.5)


def test_dynamic_ignores_what_happens_at_and_after_the_impact():
    x = np.array([0.0, 0.1, 0.2, 0.3, 0.31, 0.2])
    v = np.array([1.0, 5.0, 8.0, 30.0, 40.0, 50.0])  # the wall's own transient at impact
    hv = np.array([1.0, 4.0, 4.0, 60.0, 60.0, 60.0])
    t = np.arange(len(x)) * DT
    r, _ = feed_dynamic(DynamicMeasure(0.0, 0.3), t, hv, x, v)
    assert r.max_output_velocity == pytest.approx(8.0)
    assert r.gain == pytest.approx(2.0)


def test_dynamic_no_impact():
    t = np.arange(0, 500) * DT
    x = 0.1 * np.sin(t)
    r, hit_at = feed_dynamic(DynamicMeasure(0.0, 0.5), t, np.cos(t), x, 0.1 * np.cos(t))
    assert hit_at is None
    assert not r.impacted and r.max_output_velocity is None and r.gain is None


def test_dynamic_impact_on_the_first_sample_has_no_velocity():
    r, _ = feed_dynamic(DynamicMeasure(0.0, 0.0), [0.0], [1.0], [0.0], [1.0])
    assert r.impacted and r.max_output_velocity is None and r.gain is None
