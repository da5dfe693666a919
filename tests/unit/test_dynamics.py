"""Behaviour of the plant model: equilibria, free fall, mixer, signs, drag, ground, rotors."""

import math

import numpy as np
import pytest

from sitl_plant import dynamics as dyn
from sitl_plant.airframe import ParameterError, QuadParams
from sitl_plant.disturbance import Wind, paper_wind
from sitl_plant.vehicle import Vehicle

P = QuadParams()


def hover_vehicle(z=5.0, params=P, **kw):
    w = params.hover_omega_rad_s
    return Vehicle(params, state=dyn.initial_state((0.0, 0.0, z), omega_rad_s=w), **kw), (w, w, w, w)


def test_hover_equilibrium_holds():
    v, cmd = hover_vehicle()
    v.run(cmd, 5.0)
    assert v.position_m == pytest.approx((0.0, 0.0, 5.0), abs=1e-9)
    assert v.velocity_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert v.euler_rad == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_free_fall_matches_gravity():
    p = P.replace(drag_x_n_s_m=0.0, drag_y_n_s_m=0.0, drag_z_n_s_m=0.0)
    v = Vehicle(p, state=dyn.initial_state((0.0, 0.0, 100.0)))
    v.run((0.0,) * 4, 3.0)
    assert v.position_m[2] == pytest.approx(100.0 - 0.5 * p.gravity_m_s2 * 9.0, abs=1e-9)
    assert v.velocity_m_s[2] == pytest.approx(-3.0 * p.gravity_m_s2, abs=1e-9)


def test_mixer_and_inverse_round_trip():
    rng = np.random.default_rng(7)
    for _ in range(200):
        omega = rng.uniform(50.0, 390.0, size=4)
        u = dyn.mixer(omega, P)
        back = tuple(math.sqrt(w) for w in dyn.inverse_mixer_squared(u, P))
        assert back == pytest.approx(tuple(omega), rel=1e-10)
        assert dyn.mixer(back, P) == pytest.approx(u, rel=1e-9, abs=1e-12)


def test_positive_roll_torque_rolls_right():
    """Positive U2 rolls right wing down; the tilted thrust then pushes the vehicle right (-y)."""
    v, _ = hover_vehicle()
    u = (P.mass_kg * P.gravity_m_s2, 0.01, 0.0, 0.0)
    for _ in range(200):
        v.step_wrench(u)
    roll, pitch, yaw = v.euler_rad
    assert roll == pytest.approx(0.5 * 0.01 / P.ixx_kg_m2 * 0.2**2, rel=1e-9)
    # Only the tiny gyroscopic coupling (unequal rotor speeds) reaches pitch and yaw.
    assert abs(pitch) < 1e-5 and abs(yaw) < 1e-6
    assert v.velocity_m_s[1] < -1e-3


def test_positive_pitch_torque_tilts_thrust_forward():
    v, _ = hover_vehicle()
    for _ in range(200):
        v.step_wrench((P.mass_kg * P.gravity_m_s2, 0.0, 0.01, 0.0))
    assert v.euler_rad[1] == pytest.approx(0.5 * 0.01 / P.iyy_kg_m2 * 0.2**2, rel=1e-9)
    assert v.velocity_m_s[0] > 1e-3


def test_drag_slows_the_vehicle():
    w = P.hover_omega_rad_s
    x0 = dyn.initial_state((0.0, 0.0, 5.0), omega_rad_s=w)
    x0[dyn.VX] = 5.0
    v = Vehicle(P, state=x0)
    v.run((w,) * 4, 2.0)
    assert v.velocity_m_s[0] == pytest.approx(5.0 * math.exp(-P.drag_x_n_s_m / P.mass_kg * 2.0), rel=1e-9)


def test_ground_holds_a_landed_vehicle_until_thrust_exceeds_weight():
    v = Vehicle(P)
    assert v.on_ground
    weak = P.hover_omega_rad_s * 0.95
    v.run((weak,) * 4, 2.0)
    assert v.position_m == (0.0, 0.0, 0.0) and v.on_ground
    strong = P.hover_omega_rad_s * 1.1
    v.run((strong,) * 4, 1.0)
    assert v.position_m[2] > 0.1 and not v.on_ground


def test_falling_vehicle_never_goes_through_the_ground():
    v = Vehicle(P, state=dyn.initial_state((0.0, 0.0, 2.0)))
    for _ in range(3000):
        v.step((0.0,) * 4)
        assert v.position_m[2] >= 0.0
    assert v.on_ground and v.velocity_m_s == (0.0, 0.0, 0.0)


