"""The companion's inverse of PX4's rate loop against the plant's forward one, same parameters.

``companion.actuation.to_setpoint`` chooses the body-rate setpoint that should make
PX4's rate PID output the torque the controller asks for. Here that setpoint is fed
to the plant's own rate PID (``sitl_plant.flightcontrol.rate_control``, the reference
of its compiled kernel), built from the same PX4 parameters, in the state the inverse
assumes: the rate it predicted half a period ahead, the angular acceleration the
torque produces, and the integrator it reconstructed. The plant must then output the
torque asked for, and through its allocation and rotors the physical torque.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from companion.actuation import (
    ActuationState,
    RateLoopModel,
    Setpoint,
    ThrustModel,
    rate_loop_torque,
    to_setpoint,
)
from companion.autopilots import PX4
from companion.mission_file import DEFAULT_TORQUE_SCALE_N_M
from mavwire import px4
from sitl_plant import allocation, dynamics
from sitl_plant import flightcontrol as fc
from sitl_plant.airframe import QuadParams
from sitl_plant.autopilot import Autopilot

VEHICLE = QuadParams()
INERTIA = (VEHICLE.ixx_kg_m2, VEHICLE.iyy_kg_m2, VEHICLE.izz_kg_m2)
SCALE = allocation.torque_scale_n_m(VEHICLE)
THRUST = ThrustModel.from_hover(VEHICLE.mass_kg, VEHICLE.gravity_m_s2, 0.32)
PLANT_DT_S = 1e-3
"""The plant's rate loop period (1 kHz physics)."""
NO_SAT = (False, False, False)
Vec3 = tuple[float, float, float]
SETTINGS = settings(max_examples=300, deadline=None)

axis3 = st.tuples


def gains_in_px4_ranges() -> st.SearchStrategy[dict[str, float]]:
    """PX4 rate-loop parameters drawn within the plant's accepted ranges (P, K > 0), the yaw
    torque low-pass off: these tests are of the PID (tests/unit/test_yaw_torque_filter.py has
    the low-pass)."""
    per_axis = {
        "P": st.floats(0.05, 0.5), "I": st.floats(0.0, 0.5), "D": st.floats(0.0, 0.01),
        "FF": st.floats(0.0, 0.3), "K": st.floats(0.5, 2.0), "MAX": st.floats(100.0, 1000.0),
    }
    names = {f"MC_{axis}_{suffix}": strat for axis in px4.RATE_AXES for suffix, strat in per_axis.items()}
    names.update({name: st.floats(0.05, 0.5) for name in px4.RATE_INT_LIM_PARAMS})
    names["MC_YAW_TQ_CUTOFF"] = st.just(0.0)
    return st.fixed_dictionaries(names)


def both_sides(params: dict[str, float]) -> tuple[RateLoopModel, fc.RateGains]:
    """The companion's model of PX4's rate loop and the plant's gains, each built from ``params``
    the way each side builds them (the plant from its parameter table)."""
    companion = PX4.rate_loop(params, SCALE)
    plant = Autopilot._rate_gains(SimpleNamespace(params=params))  # type: ignore[arg-type]
    return companion, plant


def v3(x: tuple[float, ...] | list[float]) -> Vec3:
    return (x[0], x[1], x[2])


def plant_torque(gains: fc.RateGains, rate: Vec3, accel: Vec3, integral: Vec3, rate_sp: Vec3) -> Vec3:
    """The plant's rate PID output [normalised] measuring ``rate`` and, over one plant step,
    the angular acceleration ``accel``, with its integrator at ``integral``."""
    prev = v3([r - a * PLANT_DT_S for r, a in zip(rate, accel)])
    torque, _ = fc.rate_control(gains, fc.RateState(integral, prev), rate, rate_sp, PLANT_DT_S, NO_SAT, NO_SAT, False)
    return torque


def integral_at(share: Vec3, model: RateLoopModel) -> Vec3:
    """An integrator state: ``share`` (-1..1) of each axis' limit."""
    return v3([s * lim for s, lim in zip(share, model.int_lim)])


def asked(tau_n: Vec3) -> tuple[float, float, float, float]:
    """U1 (half the full thrust) and the FRD torques [N m] of normalised torques ``tau_n``."""
    return (THRUST.max_thrust_n * 0.5, tau_n[0] * SCALE[0], tau_n[1] * SCALE[1], tau_n[2] * SCALE[2])


def inverse_case(params: dict[str, float], tau_n: Vec3, rates: Vec3, integral_share: Vec3,
                 dt_s: float) -> tuple[RateLoopModel, tuple[float, float, float, float], Setpoint, Vec3]:
    """The companion's setpoint for the normalised torques ``tau_n`` and the plant's answer to it."""
    companion, plant = both_sides(params)
    integral = integral_at(integral_share, companion)
    u = asked(tau_n)
    sp, _ = to_setpoint(u, rates, INERTIA, THRUST, companion, ActuationState(integral), dt_s, False)
    accel = v3([u[i + 1] / INERTIA[i] for i in range(3)])
    predicted = v3([rates[i] + 0.5 * dt_s * accel[i] for i in range(3)])
    out = plant_torque(plant, predicted, accel, integral, sp.rates_frd_rad_s)
    return companion, u, sp, out


