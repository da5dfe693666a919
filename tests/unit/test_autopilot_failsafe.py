"""The emulated commander without sockets: PX4's offboard-loss fallback without RC, status and takeoff."""

from __future__ import annotations

import pytest

from sitl_plant.autopilot import ARMING_DENIED_TEXT, AttitudeTarget, Autopilot
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

UNINIT, STANDBY, ACTIVE, CRITICAL = 0, 3, 4, 5


def autopilot(**params: float) -> Autopilot:
    table = ParamTable(params)
    return Autopilot(table, Vehicle(table.vehicle(), dt_s=1e-3))


def setpoint(ap: Autopilot, thrust: float) -> None:
    assert ap.attitude_target(AttitudeTarget(128, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), thrust), ap.vehicle.t_s)


def fly(ap: Autopilot, seconds: float, thrust: float | None) -> None:
    """``seconds`` of simulated time, a setpoint every 20 ms unless ``thrust`` is None (stream stopped)."""
    for _ in range(round(seconds / 0.02)):
        if thrust is not None:
            setpoint(ap, thrust)
        ap.advance(20)


def airborne_in_offboard(**params: float) -> Autopilot:
    ap = autopilot(**params)
    setpoint(ap, 0.0)
    assert ap.set_mode(1, 6, 0, ap.vehicle.t_s).result == 0
    assert ap.arm_disarm(1, 0, ap.vehicle.t_s).result == 0
    fly(ap, 1.5, 0.36)
    assert ap.vehicle.position_m[2] > 0.5 and ap.system_status == ACTIVE
    ap.take_texts()
    return ap


def test_offboard_loss_goes_to_position_descends_in_place_lands_disarms_and_shows_offboard_again():
    ap = airborne_in_offboard()
    fly(ap, 0.98, None)
    assert ap.nav_state == "OFFBOARD"  # COM_OF_LOSS_T = 1 s
    fly(ap, 0.06, None)
    assert (ap.nav_state, ap.user_intended_mode, ap.system_status) == ("POSCTL", "OFFBOARD", CRITICAL)
    x0, y0, _ = ap.vehicle.position_m
    texts = []
    while ap.armed and ap.vehicle.t_s < 60.0:
        fly(ap, 0.1, None)
        texts += [t for _, t in ap.take_texts()]
    assert texts == ["Failsafe activated", "Landing detected", "Disarmed by landing"]
    x, y, z = ap.vehicle.position_m
    assert abs(z) < 1e-3 and abs(x - x0) < 0.5 and abs(y - y0) < 0.5
    assert (ap.nav_state, ap.armed, ap.system_status) == ("OFFBOARD", False, UNINIT)


@pytest.mark.parametrize("action, state", [(1, "ALTCTL"), (2, "STABILIZED"), (3, "AUTO_RTL"), (4, "AUTO_LAND"),
                                           (5, "AUTO_LOITER")])
def test_com_obl_rc_act_chooses_the_fallback_and_nav_rcl_act_plays_no_part(action, state):
    ap = airborne_in_offboard(COM_OBL_RC_ACT=action, NAV_RCL_ACT=3)
    fly(ap, 1.1, None)
    assert ap.nav_state == state and ap.failsafe


def test_the_disarm_action_stops_the_motors_at_once():
    ap = airborne_in_offboard(COM_OBL_RC_ACT=7)
    fly(ap, 1.1, None)
    assert not ap.armed and ap.nav_state == "OFFBOARD"


def test_the_fallback_clears_when_the_setpoints_return_or_a_mode_is_commanded():
    ap = airborne_in_offboard()
    fly(ap, 1.1, None)
    assert ap.nav_state == "POSCTL"
    fly(ap, 0.1, 0.33)
    assert (ap.nav_state, ap.failsafe, ap.system_status) == ("OFFBOARD", False, ACTIVE)
    fly(ap, 1.1, None)
    assert ap.nav_state == "POSCTL"
    assert ap.set_mode(1, 4, 3, ap.vehicle.t_s).result == 0
    fly(ap, 0.1, 0.33)  # a commanded mode stays, setpoints or not
    assert (ap.nav_state, ap.user_intended_mode, ap.failsafe) == ("AUTO_LOITER", "AUTO_LOITER", False)


def test_status_is_uninit_while_arming_would_be_refused():
    ap = autopilot()
    assert ap.system_status == STANDBY
    ap.land(0.0)
    assert ap.system_status == UNINIT
    assert ap.arm_disarm(1, 0, 0.0).texts[0][1] == ARMING_DENIED_TEXT and ap.denial_reason
    ap.set_mode(1, 6, 0, 0.0)
    assert ap.system_status == UNINIT
    setpoint(ap, 0.0)
    assert ap.system_status == STANDBY


def test_takeoff_is_taken_disarmed_and_climbs_to_mis_takeoff_alt_once_armed():
    ap = autopilot(MIS_TAKEOFF_ALT=3.0)
    assert ap.takeoff(0.0).result == 0 and ap.nav_state == "AUTO_TAKEOFF" and ap.system_status == STANDBY
    fly(ap, 1.0, None)
    assert ap.vehicle.position_m[2] == 0.0  # disarmed: nothing moves
    result = ap.arm_disarm(1, 0, ap.vehicle.t_s)
    assert result.result == 0 and (6, "Using default takeoff altitude: 3.0 m") in result.texts
    fly(ap, 8.0, None)
    assert ap.nav_state == "AUTO_LOITER" and ap.vehicle.position_m[2] == pytest.approx(3.0, abs=0.25)
