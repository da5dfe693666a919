"""The estimator's error has the statistics of PX4's EKF2 on SIH (reference-autopilots/px4-sih)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from sitl_plant.estimator import PX4_SIH, ErrorModel, Estimator
from tests.reference_stats import PX4_SIH as REFERENCE
from tests.reference_stats import error_stats, recorded_altitude_error, recorded_roll_error, recorded_roughness, roughness

needs_recordings = pytest.mark.skipif(not REFERENCE.is_dir(), reason="reference recordings not available")
EKF_DT_MS = 8


def fly(seed: int, seconds: float, landed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Altitude error (up) [m], vertical velocity error (up) [m/s] and roll error [rad] of a
    vehicle holding still at 5 m, one sample per EKF update."""
    est = Estimator(np.random.default_rng(seed))
    n = int(seconds * 1000 / EKF_DT_MS)
    alt, vel, roll = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        t = i * EKF_DT_MS
        est.attitude(t - 4, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
        a = est.attitude(t, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0))
        p = est.position(t, (1.0, 2.0, -5.0), (0.0, 0.0, 0.0), landed)
        alt[i] = -p.position_m[2] - 5.0
        vel[i] = -p.velocity_m_s[2]
        roll[i] = a.euler_rad[0] - 0.1
    return alt, vel, roll


@functools.cache
def long_hover(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fly` for 900 s, computed once per seed: the tests that take its statistics share it
    (its arrays are read-only)."""
    out = fly(seed, 900.0)
    for x in out:
        x.flags.writeable = False
    return out


def within(value: float, reference: float, factor: float = 1.5) -> bool:
    return reference / factor <= value <= reference * factor


@needs_recordings
def test_altitude_error_has_the_recorded_mean_spread_and_correlation_time():
    ref = recorded_altitude_error()
    alt, _, _ = long_hover(seed=1)
    got = error_stats(alt[int(20_000 / EKF_DT_MS):], EKF_DT_MS / 1000)  # after the bias settled
    assert within(got.mean, ref.mean), (got, ref)
    assert within(got.std, ref.std), (got, ref)
    assert within(got.corr_s, ref.corr_s), (got, ref)


@needs_recordings
def test_roll_error_has_the_recorded_spread_and_correlation_time():
    ref = recorded_roll_error()
    _, _, roll = long_hover(seed=1)  # the altitude test's hover, computed once; the roll error has draws of its own
    got = error_stats(roll, EKF_DT_MS / 1000)
    assert abs(got.mean) < 0.01
    assert within(got.std, ref.std), (got, ref)
    assert within(got.corr_s, ref.corr_s), (got, ref)


def test_velocity_error_is_the_derivative_of_the_position_error_but_for_a_few_millimetres():
    alt, vel, _ = fly(seed=3, seconds=60.0)
    dt = EKF_DT_MS / 1000
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt)))
    # The position alone carries a small fast error (std 3 mm), as EKF2's does.
    assert np.max(np.abs(alt - alt[0] - integral)) < 0.02  # m, against errors of ~0.25 m
    assert np.std(vel) > 0.05  # and it is not zero
    no_position_noise = ErrorModel(alt_position_noise_std_m=0.0)
    est = Estimator(np.random.default_rng(3), no_position_noise)
    pos = [est.position(t, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), False) for t in range(0, 60_000, EKF_DT_MS)]
    slope = np.diff([p.position_m[2] for p in pos]) / dt
    assert np.max(np.abs(slope - np.array([p.velocity_m_s[2] for p in pos[1:]]))) < 0.005  # m/s: exact then


def test_on_the_ground_the_estimate_sits_at_its_ground_offset():
    alt, _, _ = fly(seed=4, seconds=120.0, landed=True)
    lo, hi = PX4_SIH.ground_offset_m
    assert lo - 0.3 < np.mean(alt) < hi + 0.3
    est = Estimator(np.random.default_rng(4))
    assert lo <= est.ground_offset_m <= hi


def test_same_seed_same_estimate_and_another_seed_another():
    a = fly(seed=5, seconds=5.0)
    b = fly(seed=5, seconds=5.0)
    c = fly(seed=6, seconds=5.0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_quaternion_matches_the_euler_angles():
    est = Estimator(np.random.default_rng(7))
    a = est.attitude(0, (0.3, -0.2, 3.1), (0.0, 0.0, 0.0))
    w, x, y, z = a.q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(2 * (w * y - z * x))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert (roll, pitch, yaw) == pytest.approx(a.euler_rad, abs=1e-9)
    assert -math.pi <= a.euler_rad[2] < math.pi


def test_samples_out_of_order_and_bad_models_are_refused():
    est = Estimator(np.random.default_rng(8))
    est.position(100, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    with pytest.raises(ValueError, match="older"):
        est.position(96, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    with pytest.raises(ValueError, match="alt_drift_corr_s"):
        ErrorModel(alt_drift_corr_s=0.0)
    with pytest.raises(ValueError, match="ground_offset_m"):
        ErrorModel(ground_offset_m=(0.5, 0.1))


@needs_recordings
def test_error_is_no_rougher_and_no_smoother_than_the_recording():
    """What the vehicle is made to follow: the structure functions of the altitude and
    roll errors and the vertical velocity error's step-to-step change, each within x1.3
    of the recordings' (a long flight: over 60 s the 1 s altitude lag varies by +-28 %
    from seed to seed, over 300 s or more by +-5 %)."""
    ref = recorded_roughness()
    alt, vel, roll = long_hover(seed=1)
    settled = int(20_000 / EKF_DT_MS)
    got = roughness(alt[settled:], vel[settled:], roll[settled:], EKF_DT_MS / 1000)
    for lag, value in ref.alt_sf_m.items():
        assert within(got.alt_sf_m[lag], value, 1.3), ("altitude", lag, got.alt_sf_m[lag], value)
    assert within(got.vz_diff_std_m_s, ref.vz_diff_std_m_s, 1.3), (got.vz_diff_std_m_s, ref.vz_diff_std_m_s)
    for lag, value in ref.roll_sf_rad.items():
        assert within(got.roll_sf_rad[lag], value, 1.3), ("roll", lag, got.roll_sf_rad[lag], value)
