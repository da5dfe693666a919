"""The attitude filter between ATTITUDE and the law (companion.control.filters), and the law behind it."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.control import filters, flight
from companion.control.common import Reference

F = filters.AttitudeFilter(gyro_cutoff_rad_s=100.0, observer_rad_s=15.0, damping=1.0)


def _run(f: filters.AttitudeFilter, angle: Callable[[float], float], rate: Callable[[float], float], t_end: float,
         dt: float = 0.004) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, filtered angle and rate of roll for the reported ``angle(t)`` and ``rate(t)``."""
    st = filters.initial_state((angle(0.0), 0.0, 0.0), (rate(0.0), 0.0, 0.0))
    ts, a, r = [], [], []
    t = 0.0
    while t < t_end:
        t += dt
        st = filters.step(f, st, (angle(t), 0.0, 0.0), (rate(t), 0.0, 0.0), dt)
        ts.append(t)
        a.append(st.angle_rad[0])
        r.append(filters.rate(st)[0])
    return np.array(ts), np.array(a), np.array(r)


def _gain_from_angle(f: filters.AttitudeFilter, w: float) -> float:
    """Amplitude of the filter's angle for a reported angle sin(w t) with a still gyro."""
    t, a, _ = _run(f, lambda t: math.sin(w * t), lambda t: 0.0, 20.0 / min(w, 1.0) + 4.0)
    tail = t > t[-1] - 2.0 * math.pi / w * 3
    return float(np.max(np.abs(a[tail])))


def _gain_from_gyro(f: filters.AttitudeFilter, w: float) -> float:
    """Amplitude of the filter's angle for a gyro reporting the rate of sin(w t), the angle still."""
    t, a, _ = _run(f, lambda t: 0.0, lambda t: w * math.cos(w * t), 20.0 / min(w, 1.0) + 4.0)
    tail = t > t[-1] - 2.0 * math.pi / w * 3
    return float(np.max(np.abs(a[tail])))


def test_consistent_angle_and_rate_pass_through() -> None:
    # Angle and gyro agree: the filter gives both back (to the gyro low-pass's lag).
    t, a, r = _run(F, lambda t: 0.2 * math.sin(2.0 * t), lambda t: 0.4 * math.cos(2.0 * t), 5.0)
    assert np.max(np.abs(a[t > 1.0] - 0.2 * np.sin(2.0 * t[t > 1.0]))) < 2e-3
    assert np.max(np.abs(r[t > 1.0] - 0.4 * np.cos(2.0 * t[t > 1.0]))) < 1e-2


def test_angle_step_with_still_gyro_is_followed_without_error() -> None:
    # The reported angle steps while the gyro sees nothing (the estimate moved, not the vehicle):
    # the filter follows, critically damped, to the new angle with no steady error and no rate left.
    t, a, r = _run(F, lambda t: 0.01 if t > 0.0 else 0.0, lambda t: 0.0, 2.0)
    assert a[-1] == pytest.approx(0.01, abs=1e-9)
    assert abs(r[-1]) < 1e-8
    assert np.max(a) <= 0.01 * 1.15  # (k1 s + k2) / (s + w)^2 overshoots by at most 13.5 %
    i90 = int(np.argmax(a >= 0.009))
    assert 0.05 < t[i90] < 0.3  # 90 % within a few 1/w_o


def test_frequency_response_is_complementary() -> None:
    # Well below w_o the reported angle passes and the gyro's integral is removed; well above, the reverse.
    assert _gain_from_angle(F, 1.0) == pytest.approx(1.0, abs=0.02)
    assert _gain_from_gyro(F, 1.0) < 0.01
    assert _gain_from_angle(F, 150.0) < 0.25
    assert _gain_from_gyro(F, 60.0) == pytest.approx(1.0 / math.hypot(1.0, 60.0 / 100.0), rel=0.1)


def test_irregular_steps_match_regular_ones() -> None:
    # The exact solution over each dt: 8 ms steps give what two 4 ms steps give (held inputs).
    st = filters.initial_state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    one = filters.step(F, st, (0.01, -0.02, 0.5), (0.0, 0.0, 0.0), 0.008)
    two = filters.step(F, filters.step(F, st, (0.01, -0.02, 0.5), (0.0, 0.0, 0.0), 0.004),
                       (0.01, -0.02, 0.5), (0.0, 0.0, 0.0), 0.004)
    assert one.angle_rad == pytest.approx(two.angle_rad, abs=1e-12)
    assert filters.rate(one) == pytest.approx(filters.rate(two), abs=1e-9)


