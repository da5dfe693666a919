"""Metrics against values worked out by hand."""

import math

import numpy as np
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


def _irregular_hold(seed: int = 7, n: int = 300):
    """A zero-order-hold signal on PX4-like irregular sample times (gaps of 4/8/12/16 ms), and the same
    signal on the regular 4 ms grid that the irregular times fall on (each value repeated while held)."""
    rng = np.random.default_rng(seed)
    gaps_ms = rng.choice([4, 8, 12, 16], size=n, p=[0.84, 0.14, 0.014, 0.006])
    t_ms = np.concatenate([[0], np.cumsum(gaps_ms)[:-1]])
    x = 1.0 - np.exp(-t_ms / 300.0) + 0.002 * rng.standard_normal(n)
    u = np.cos(t_ms / 100.0) + 0.1 * rng.standard_normal(n)
    end_ms = int(t_ms[-1] + gaps_ms[-1])
    grid = np.arange(0, end_ms, 4)
    held = np.searchsorted(t_ms, grid, side="right") - 1
    irregular = ([float(v) / 1000.0 for v in t_ms], x.tolist(), u.tolist())
    regular = ([float(v) / 1000.0 for v in grid], x[held].tolist(), u[held].tolist())
    return irregular, regular, end_ms / 1000.0


def test_irregular_samples_weigh_each_value_by_how_long_it_held():
    (t, x, u), (tg, xg, ug), end_s = _irregular_hold()
    assert len(tg) > 1.15 * len(t)  # the stream really has gaps
    m = metrics.compute(t, x, [1.0] * len(t), u, end_s=end_s)
    g = metrics.compute(tg, xg, [1.0] * len(tg), ug, end_s=end_s)
    # The same held signal, sampled at its changes or every 4 ms: the same integrals.
    for name in ("rms", "ss_error", "energy", "control_tv", "settling_time_s", "overshoot"):
        assert getattr(m, name) == pytest.approx(getattr(g, name), rel=1e-9, abs=1e-12), name
    w = [b - a for a, b in zip(t, t[1:])] + [end_s - t[-1]]
    assert m.energy == pytest.approx(sum(ui * ui * wi for ui, wi in zip(u, w)), rel=1e-12)
    # A sample count would weigh a value held 16 ms like one held 4 ms: not what was computed.
    by_count = sum(ui * ui for ui in u) * (end_s - t[0]) / len(u)
    assert abs(m.energy - by_count) > 1e-3 * m.energy


def test_the_last_sample_holds_until_the_window_end():
    t, x, r, u = [0.0, 0.004, 0.02], [0.0, 0.0, 0.0], [0.0] * 3, [1.0, 2.0, 3.0]
    assert metrics.compute(t, x, r, u, end_s=0.024).energy == pytest.approx(0.004 * 1 + 0.016 * 4 + 0.004 * 9)
    # Without the window end, the last sample holds for the gap before it.
    assert metrics.compute(t, x, r, u).energy == pytest.approx(0.004 * 1 + 0.016 * 4 + 0.016 * 9)


def test_steady_state_is_the_last_fifth_of_the_window_by_time_not_by_count():
    # 0.8 s of sparse samples (one per 0.1 s) with e = 1, then 0.2 s of dense ones (every 1 ms) with e = 0:
    # the last 20 % of the time holds e = 0 only, although it is most of the samples.
    t = [0.1 * k for k in range(8)] + [0.8 + 0.001 * k for k in range(200)]
    x = [1.0] * 8 + [0.0] * 200
    m = metrics.compute(t, x, [0.0] * len(t), [0.0] * len(t), end_s=1.0)
    assert m.ss_error == 0.0 and m.ss_abs_max == 0.0
    assert m.rms == pytest.approx(math.sqrt(0.8))


def test_a_trace_window_starting_between_samples_covers_its_start_with_the_value_held_there():
    from mission.trace import Trace

    trace = Trace()
    # Samples at 0, 0.9, 1.012, 1.02 ... every 8 ms: the window [1, 2) starts 12 ms before its first sample.
    times = [0.0, 0.9] + [1.012 + 0.008 * k for k in range(124)]
    for _k, tk in enumerate(times):
        z = 2.0 if tk < 1.0 else 1.0
        trace.append(tk, {"z": z, "roll": 0.0, "pitch": 0.0, "yaw": 0.0},
                     {"z": 1.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0}, (z, 0.0, 0.0, 0.0), None)
    m = trace.metrics(1.0, 2.0)["z"]
    # e = 1 held over [1, 1.012), e = 0 after: rms = sqrt(0.012 / 1.0); u = 2 then 1.
    assert m.rms == pytest.approx(math.sqrt(0.012))
    assert m.energy == pytest.approx(0.012 * 4.0 + (2.0 - 1.012) * 1.0)
    assert m.control_tv == pytest.approx(1.0)
