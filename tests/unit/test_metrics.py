"""Metrics against values worked out by hand."""

import math

import pytest

from mission import metrics


def test_metrics_match_hand_computed_values():
    # 10 samples 0.1 s apart: a step from x0 = 0 towards r = 1 with a 20 % overshoot.
    t = [0.1 * k for k in range(10)]
    x = [0.0, 0.5, 1.2, 1.1, 1.0, 1.0, 1.0, 1.0, 1.01, 0.99]
    r = [1.0] * 10
    u = [2.0, 1.0, -1.0, 0.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    m = metrics.compute(t, x, r, u, rotor_energy_j=12.5)
    e = [xi - 1.0 for xi in x]
    assert m.rms == pytest.approx(math.sqrt(sum(v * v for v in e) / 10))
    # Last 20 % of the 1.0 s window: samples at t >= 0.8 -> e = 0.01, -0.01.
    assert m.ss_error == pytest.approx(0.0, abs=1e-15)
    assert m.ss_abs_max == pytest.approx(0.01)
    assert m.energy == pytest.approx(0.1 * (4 + 1 + 1 + 0 + 6 * 0.25))
    assert m.control_tv == pytest.approx(1 + 2 + 1 + 0.5)
    # 2 % band of the unit excursion: last sample outside is t = 0.3 (e = 0.1).
    assert m.settling_time_s == pytest.approx(0.4)
    assert m.overshoot == pytest.approx(0.2)
    assert m.rotor_energy_j == 12.5


def test_overshoot_is_signed_by_the_direction_of_travel():
    t = [0.0, 1.0, 2.0, 3.0]
    m = metrics.compute(t, [0.0, -0.2, -0.33, -0.3], [-0.3] * 4, [0.0] * 4)
    assert m.overshoot == pytest.approx(0.1)
    m = metrics.compute(t, [0.0, -0.2, -0.29, -0.3], [-0.3] * 4, [0.0] * 4)
    assert m.overshoot == 0.0


def test_settling_and_overshoot_are_undefined_where_they_mean_nothing():
    t = [0.0, 1.0, 2.0, 3.0]
    sine = [0.0, 1.0, 0.0, -1.0]
    m = metrics.compute(t, [0.0, 0.5, 0.5, -0.5], sine, [0.0] * 4)
    assert m.overshoot is None
    assert m.settling_time_s is None  # the last sample is still outside the band
    flat = metrics.compute(t, [0.0] * 4, [0.0] * 4, [0.0] * 4)
    assert flat.settling_time_s is None and flat.overshoot is None
    held = metrics.compute(t, [5.00001, 5.00003, 4.99998, 5.0], [5.0] * 4, [0.0] * 4)  # a hold, not a step
    assert held.settling_time_s is None and held.overshoot is None


def test_bad_series_are_rejected():
    with pytest.raises(metrics.MetricsError, match="at least 2 samples"):
        metrics.compute([0.0], [0.0], [0.0], [0.0])
    with pytest.raises(metrics.MetricsError, match="equal lengths"):
        metrics.compute([0.0, 1.0], [0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(metrics.MetricsError, match="strictly increasing"):
        metrics.compute([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
