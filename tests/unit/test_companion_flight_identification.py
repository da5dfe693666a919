"""The flight computer learns the thrust per unit command in flight and flies with it; it
maps through ArduPilot's model when the autopilot is ArduPilot."""

from __future__ import annotations

import math

import pytest

from companion.actuation_ardupilot import ArduPilotState
from companion.autopilots import ARDUPILOT, PX4
from companion.frames import to_paper_frame
from companion.identification import IdentificationConfig
from companion.mission_file import from_mapping
from companion.tick import Counters, FlightComputer, Tick

MISSION = from_mapping({"name": "t", "reference": {"z": [{"kind": "step", "value": 2.0}]}})
G = MISSION.model.gravity_m_s2
DT = 0.004


def fly_vertical(fc: FlightComputer, true_hover: float, seconds: float) -> list[float]:
    """A vehicle that moves only vertically, its thrust per unit command g / true_hover; returns z."""
    z, vz, zs = 0.0, 0.0, []
    for k in range(int(seconds / DT)):
        t_ms = k * 4
        meas = to_paper_frame((0.0, 0.0, -z), (0.0, 0.0, -vz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        res = fc.step(Tick(t_ms, meas, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), k * DT, DT if k else 0.0, DT,
                      landed=False)
        acc = G / true_hover * res.setpoint.thrust_norm - G
        vz += acc * DT
        z += vz * DT
        zs.append(z)
    return zs


def px4_computer(hover: float, ident: IdentificationConfig | None) -> FlightComputer:
    params = dict(PX4.optional_params, MPC_THR_HOVER=hover)
    return FlightComputer(MISSION, None, hover, PX4.actuation(params, MISSION.torque_scale_n_m), Counters(), ident)


def test_a_wrong_hover_thrust_is_identified_and_flown_with():
    fc = px4_computer(0.25, IdentificationConfig())  # the vehicle really hovers at 0.32
    blind = fly_vertical(px4_computer(0.25, IdentificationConfig(enabled=False)), 0.32, 8.0)
    zs = fly_vertical(fc, 0.32, 8.0)
    assert fc.thrust_target_m_s2 == pytest.approx(G / 0.32, rel=0.03)
    assert fc.thrust_accel_m_s2 == pytest.approx(G / 0.32, rel=0.05)  # slewed to it by now
    assert fc.hover.thrust_norm == pytest.approx(0.32, rel=0.1)
    assert fc.thrust.max_thrust_n == pytest.approx(MISSION.model.mass_kg * fc.thrust_accel_m_s2, rel=5e-3)
    found = fc.identified()
    assert found["hover_thrust_norm"] == pytest.approx(0.32, rel=0.03)
    assert found["adoptions"] and found["adoptions"][0][1] == "thrust_accel_m_s2"
    assert zs[-1] == pytest.approx(2.0, abs=0.01)
    assert max(zs) < max(blind), "the climb overshoots less than with the autopilot's wrong hover value"


def test_without_identification_the_autopilots_hover_thrust_stays():
    fc = px4_computer(0.25, IdentificationConfig(enabled=False))
    fly_vertical(fc, 0.32, 2.0)
    assert fc.thrust_accel_m_s2 == G / 0.25 and fc.identified() == {}


def test_a_right_hover_thrust_is_kept_exactly():
    fc = px4_computer(0.32, IdentificationConfig())
    fly_vertical(fc, 0.32, 3.0)
    assert fc.thrust_accel_m_s2 == G / 0.32 and fc.adoptions == []


def test_on_ardupilot_the_computer_sends_thrust_unboosted_and_tracks_the_autopilots_target():
    params = dict(ARDUPILOT.optional_params, MOT_THST_HOVER=0.37)
    fc = FlightComputer(MISSION, None, 0.37, ARDUPILOT.actuation(params, MISSION.torque_scale_n_m), Counters())
    roll = 0.2
    meas = to_paper_frame((0.0, 0.0, -2.0), (0.0, 0.0, 0.0), (roll, 0.0, 0.0), (0.0, 0.0, 0.0))
    res = fc.step(Tick(0, meas, (roll, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.0, 0.0, DT, landed=False)
    u1 = res.command.u[0]
    assert res.setpoint.thrust_norm == pytest.approx(u1 / fc.thrust.max_thrust_n * math.cos(roll))
    assert isinstance(fc._act, ArduPilotState) and fc._act.target_quat is not None
    before = fc._act.shaped_rate[0]
    assert before != 0.0
    # A replaced tick sends hover (zero rates): ArduPilot slews its target rate towards it, and so does
    # the companion's reconstruction of it.
    stale = fc.step(Tick(4, None, (roll, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.004, DT, DT, landed=False)
    assert stale.replaced == "stale" and stale.setpoint.rates_frd_rad_s == (0.0, 0.0, 0.0)
    assert abs(fc._act.shaped_rate[0]) < abs(before)
