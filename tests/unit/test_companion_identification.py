"""Online identification converges to the true values on synthetic data with noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.identification import (
    IdentificationConfig,
    IdentificationError,
    Rls1,
    Rls2,
    adopt,
    estimates,
    initial_state,
    rls1_update,
    rls2_update,
    update,
)

G = 9.81
DT = 0.004
CFG = IdentificationConfig(effectiveness=True)


def fly(true_theta: float, true_k: tuple[float, float, float], hover: float, seconds: float,
        rng: np.random.Generator, vz_noise: float = 0.01, gyro_noise: float = 0.002,
        disturbance: tuple[float, float, float] = (0.3, -0.2, 0.05)):
    """A vehicle hovering under a noisy controller; yields (t, estimates) every tick."""
    s = initial_state(hover, G)
    vz, rates = 0.0, np.zeros(3)
    thrust = G / true_theta  # what holds it
    a_cmd = np.zeros(3)
    out = []
    for k in range(int(seconds / DT)):
        # what the "controller" commands for this interval: hover thrust with a little motion, attitude
        # accelerations as a roll-step controller would (a few rad/s^2)
        thrust_cmd = thrust * (1.0 + 0.05 * math.sin(2 * math.pi * 0.8 * k * DT))
        a_cmd = 0.9 * a_cmd + rng.normal(0.0, 1.0, 3)
        meas_vz = vz + rng.normal(0.0, vz_noise)
        meas_rates = rates + rng.normal(0.0, gyro_noise, 3)
        s = update(CFG, s, meas_vz, tuple(meas_rates), 1.0, thrust_cmd, tuple(a_cmd), DT, airborne=True, gravity_m_s2=G)
        vz += (true_theta * thrust_cmd - G) * DT
        rates = rates + (np.array(true_k) * a_cmd + np.array(disturbance)) * DT
        out.append(((k + 1) * DT, estimates(CFG, s), s))
    return out


def first_within(series, pick, true: float, tol: float) -> float:
    """The time from which ``pick(estimates)`` stays within ``tol`` of ``true``."""
    t_ok = math.inf
    for t, est, _ in series:
        v = pick(est)
        if v is not None and abs(v / true - 1.0) <= tol:
            t_ok = min(t_ok, t)
        else:
            t_ok = math.inf
    return t_ok


def test_thrust_per_unit_command_converges_within_3_percent_in_1_s():
    rng = np.random.default_rng(7)
    hover_told = 0.39  # the autopilot's belief
    true_theta = G / 0.30  # the vehicle actually hovers at 0.30
    series = fly(true_theta, (1.0, 1.0, 1.0), hover_told, 6.0, rng)
    assert first_within(series, lambda e: e.thrust_accel_m_s2, true_theta, 0.03) <= 1.0


def test_effectiveness_converges_within_5_percent_in_2_s_with_an_unknown_constant_disturbance():
    rng = np.random.default_rng(8)
    true_k = (0.5, 0.55, 1.3)  # a 3 kg vehicle flown with a 0.65 kg model (roll, pitch), yaw off too
    series = fly(G / 0.37, true_k, 0.37, 4.0, rng)
    for i in range(3):
        assert first_within(series, lambda e, i=i: e.effectiveness[i], true_k[i], 0.05) <= 2.0, f"axis {i}"


def test_nothing_is_reported_before_convergence_and_on_the_ground_nothing_is_learned():
    s = initial_state(0.37, G)
    for _ in range(500):
        s = update(CFG, s, 0.0, (0.0, 0.0, 0.0), 1.0, 0.37, (1.0, 1.0, 1.0), DT, airborne=False, gravity_m_s2=G)
    est = estimates(CFG, s)
    assert est.thrust_accel_m_s2 is None and est.effectiveness == (None, None, None)
    assert s.thrust.n == 0 and all(e.n == 0 for e in s.effectiveness)


def test_effectiveness_is_opt_in():
    cfg = IdentificationConfig()
    rng = np.random.default_rng(3)
    s = initial_state(0.37, G)
    for _k in range(1000):
        s = update(cfg, s, 0.0, tuple(rng.normal(0, 0.01, 3)), 1.0, 0.37, (1.0, -1.0, 0.5), DT, airborne=True,
                   gravity_m_s2=G)
    assert estimates(cfg, s).effectiveness == (None, None, None)


def test_switched_off_it_learns_nothing():
    cfg = IdentificationConfig(enabled=False)
    s = initial_state(0.37, G)
    for k in range(500):
        s = update(cfg, s, 0.01 * k, (0.0, 0.0, 0.0), 1.0, 0.37, (1.0, 1.0, 1.0), DT, airborne=True, gravity_m_s2=G)
    assert estimates(cfg, s) == (None, (None, None, None))


def test_estimates_are_held_to_their_bounds():
    rng = np.random.default_rng(9)
    series = fly(G / 0.37, (10.0, 1.0, 1.0), 0.37, 3.0, rng)
    k_roll = [s.effectiveness[0].a for _, _, s in series]
    assert max(k_roll) == pytest.approx(CFG.bound_high)
    # a clamped estimate does not explain the data: it is never reported as converged
    assert all(e.effectiveness[0] is None for _, e, _ in series)


def test_adoption_has_a_deadband_and_a_step_limit():
    assert adopt(CFG, 1.0, None) == 1.0
    assert adopt(CFG, 1.0, 1.08) == 1.0
    assert adopt(CFG, 1.0, 1.2) == pytest.approx(1.2)
    assert adopt(CFG, 1.0, 0.5) == pytest.approx(1.0 / 1.25)
    assert adopt(CFG, 1.0, 3.0) == pytest.approx(1.25)


def test_rls_recovers_exact_parameters_without_noise():
    s1 = Rls1(1.0, 1e4)
    s2 = Rls2(0.0, 0.0, (1e4, 0.0, 1e4))
    for x in np.linspace(-2, 2, 50):
        s1 = rls1_update(s1, x, 3.0 * x, 1.0)
        s2 = rls2_update(s2, x, -1.5 * x + 0.7, 1.0)
    assert s1.theta == pytest.approx(3.0, rel=1e-6)
    assert (s2.a, s2.b) == pytest.approx((-1.5, 0.7), rel=1e-4)


def test_bad_settings_are_named():
    with pytest.raises(IdentificationError, match="thrust_forgetting"):
        IdentificationConfig(thrust_forgetting=1.5)
    with pytest.raises(IdentificationError, match="hover thrust"):
        initial_state(1.2)