@pytest.mark.parametrize("damping", [0.5, 1.0, 2.0])
def test_every_damping_converges(damping: float) -> None:
    f = filters.AttitudeFilter(100.0, 15.0, damping)
    _, a, r = _run(f, lambda t: -0.05, lambda t: 0.0, 4.0)
    assert a[-1] == pytest.approx(-0.05, abs=1e-7)
    assert abs(r[-1]) < 1e-6


def test_yaw_crosses_pi_the_short_way() -> None:
    st = filters.initial_state((0.0, 0.0, math.pi - 0.01), (0.0, 0.0, 0.0))
    lowest = 0.0
    for _ in range(500):
        st = filters.step(F, st, (0.0, 0.0, -math.pi + 0.01), (0.0, 0.0, 0.0), 0.004)
        lowest = min(lowest, filters.rate(st)[2])
    assert st.angle_rad[2] == pytest.approx(-math.pi + 0.01, abs=1e-9)
    assert lowest > -1.0  # it moved the 0.02 rad across pi, not 2 pi - 0.02 the long way
    assert max(abs(x) for x in filters.rate(st)) < 1e-6


def test_bad_constants_and_dt_are_refused() -> None:
    with pytest.raises(ValueError, match="observer_rad_s"):
        filters.AttitudeFilter(100.0, 0.0)
    with pytest.raises(ValueError, match="gyro_cutoff_rad_s"):
        filters.AttitudeFilter(float("nan"), 15.0)
    with pytest.raises(ValueError, match="damping"):
        filters.AttitudeFilter(100.0, 15.0, -1.0)
    st = filters.initial_state((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="dt_s"):
        filters.step(F, st, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), -0.004)
    assert filters.step(F, st, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0) == st


def _roll_on_linear_plant(f: filters.AttitudeFilter | None, noise: float, seed: int = 4) -> tuple[float, float]:
    """3-ITSMC (px4 defaults) on a roll double integrator, reported angle and gyro with white
    noise: (roll TV over the 4 s after a -0.3 rad step [N m], last-second max |truth error| [rad])."""
    rng = np.random.default_rng(seed)
    gains = flight.FlightGains.default("itsmc3", None, "px4")
    model = flight.VehicleModel()
    st = flight.initial_state(gains)
    th = om = 0.0
    fs = None
    us, errs = [], []
    dt = 0.004
    for k in range(1500):
        t = k * dt
        y, r = th + noise * 4e-4 * rng.normal(), om + noise * 2e-3 * rng.normal()
        if f is not None:
            fs = (filters.initial_state((y, 0.0, 0.0), (r, 0.0, 0.0)) if fs is None
                  else filters.step(f, fs, (y, 0.0, 0.0), (r, 0.0, 0.0), dt))
            y, r = fs.angle_rad[0], filters.rate(fs)[0]
        ref = -0.3 if t >= 2.0 else 0.0
        cmd, st = flight.step(gains, model, st, flight.VehicleState(5.0, 0.0, y, 0.0, 0.0, r, 0.0, 0.0),
                              flight.FlightReference(Reference(5.0), Reference(ref)), dt if k else 0.0)
        om += cmd.u[1] / model.ixx_kg_m2 * dt
        th += om * dt
        if t >= 2.0:
            us.append(cmd.u[1])
            if t >= 5.0:
                errs.append(abs(th - ref))
    return float(np.sum(np.abs(np.diff(us)))), max(errs)


def test_law_behind_the_filter_holds_the_step_and_cuts_the_noise_in_the_torque() -> None:
    tv_clean_raw, e_clean_raw = _roll_on_linear_plant(None, 0.0)
    tv_clean, e_clean = _roll_on_linear_plant(F, 0.0)
    assert e_clean < 1e-3 and e_clean_raw < 1e-3  # the step is reached and held, with or without
    assert tv_clean < 3.0 * tv_clean_raw  # the filter's lag costs the nominal step some activity (0.24 N m)
    tv_raw, _ = _roll_on_linear_plant(None, 1.0)
    tv_filtered, e_filtered = _roll_on_linear_plant(F, 1.0)
    assert e_filtered < 3e-3
    assert tv_filtered < 0.25 * tv_raw