torques = axis3(st.floats(-0.25, 0.25), st.floats(-0.25, 0.25), st.floats(-0.25, 0.25))
rates_rad_s = axis3(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0))
shares = axis3(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
periods_s = st.floats(0.002, 0.02)


def test_both_sides_start_from_the_one_source_of_px4s_defaults():
    assert RateLoopModel(torque_scale_n_m=SCALE) == PX4.rate_loop(PX4.optional_params, SCALE)
    assert Autopilot._rate_gains(SimpleNamespace(params=px4.DEFAULTS)) == fc.RateGains(  # type: ignore[arg-type]
        px4.RATE_P, px4.RATE_I, px4.RATE_D, px4.RATE_FF, px4.RATE_K, px4.RATE_INT_LIM)
    # The companion's default torque scale is the plant's default vehicle's (to its 4 digits).
    assert DEFAULT_TORQUE_SCALE_N_M == pytest.approx(SCALE, rel=2e-4)


@SETTINGS
@given(gains_in_px4_ranges(), torques, rates_rad_s, shares, periods_s)
def test_the_plants_rate_pid_outputs_the_torque_the_inverse_asked_for(params, tau_n, rates, integral_share, dt_s):
    companion, u, sp, out = inverse_case(params, tau_n, rates, integral_share, dt_s)
    assume(all(abs(w) < lim for w, lim in zip(sp.rates_frd_rad_s, companion.rate_max_rad_s)))
    for i in range(3):
        assert out[i] * SCALE[i] == pytest.approx(u[i + 1], abs=1e-9), f"axis {i}"


@SETTINGS
@given(gains_in_px4_ranges(), axis3(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
       rates_rad_s, shares, periods_s)
def test_a_setpoint_at_the_rate_limit_never_delivers_more_than_asked(params, tau_n, rates, integral_share, dt_s):
    companion, u, sp, out = inverse_case(params, tau_n, rates, integral_share, dt_s)
    for i in range(3):
        w, lim, asked = sp.rates_frd_rad_s[i], companion.rate_max_rad_s[i], u[i + 1]
        assert abs(w) <= lim
        if w == lim:
            event("limited")
            assert out[i] * SCALE[i] <= asked + 1e-9
        elif w == -lim:
            event("limited")
            assert out[i] * SCALE[i] >= asked - 1e-9


@SETTINGS
@given(gains_in_px4_ranges(), torques, rates_rad_s, shares, st.integers(2, 20))
def test_the_reconstructed_integrator_is_the_plants_after_one_period_at_the_measured_rate(
        params, tau_n, rates, integral_share, steps):
    companion, plant = both_sides(params)
    dt_s = steps * PLANT_DT_S
    integral = integral_at(integral_share, companion)
    u = asked(tau_n)
    sp, after = to_setpoint(u, rates, INERTIA, THRUST, companion, ActuationState(integral), dt_s, False)
    state = fc.RateState(integral, rates)
    for _ in range(steps):
        _, state = fc.rate_control(plant, state, rates, sp.rates_frd_rad_s, PLANT_DT_S, NO_SAT, NO_SAT, False)
    assert after.integral == pytest.approx(state.integral, abs=1e-12)
    _, landed = to_setpoint(u, rates, INERTIA, THRUST, companion, ActuationState(integral), dt_s, True)
    _, plant_landed = fc.rate_control(plant, fc.RateState(integral, rates), rates, sp.rates_frd_rad_s,
                                      PLANT_DT_S, NO_SAT, NO_SAT, True)
    assert landed.integral == plant_landed.integral == (0.0, 0.0, 0.0)


@SETTINGS
@given(gains_in_px4_ranges(), axis3(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)),
       rates_rad_s, axis3(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0), st.floats(-50.0, 50.0)), shares)
def test_the_companions_forward_model_is_the_plants_rate_pid(params, rate_sp, rates, accel, integral_share):
    companion, plant = both_sides(params)
    integral = integral_at(integral_share, companion)
    model = rate_loop_torque(companion, rate_sp, rates, accel, ActuationState(integral))
    out = plant_torque(plant, rates, accel, integral, rate_sp)
    for i in range(3):
        assert model[i] == pytest.approx(out[i] * SCALE[i], abs=1e-9)


@SETTINGS
@given(torques, rates_rad_s, shares, periods_s)
def test_through_the_plants_allocation_and_rotors_the_vehicle_feels_the_torque_asked_for(
        tau_n, rates, integral_share, dt_s):
    """Default parameters (the yaw low-pass off), hover-range thrust, rotors at their commanded
    speeds (after their lag)."""
    params = dict(PX4.optional_params, MC_YAW_TQ_CUTOFF=0.0)
    companion, u, sp, out = inverse_case(params, tau_n, rates, integral_share, dt_s)
    assume(all(abs(w) < lim for w, lim in zip(sp.rates_frd_rad_s, companion.rate_max_rad_s)))
    alloc = allocation.allocate(0.5, out[0], out[1], out[2])
    assert not any(alloc.saturation_positive + alloc.saturation_negative)
    _, roll_flu, pitch_flu, yaw_flu = dynamics.mixer(allocation.rotor_speed_commands(alloc.motors, VEHICLE), VEHICLE)
    felt_frd = (roll_flu, -pitch_flu, -yaw_flu)
    assert felt_frd == pytest.approx(u[1:], abs=1e-9)
    assert not math.isnan(sum(felt_frd))