def test_gyroscopic_term_couples_pitch_rate_into_roll():
    x = dyn.initial_state((0.0, 0.0, 5.0))
    x[dyn.W1], x[dyn.W2], x[dyn.W3], x[dyn.W4] = 300.0, 200.0, 300.0, 200.0  # omega_r = 200
    x[dyn.Q] = 1.0
    d = dyn.derivative(x, (300.0, 200.0, 300.0, 200.0), P)
    # No roll torque from the rotors (w4 = w2) and p = r = 0: only the gyroscopic term,
    # +J_r omega_r q / I_xx with the spin directions of the yaw mixer (10).
    assert d[dyn.P] == pytest.approx(P.jr_kg_m2 * 200.0 * 1.0 / P.ixx_kg_m2)
    assert d[dyn.Q] == 0.0


def test_motor_lag_is_first_order():
    v = Vehicle(P, state=dyn.initial_state((0.0, 0.0, 50.0)))
    v.run((300.0,) * 4, P.motor_tau_s)
    assert v.rotor_speeds_rad_s[0] == pytest.approx(300.0 * (1.0 - math.exp(-1.0)), rel=1e-6)


def test_rotor_energy_at_hover():
    v, cmd = hover_vehicle()
    v.run(cmd, 2.0)
    assert v.rotor_energy_j == pytest.approx(4.0 * P.km_n_m_s2 * P.hover_omega_rad_s**3 * 2.0, rel=1e-9)


def test_paper_wind_is_an_acceleration_on_altitude_and_roll():
    sine = paper_wind().axes["z"]
    p = P.replace(drag_z_n_s_m=0.0)
    v, cmd = hover_vehicle(params=p, wind=Wind({"z": sine}))
    v.run(cmd, 1.0)
    # z_ddot = 0.5 sin(pi t)  =>  z(1) - z(0) = 0.5 / pi
    assert v.position_m[2] - 5.0 == pytest.approx(0.5 / math.pi, rel=1e-9)
    v, cmd = hover_vehicle(params=p, wind=Wind({"roll": sine}))
    v.run(cmd, 1.0)
    # p_dot = 0.5 sin(pi t)  =>  p(1) = 1 / pi
    assert v.rates_rad_s[0] == pytest.approx(1.0 / math.pi, rel=1e-9)


def test_wind_clock_starts_at_wind_start():
    v, cmd = hover_vehicle(wind=paper_wind(), wind_start_s=None)
    v.run(cmd, 1.0)
    assert v.position_m[2] == pytest.approx(5.0, abs=1e-12)


def test_euler_quaternion_round_trip():
    for angles in [(0.3, -0.2, 1.0), (-1.2, 0.7, -2.5), (0.0, 0.0, 3.1)]:
        assert dyn.euler_from_quaternion(*dyn.quaternion_from_euler(*angles)) == pytest.approx(angles, abs=1e-12)


def test_uncertainty_scales_named_parameters():
    q = P.with_uncertainty({"mass_kg": 0.1, "ixx_kg_m2": -0.2})
    assert q.mass_kg == pytest.approx(0.715) and q.ixx_kg_m2 == pytest.approx(6e-3)
    with pytest.raises(ParameterError, match="unknown parameter 'mas'"):
        P.with_uncertainty({"mas": 0.1})
    with pytest.raises(ParameterError, match="fraction in"):
        P.with_uncertainty({"mass_kg": 1.5})


def test_bad_parameters_are_rejected_by_name():
    with pytest.raises(ParameterError, match="mass_kg must be > 0"):
        QuadParams(mass_kg=-1.0)
    with pytest.raises(ParameterError, match="ixx_kg_m2 must be a finite number"):
        QuadParams(ixx_kg_m2=float("nan"))
    with pytest.raises(ParameterError, match="not enough to lift"):
        QuadParams(omega_max_rad_s=100.0)


def test_calm_wind_default():
    assert Wind().is_calm and Wind().accel(1.0) == (0.0,) * 6


def test_rotor_lag_shorter_than_the_step_is_refused_by_name():
    # RK4 on the rotor lag diverges for dt / tau above ~2.79: refuse before flying, never blow up.
    with pytest.raises(ParameterError, match="motor_tau_s .* at least the physics step"):
        Vehicle(QuadParams(motor_tau_s=2e-4), dt_s=1e-3)
    v = Vehicle(QuadParams(), dt_s=1e-3)
    with pytest.raises(ParameterError, match="motor_tau_s"):
        v.params = QuadParams(motor_tau_s=3e-4)


def test_shortest_allowed_rotor_lag_stays_bounded():
    p = QuadParams(motor_tau_s=1e-3)
    v = Vehicle(p, dt_s=1e-3, state=dyn.initial_state((0.0, 0.0, 10.0), omega_rad_s=p.hover_omega_rad_s))
    for _ in range(2000):
        v.step((p.omega_max_rad_s, p.omega_min_rad_s, p.omega_max_rad_s, p.omega_min_rad_s))
    assert all(math.isfinite(a) for a in v.x)
    assert max(v.x[dyn.W1:dyn.W4 + 1]) <= p.omega_max_rad_s * (1.0 + 1e-9)
