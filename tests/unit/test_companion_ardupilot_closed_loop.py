"""Closed loop through a simulated ArduCopter: the forward model of its attitude path run at
its own 400 Hz with each setpoint held until the next 250 Hz tick, driving a rigid body; the
flight computer flies a roll step while holding altitude."""

from __future__ import annotations

import math

import numpy as np

from companion.actuation_ardupilot import ArduPilotState, step
from companion.autopilots import ARDUPILOT
from companion.frames import to_paper_frame
from companion.identification import IdentificationConfig
from companion.mission_file import from_mapping
from companion.tick import Counters, FlightComputer, Tick

AP_DT = 0.0025
TICK = 0.004
ROLL_STEP = -0.3


def fly(mapping: str, seconds: float = 4.0, gains: dict | None = None) -> np.ndarray:
    """(t, roll, roll reference, z) per tick; ``mapping`` 'ardupilot' (the companion's model of
    ArduCopter) or 'px4' (PX4's rate-PID inverse with ArduPilot's gains, as before); ``gains``:
    the mission file's ``[controller.gains.itsmc3]`` overrides."""
    mission = from_mapping({"name": "t", "reference": {"z": [{"kind": "step", "value": 1.0}],
                                                       "roll": [{"kind": "step", "at_s": 0.5, "value": ROLL_STEP}]},
                            "identification": {"enabled": False},
                            **({"controller": {"gains": {"itsmc3": gains}}} if gains else {})})
    m = mission.model
    inertia = np.array([m.ixx_kg_m2, m.iyy_kg_m2, m.izz_kg_m2])
    scale = np.array(mission.torque_scale_n_m)
    params = dict(ARDUPILOT.optional_params)
    arducopter = ARDUPILOT.actuation(params, mission.torque_scale_n_m)
    model = arducopter if mapping == "ardupilot" else ARDUPILOT.rate_loop(params, mission.torque_scale_n_m)
    hover = m.mass_kg * m.gravity_m_s2 / m.thrust_max_n
    fc = FlightComputer(mission, None, hover, model, Counters(), IdentificationConfig(enabled=False))
    ap = ArduPilotState()
    z, vz, euler, w = 1.0, 0.0, np.zeros(3), np.zeros(3)
    rates, thrust = (0.0, 0.0, 0.0), hover
    log, prev_ms, n_ap = [], None, 0
    next_tick_ms = 0
    while n_ap * AP_DT < seconds:
        t_ms = round(n_ap * AP_DT * 1000)
        if t_ms >= next_tick_ms:  # ATTITUDE at 250 Hz; the setpoint answers it
            meas = to_paper_frame((0.0, 0.0, -z), (0.0, 0.0, -vz), tuple(euler), tuple(w))
            res = fc.step(Tick(t_ms, meas, tuple(euler), tuple(w)), t_ms * 1e-3,
                          0.0 if prev_ms is None else (t_ms - prev_ms) * 1e-3, TICK, landed=False)
            prev_ms, next_tick_ms = t_ms, next_tick_ms + 4
            rates, thrust = res.setpoint.rates_frd_rad_s, res.setpoint.thrust_norm
            log.append((t_ms * 1e-3, euler[0], ROLL_STEP if t_ms >= 500 else 0.0, z))
        out, ap = step(arducopter, ap, rates, thrust, tuple(euler), tuple(w), AP_DT)
        w = w + np.array(out.torque_norm) * scale / inertia * AP_DT
        euler = euler + w * AP_DT
        vz += (out.thrust_norm * m.thrust_max_n * math.cos(euler[0]) * math.cos(euler[1]) / m.mass_kg
               - m.gravity_m_s2) * AP_DT
        z += vz * AP_DT
        n_ap += 1
    return np.array(log)


def test_through_arducopters_path_the_companions_model_settles_the_roll_step_and_holds_altitude():
    log = fly("ardupilot")
    late = log[:, 0] > 3.0
    assert np.max(np.abs(log[late, 1] - ROLL_STEP)) < 0.005
    assert -np.min(log[:, 1]) - 0.3 < 0.01, "no more than 0.01 rad of overshoot"
    assert np.max(np.abs(log[:, 3] - 1.0)) < 0.01, "the bank does not change the altitude (no double boost)"


ATTITUDE_SET_ON_YAW = {"yaw": {"c2": 2.3, "k1": 6.7, "k2": 10.0, "k3": 1.7, "xi_layer": 0.02}}
"""The PX4 path's yaw gains before yaw had its own (docs/controller-derivation.md, "The yaw channel")."""


def test_cause_4_in_closed_loop_the_px4_mapping_with_the_attitude_set_on_yaw_does_not_fly_arducopter():
    # What flew ArduCopter before: PX4's mapping and the attitude set on every axis. Through
    # ArduCopter's shaped yaw path that set cycles, and the cycle takes the roll step with it.
    log = fly("px4", gains=ATTITUDE_SET_ON_YAW)
    late = log[:, 0] > 3.0
    assert np.max(np.abs(log[late, 1] - ROLL_STEP)) > 0.1


def test_with_yaw_gains_of_its_own_the_px4_mapping_flies_this_roll_step_through_arducopter_too():
    # The roll step alone does not tell the two mappings apart once yaw holds still.
    log = fly("px4")
    late = log[:, 0] > 3.0
    assert np.max(np.abs(log[late, 1] - ROLL_STEP)) < 0.005
