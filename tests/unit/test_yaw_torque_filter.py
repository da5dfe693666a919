"""PX4's yaw torque low-pass (MC_YAW_TQ_CUTOFF) in the companion's model of its rate loop.

PX4 filters the rate loop's yaw torque output with a first-order low-pass (2 Hz by
default, an 80 ms lag). ``companion.actuation.to_setpoint`` asks the filter's input for
what brings its output, by the end of the control period, where a
``YAW_TORQUE_TAU_S`` lag towards the asked torque would be, and reconstructs the
filter's output. Here the setpoint drives the plant's own rate PID and low-pass
(``sitl_plant``: 1 kHz steps, the filter's coefficient as the plant computes it) over
one period at the measured rate.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.actuation import YAW_TORQUE_TAU_S, ActuationState, to_setpoint
from companion.autopilots import PX4
from sitl_plant import flightcontrol as fc
from sitl_plant.autopilot import Autopilot
from tests.unit.test_rate_loop_inverse import INERTIA, NO_SAT, PLANT_DT_S, SCALE, THRUST


def plant_period(params: dict[str, float], rate_sp: tuple[float, float, float], rate_z: float,
                 integral: tuple[float, float, float], lp: float, steps: int) -> float:
    """The plant's filtered yaw torque [normalised] after ``steps`` 1 ms steps of its rate PID and
    yaw low-pass, the yaw rate held at ``rate_z`` [rad/s]."""
    gains = Autopilot._rate_gains(SimpleNamespace(params=params))  # type: ignore[arg-type]
    cutoff = params["MC_YAW_TQ_CUTOFF"]
    alpha = PLANT_DT_S / (PLANT_DT_S + 1.0 / (2.0 * math.pi * cutoff))  # as Autopilot.params_changed
    rates = (0.0, 0.0, rate_z)
    state = fc.RateState(integral, rates)
    for _ in range(steps):
        torque, state = fc.rate_control(gains, state, rates, rate_sp, PLANT_DT_S, NO_SAT, NO_SAT, False)
        lp += alpha * (torque[2] - lp)
    return lp


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.5, 0.5), st.floats(0.5, 10.0),
       st.integers(2, 20))
def test_the_plants_filtered_yaw_torque_ends_the_period_where_the_model_said(tau_n, lp0, rate_z, cutoff_hz, steps):
    params = dict(PX4.optional_params, MC_YAW_TQ_CUTOFF=cutoff_hz, MC_YAWRATE_I=0.0)
    loop = PX4.rate_loop(params, SCALE)
    dt_s = steps * PLANT_DT_S
    u = (THRUST.max_thrust_n * 0.5, 0.0, 0.0, tau_n * SCALE[2])
    state = ActuationState((0.0, 0.0, 0.0), lp0)
    sp, after = to_setpoint(u, (0.0, 0.0, rate_z), INERTIA, THRUST, loop, state, dt_s, False)
    assume(abs(sp.rates_frd_rad_s[2]) < loop.rate_max_rad_s[2])
    target = lp0 + (1.0 - math.exp(-dt_s / YAW_TORQUE_TAU_S)) * (tau_n - lp0)
    # The plant measures, all period long, the rate the companion predicted for its middle.
    got = plant_period(params, sp.rates_frd_rad_s, rate_z + 0.5 * dt_s * u[3] / INERTIA[2], (0.0, 0.0, 0.0), lp0, steps)
    # The model's filter is the continuous one (the autopilot's loop rate is not known to the
    # companion); the plant's discrete one decays faster by (w dt)^2 / 2 per step, which the
    # inverse's gain 1 / (1 - decay) turns into a relative error of about w dt / 2.
    tol = 1.5 * math.pi * cutoff_hz * PLANT_DT_S * abs(target - lp0) + 1e-12
    assert got == pytest.approx(target, abs=tol)
    assert after.yaw_torque_lp == pytest.approx(got, abs=tol)


def test_without_the_low_pass_the_yaw_setpoint_asks_the_pid_for_the_torque_itself():
    params = dict(PX4.optional_params, MC_YAW_TQ_CUTOFF=0.0)
    loop = PX4.rate_loop(params, SCALE)
    u = (THRUST.max_thrust_n * 0.5, 0.0, 0.0, 0.1 * SCALE[2])
    _, after = to_setpoint(u, (0.0, 0.0, 0.0), INERTIA, THRUST, loop, ActuationState(), 0.004, False)
    assert after.yaw_torque_lp == 0.0


def test_the_low_pass_is_read_from_the_autopilot_and_its_default_is_px4s():
    assert PX4.rate_loop(dict(PX4.optional_params), SCALE).yaw_torque_cutoff_hz == 2.0
    assert PX4.rate_loop(dict(PX4.optional_params, MC_YAW_TQ_CUTOFF=5.0), SCALE).yaw_torque_cutoff_hz == 5.0


def test_landed_the_reconstructed_low_pass_is_reset_with_the_integrator():
    loop = PX4.rate_loop(dict(PX4.optional_params), SCALE)
    u = (THRUST.max_thrust_n * 0.2, 0.0, 0.0, 0.05 * SCALE[2])
    _, after = to_setpoint(u, (0.0, 0.0, 0.0), INERTIA, THRUST, loop, ActuationState((0.0, 0.0, 0.1), 0.2), 0.004, True)
    assert after == ActuationState((0.0, 0.0, 0.0), 0.0)
