"""The emulated autopilot's allocation and inner controllers."""

import math

import pytest

from sitl_plant import allocation as al
from sitl_plant import dynamics as dyn
from sitl_plant import flightcontrol as fc
from sitl_plant import frames
from sitl_plant.airframe import QuadParams

P = QuadParams()


def physical_wrench_frd(motors):
    """FRD thrust [N] and torques [N m] the motors give, through the plant's own mixer."""
    u = dyn.mixer(al.rotor_speed_commands(motors, P), P)
    return (u[0],) + frames.flip_vector((u[1], u[2], u[3]))


def test_allocation_inverts_the_plant_mixer_in_normalised_units():
    a = al.allocate(0.4, 0.1, -0.05, 0.02)
    assert not any(a.saturation_positive + a.saturation_negative) and not a.thrust_limited
    thrust, roll, pitch, yaw = physical_wrench_frd(a.motors)
    scale = al.torque_scale_n_m(P)
    assert thrust == pytest.approx(0.4 * P.max_thrust_n, rel=1e-9)
    assert (roll / scale[0], pitch / scale[1], yaw / scale[2]) == pytest.approx((0.1, -0.05, 0.02), rel=1e-9)


def test_allocation_keeps_roll_and_pitch_before_thrust_and_yaw():
    a = al.allocate(0.95, 0.3, 0.0, 0.0)  # not enough headroom above: thrust gives way
    assert a.thrust_limited
    thrust, roll, _, _ = physical_wrench_frd(a.motors)
    assert roll / al.torque_scale_n_m(P)[0] == pytest.approx(0.3, rel=1e-9)
    assert thrust < 0.95 * P.max_thrust_n
    a = al.allocate(0.5, 0.0, 0.0, 3.0)  # more yaw than there is room for
    assert a.saturation_positive[2] and all(0.0 <= m <= 1.0 for m in a.motors)
    a = al.allocate(0.5, 1.6, 0.0, 0.0)  # a spread wider than the range: torques scale down
    assert a.saturation_positive[0] and min(a.motors) == 0.0 and max(a.motors) == 1.0


def test_rate_controller_is_pid_with_frozen_integral_in_saturation():
    g = fc.RateGains(p=(0.15,) * 3, i=(0.2,) * 3, d=(0.0,) * 3, ff=(0.0,) * 3, k=(1.0,) * 3, int_lim=(0.3,) * 3)
    none = (False, False, False)
    torque, st = fc.rate_control(g, fc.RateState(), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.001, none, none, False)
    assert torque[0] == pytest.approx(0.15)
    assert st.integral[0] == pytest.approx(0.2 * 1.0 * 0.001 * (1 - (1.0 / math.radians(400.0)) ** 2))
    _, frozen = fc.rate_control(g, st, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.001, (True, False, False), none, False)
    assert frozen.integral[0] == st.integral[0]
    _, landed = fc.rate_control(g, st, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.001, none, none, True)
    assert landed.integral == (0.0, 0.0, 0.0)


def test_attitude_controller_turns_towards_the_setpoint():
    level = (1.0, 0.0, 0.0, 0.0)
    target = dyn.quaternion_from_euler(0.2, 0.0, 0.0)
    rates = fc.attitude_control(level, target, (6.5, 6.5, 2.8), (0.0, 0.0, 0.0), (10.0, 10.0, 10.0))
    assert rates[0] == pytest.approx(6.5 * 2 * math.sin(0.1)) and rates[1:] == pytest.approx((0.0, 0.0))


def test_thrust_direction_and_yaw_give_the_attitude():
    q = fc.quaternion_from_thrust_and_yaw((0.0, 0.0, -1.0), 0.5)
    assert dyn.euler_from_quaternion(*q) == pytest.approx((0.0, 0.0, 0.5), abs=1e-12)
    tilt = 0.3  # thrust leaning east (+y in NED) means rolling right
    q = fc.quaternion_from_thrust_and_yaw((0.0, math.sin(tilt), -math.cos(tilt)), 0.0)
    assert dyn.euler_from_quaternion(*q) == pytest.approx((tilt, 0.0, 0.0), abs=1e-12)
