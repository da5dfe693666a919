"""OFFBOARD (PX4) and GUIDED_NOGPS (ArduPilot): entry, flight on setpoints, and what their loss does
(these tests arm and fly the vehicle: they need --allow-motion)."""

from __future__ import annotations

import pytest

from sitl_plant.probe import mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
STOP = "after setpoints stop: (t_s, mode, armed, system_status)"


@pytest.mark.conformance("OFFBOARD", path="ground_commands.10*")
def test_offboard_is_entered_after_setpoints(autopilot):
    """PX4: after 1.5 s of rate setpoints at 50 Hz, DO_SET_MODE OFFBOARD: ACCEPTED, HEARTBEAT shows OFFBOARD."""
    g = autopilot.ground()
    key = "10 DO_SET_MODE OFFBOARD, disarmed, after 1.5 s of rate setpoints (50 Hz)"
    assert g[key]["result"] == ACCEPTED, g[key]["result_name"]
    assert g["10 -> heartbeat"]["mode"] == "OFFBOARD", g["10 -> heartbeat"]


@pytest.mark.conformance("OFFBOARD", path="flight.takeoff*")
def test_takeoff_climbs_and_holds(autopilot):
    """PX4: NAV_TAKEOFF armed in Hold: ACCEPTED, Takeoff then Hold (Loiter) armed, above 1.5 m."""
    f = autopilot.flight()
    assert f["NAV_TAKEOFF armed"]["result"] == ACCEPTED, f["NAV_TAKEOFF armed"]["result_name"]
    modes = [m for _, m, _ in f["takeoff modes (t from command)"]]
    assert "AUTO_TAKEOFF" in modes and modes[-1] == "AUTO_LOITER", f["takeoff modes (t from command)"]
    assert f["takeoff alt_max_m"] is not None and f["takeoff alt_max_m"] >= 1.5, f["takeoff alt_max_m"]


@pytest.mark.conformance("OFFBOARD", path="flight.DO_SET_MODE OFFBOARD in the air (attitude+thrust setpoints).*")
def test_offboard_is_entered_in_the_air(autopilot):
    """PX4: hovering in Hold with attitude and thrust setpoints streaming, DO_SET_MODE OFFBOARD: ACCEPTED, armed."""
    f = autopilot.flight()
    assert f["DO_SET_MODE OFFBOARD in the air (attitude+thrust setpoints)"]["result"] == ACCEPTED
    assert f["-> heartbeat"]["mode"] == "OFFBOARD" and f["-> heartbeat"]["armed"], f["-> heartbeat"]


@pytest.mark.conformance("OFFBOARD", path=f"flight.{STOP}.*")
def test_setpoint_loss_is_a_failsafe_that_lands(autopilot, px4_reference):
    """PX4: setpoints stop in the air: OFFBOARD left for the failsafe within COM_OF_LOSS_T + 1.5 s, the
    recorded PX4's course of modes (Position, descending; disarmed on the ground, back in OFFBOARD) and,
    with a GCS link, "Failsafe activated"."""
    f = autopilot.flight()
    course = f[STOP]
    loss_t = (autopilot.probe.read_param("COM_OF_LOSS_T") or {"value": 1.0})["value"]
    left = next((t for t, mode, *_ in course if mode != "OFFBOARD"), None)
    assert left is not None and left <= loss_t + 1.5, f"(t_s, mode, armed, system_status): {course}"
    assert [e[1:] for e in course] == [e[1:] for e in px4_reference["flight"][STOP]], \
        f"{course}; PX4: {px4_reference['flight'][STOP]}"
    if autopilot.probe.gcs is not None:  # PX4 sends STATUSTEXT only to links that heard a GCS HEARTBEAT
        texts = [t for _, _, t in f["after setpoints stop: statustext"]]
        assert any(t.startswith("Failsafe activated") for t in texts), texts


@pytest.mark.conformance("OFFBOARD", path="flight.alt_m at +16 s")
def test_altitude_on_the_ground_is_an_estimate(autopilot):
    """PX4: landed after the failsafe, LOCAL_POSITION_NED's altitude carries the estimate's ground offset
    (recorded: 0.72 m), not the truth's 0."""
    alt = autopilot.flight()["alt_m at +16 s"]
    assert alt is not None, "no LOCAL_POSITION_NED"
    assert abs(alt) >= 0.02, f"{alt} m: exactly the ground, the truth"


@pytest.mark.conformance("GUIDED_NOGPS", path="guided_nogps.3*")
def test_ardupilot_holds_guided_nogps_after_setpoint_loss(autopilot):
    """ArduPilot: setpoints stop in GUIDED_NOGPS: it holds the last one for GUID_TIMEOUT, then levels, still
    armed and in GUIDED_NOGPS (no failsafe mode change); DISARM then ACCEPTED."""
    g = autopilot.guided_nogps()
    course = g["3 after setpoints stop: (t_s, mode, armed)"]
    assert course and all(mode == "GUIDED_NOGPS" and armed for _, mode, armed in course), course
    assert g["4 DISARM"]["result"] == ACCEPTED and not g["4 -> heartbeat"]["armed"], g["4 DISARM"]
