"""NED/FRD -> the paper's frame (z up, FLU), and torques back to FRD."""

import math

import pytest

from companion.control import flight
from companion.frames import to_paper_frame, torques_to_frd


def test_ned_frd_measurement_maps_to_z_up_flu():
    m = to_paper_frame((1.0, 2.0, -5.0), (0.1, 0.2, -0.3), (0.1, 0.2, 0.3), (0.4, 0.5, 0.6))
    assert (m.x_m, m.y_m, m.z_m) == (1.0, -2.0, 5.0)  # 5 m above the origin is z = +5
    assert (m.vx_m_s, m.vy_m_s, m.vz_m_s) == (0.1, -0.2, 0.3)  # climbing is vz > 0
    assert (m.roll_rad, m.pitch_rad, m.yaw_rad) == (0.1, -0.2, -0.3)
    assert (m.p_rad_s, m.q_rad_s, m.r_rad_s) == (0.4, -0.5, -0.6)


def test_nose_up_pitch_is_positive_in_frd_and_negative_in_flu():
    # In FRD a positive pitch raises the nose; FLU's y axis points left, so the same
    # rotation is a negative pitch about it.
    assert to_paper_frame((0, 0, 0), (0, 0, 0), (0.0, 0.3, 0.0), (0, 0, 0)).pitch_rad == -0.3


def test_torques_flu_to_frd_is_its_own_inverse():
    assert torques_to_frd(0.1, 0.2, 0.3) == (0.1, -0.2, -0.3)
    assert torques_to_frd(*torques_to_frd(0.1, 0.2, 0.3)) == pytest.approx((0.1, 0.2, 0.3))


def test_a_climb_command_comes_from_a_state_below_the_reference():
    """End to end through the controller: measured 1 m below a 2 m reference (NED z = -1)."""
    m = to_paper_frame((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    gains = flight.FlightGains.default("itsmc3")
    model = flight.VehicleModel()
    state = flight.VehicleState(m.z_m, m.vz_m_s, m.roll_rad, m.pitch_rad, m.yaw_rad, m.p_rad_s, m.q_rad_s, m.r_rad_s)
    cmd, _ = flight.step(gains, model, flight.initial_state(gains), state,
                         flight.FlightReference(flight.Reference(2.0), flight.Reference(0.0)), 0.0)
    assert cmd.u[0] > model.mass_kg * model.gravity_m_s2
    assert all(math.isfinite(u) for u in cmd.u)
