"""The actuation models: each autopilot's forward model fed with the companion's inverse
delivers the torque and thrust asked for; today's PX4-only mapping does not through ArduPilot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.actuation import ActuationState, ThrustModel, rate_loop_torque, to_setpoint
from companion.actuation_ardupilot import (
    ArduPilotAttitudeModel,
    ArduPilotState,
    angle_boost,
    quat_from_euler,
    quat_to_rotvec,
    sqrt_controller,
    step,
)
from companion.actuation_ardupilot import to_setpoint as ap_to_setpoint
from companion.autopilots import ARDUPILOT, PX4

INERTIA = (7.5e-3, 7.5e-3, 1.3e-2)
THRUST = ThrustModel.from_hover(0.65, 9.81, 0.37)
DT = 0.004
SCALE = (1.152, 1.152, 0.120)
AP_PARAMS = Path("/work/shared/reference-autopilots/arducopter-sitl/params.json")


def smooth_commands(n: int, rng: np.random.Generator) -> np.ndarray:
    """n ticks of (U1, roll, pitch, yaw torque) varying smoothly around hover."""
    t = np.arange(n) * DT
    phase = rng.uniform(0, 2 * np.pi, 4)
    u = np.empty((n, 4))
    u[:, 0] = 0.65 * 9.81 * (1.0 + 0.2 * np.sin(2 * np.pi * 0.7 * t + phase[0]))
    u[:, 1] = 0.02 * np.sin(2 * np.pi * 1.1 * t + phase[1])
    u[:, 2] = 0.015 * np.sin(2 * np.pi * 0.9 * t + phase[2])
    u[:, 3] = 0.002 * np.sin(2 * np.pi * 0.5 * t + phase[3])
    return u


def test_px4_inverse_then_forward_gives_the_torque_asked_for():
    # The PID alone: the yaw torque low-pass after it is tests/unit/test_yaw_torque_filter.py's.
    loop = PX4.rate_loop(dict(PX4.optional_params, MC_YAW_TQ_CUTOFF=0.0), SCALE)
    rng = np.random.default_rng(1)
    state = ActuationState()
    for u in smooth_commands(500, rng):
        rates = tuple(rng.normal(0.0, 0.3, 3))
        sp, new = to_setpoint(tuple(u), rates, INERTIA, THRUST, loop, state, DT, landed=False)
        accel = tuple(u[i + 1] / INERTIA[i] for i in range(3))
        w_pred = tuple(rates[i] + 0.5 * DT * accel[i] for i in range(3))
        torque = rate_loop_torque(loop, sp.rates_frd_rad_s, w_pred, accel, state)
        assert torque == pytest.approx(tuple(u[1:]), abs=1e-12)
        assert sp.thrust_norm * THRUST.max_thrust_n == pytest.approx(u[0])
        state = new


def ardupilot_model() -> ArduPilotAttitudeModel:
    return ARDUPILOT.actuation(dict(ARDUPILOT.optional_params), SCALE)  # type: ignore[return-value]


def fly_ardupilot(u_seq: np.ndarray, rng: np.random.Generator, mapping: str):
    """Feed ``u_seq`` through a mapping and ArduPilot's forward model on a vehicle that
    moves (random attitude and rates): (torque asked, torque delivered, thrust asked, thrust delivered)."""
    model = ardupilot_model()
    comp = ArduPilotState()
    ap = ArduPilotState()
    px4_state = ActuationState()
    px4_loop = ARDUPILOT.rate_loop(dict(ARDUPILOT.optional_params), SCALE)
    asked, got, t_asked, t_got, limited = [], [], [], [], []
    euler = np.array([0.1, -0.05, 0.3])
    rates = np.zeros(3)
    for u in u_seq:
        accel = np.array(u[1:]) / np.array(INERTIA)
        w_pred = tuple(rates + 0.5 * DT * accel)
        if mapping == "ardupilot":
            sp, comp = ap_to_setpoint(tuple(u), tuple(rates), tuple(euler), INERTIA, THRUST, model, comp, DT, False)
        else:
            sp, px4_state = to_setpoint(tuple(u), tuple(rates), INERTIA, THRUST, px4_loop, px4_state, DT, False)
        out, ap = step(model, ap, sp.rates_frd_rad_s, sp.thrust_norm, tuple(euler), w_pred, DT)
        limited.append(ap.shaped_rate != sp.rates_frd_rad_s)
        rates = rates + accel * DT + rng.normal(0.0, 1e-3, 3)  # the vehicle answers, with gyro noise
        euler = euler + rates * DT
        asked.append(u[1:])
        got.append(np.array(out.torque_norm) * SCALE)
        t_asked.append(u[0] / THRUST.max_thrust_n)
        t_got.append(out.thrust_norm)
    return np.array(asked), np.array(got), np.array(t_asked), np.array(t_got), np.array(limited)


def test_ardupilot_inverse_then_forward_gives_the_torque_and_thrust_asked_for():
    rng = np.random.default_rng(2)
    asked, got, t_asked, t_got, limited = fly_ardupilot(smooth_commands(1000, rng), rng, "ardupilot")
    # From rest the first tick asks for more than the acceleration limit (ATC_ACC_*_MAX) lets through:
    # there the torque falls short; everywhere else roll and pitch are exact.
    assert limited[0] and limited.sum() < 5
    assert np.max(np.abs(got - asked)[~limited, :2]) < 1e-9
    # Yaw is inverted for its settled torque (FLTE 2.5 Hz): it lags; after 1 s within 30 % of the amplitude
    # (about 23 % at 0.5 Hz, the filter's lag).
    assert np.max(np.abs(got - asked)[250:, 2]) < 0.3 * np.max(np.abs(asked[:, 2]))
    assert np.max(np.abs(t_got - t_asked)) < 1e-12


def test_cause_4_px4_rates_through_ardupilots_shaping_give_the_wrong_torque():
    rng = np.random.default_rng(2)
    asked, got, _, _, _ = fly_ardupilot(smooth_commands(1000, rng), rng, "px4")
    err = np.sqrt(np.mean((got - asked) ** 2, axis=0)) / np.sqrt(np.mean(asked ** 2, axis=0))
    assert np.all(err[:2] > 0.3), f"relative RMS torque error of the PX4 mapping: {err}"


def test_cause_3_px4_thrust_is_boosted_once_more_by_ardupilot_and_the_inverse_undoes_it():
    model = ardupilot_model()
    roll, pitch = 0.3, -0.2
    u = (0.65 * 9.81 / (math.cos(roll) * math.cos(pitch)), 0.0, 0.0, 0.0)  # tilt-compensated by the controller
    loop = ARDUPILOT.rate_loop(dict(ARDUPILOT.optional_params), SCALE)
    today, _ = to_setpoint(u, (0.0, 0.0, 0.0), INERTIA, THRUST, loop, ActuationState(), DT, False)
    out, _ = step(model, ArduPilotState(), today.rates_frd_rad_s, today.thrust_norm, (roll, pitch, 0.0),
                  (0.0, 0.0, 0.0), DT)
    wanted = u[0] / THRUST.max_thrust_n
    assert out.thrust_norm / wanted == pytest.approx(1.0 / (math.cos(roll) * math.cos(pitch)))
    sp, _ = ap_to_setpoint(u, (0.0, 0.0, 0.0), (roll, pitch, 0.0), INERTIA, THRUST, model, ArduPilotState(), DT, False)
    out, _ = step(model, ArduPilotState(), sp.rates_frd_rad_s, sp.thrust_norm, (roll, pitch, 0.0), (0.0, 0.0, 0.0), DT)
    assert out.thrust_norm == pytest.approx(wanted)


def test_angle_boost_follows_arducopter():
    assert angle_boost(0.0, 0.0) == 1.0
    assert angle_boost(math.radians(60.0), 0.0) == pytest.approx(2.0)
    assert angle_boost(math.radians(89.0), 0.0) == pytest.approx(10.0 * math.cos(math.radians(89.0)) / 0.1)
    assert angle_boost(math.radians(120.0), 0.0) == 0.0


def test_sqrt_controller_is_linear_near_zero_then_square_root_and_never_overshoots():
    assert sqrt_controller(0.1, 4.5, 9.6, 0.0) == pytest.approx(0.45)
    far = 2.0
    linear = 9.6 / 4.5 ** 2
    assert sqrt_controller(far, 4.5, 9.6, 0.0) == pytest.approx(math.sqrt(2 * 9.6 * (far - linear / 2)))
    assert sqrt_controller(-far, 4.5, 9.6, 0.0) == pytest.approx(-math.sqrt(2 * 9.6 * (far - linear / 2)))
    assert sqrt_controller(0.1, 4.5, 9.6, 0.5) == pytest.approx(0.1 / 0.5)  # p dt > 1: at most the error in one step


def test_ardupilot_accel_limit_slews_a_rate_step_and_integrates_the_target_attitude():
    model = ardupilot_model()
    state = ArduPilotState()
    dt = 0.0025
    limit = model.accel_max_rad_s2[0] * dt
    seen = []
    for _ in range(15):  # 1 rad/s is reached after 1 / limit = 21 loops
        out, state = step(model, state, (1.0, 0.0, 0.0), 0.4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), dt)
        seen.append(state.shaped_rate[0])
    assert np.diff(seen) == pytest.approx([limit] * 14)
    # the vehicle did not move: the target ran ahead by the integral of the shaped rate
    expected = sum(seen) * dt
    assert quat_to_rotvec(state.target_quat)[0] == pytest.approx(expected, rel=1e-6)
    assert out.body_rate_target[0] > seen[-1], "the angle P adds the attitude error to the target rate"


def test_ardupilot_on_the_ground_is_relaxed():
    model = ardupilot_model()
    _, state = step(model, ArduPilotState(), (0.5, 0.0, 0.0), 0.4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0025)
    assert state.target_quat is not None
    out, state = step(model, state, (0.5, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0025, landed=True)
    assert state == ArduPilotState() and out.torque_norm == (0.0, 0.0, 0.0)


@pytest.mark.skipif(not AP_PARAMS.exists(), reason="the ArduCopter SITL recording is not on this machine")
def test_the_recorded_arducopter_parameters_build_the_model():
    raw = json.loads(AP_PARAMS.read_text())["params"]
    params = {n: raw[n]["value"] if n in raw else v for n, v in ARDUPILOT.optional_params.items()}
    model = ARDUPILOT.actuation(params, SCALE)
    assert isinstance(model, ArduPilotAttitudeModel)
    assert model.accel_max_rad_s2 == pytest.approx((math.radians(1100.0), math.radians(1100.0), math.radians(270.0)))
    assert model.rate_p == pytest.approx((0.135, 0.135, 0.3)) and model.angle_p == pytest.approx((4.5, 4.5, 4.5))
    assert model.angle_boost and model.ff_enabled
    assert model.command_rate_max_rad_s == pytest.approx((math.radians(360.0),) * 2 + (math.radians(202.5),))


def test_quaternion_of_euler_matches_the_rotation():
    q = quat_from_euler(0.2, 0.0, 0.0)
    assert quat_to_rotvec(q) == pytest.approx((0.2, 0.0, 0.0))


def test_ardupilot_acceleration_limits_under_either_name_or_the_default():
    base = {n: v for n, v in ARDUPILOT.optional_params.items()}
    new = ARDUPILOT.actuation({**base, "ATC_ACC_R_MAX": 720.0}, SCALE)
    old = ARDUPILOT.actuation({**base, "ATC_ACCEL_R_MAX": 72000.0}, SCALE)  # cdeg/s^2 in earlier versions
    none = ARDUPILOT.actuation(base, SCALE)
    assert new.accel_max_rad_s2[0] == old.accel_max_rad_s2[0] == pytest.approx(math.radians(720.0))
    assert none.accel_max_rad_s2 == pytest.approx((math.radians(1100.0), math.radians(1100.0), math.radians(270.0)))
