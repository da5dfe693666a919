"""Arming rules (these tests arm the vehicle on the ground: they need --allow-motion)."""

from __future__ import annotations

import pytest

from sitl_plant.probe import compare, mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.conformance("arming", path="ground_commands.1*")
def test_mode_change_is_accepted_while_disarmed(autopilot):
    """PX4: DO_SET_MODE OFFBOARD while disarmed and without setpoints is accepted (as any mode change then)."""
    g = autopilot.ground()
    assert g["1 DO_SET_MODE OFFBOARD, disarmed, no setpoints"]["result"] == ACCEPTED
    assert g["1 -> heartbeat"]["mode"] == "OFFBOARD" and not g["1 -> heartbeat"]["armed"], g["1 -> heartbeat"]


@pytest.mark.conformance("arming", path="ground_commands.[3-6]*")
def test_arm_and_disarm_on_the_ground(autopilot):
    """PX4: ARM in Hold on the ground, ARM again, DISARM, DISARM again: all ACCEPTED, HEARTBEAT follows."""
    g = autopilot.ground()
    for key in ("3 ARM in Hold on ground", "4 ARM again (already armed)", "5 DISARM",
                "6 DISARM again (already disarmed)"):
        assert g[key]["result"] == ACCEPTED, f"{key}: {g[key]['result_name']}"
    assert g["3 -> heartbeat"]["armed"] and not g["5 -> heartbeat"]["armed"]


@pytest.mark.conformance("arming", path="ground_commands.13*")
def test_arming_in_offboard_without_setpoints_is_refused(autopilot):
    """PX4: ARM in OFFBOARD with no setpoint for COM_OF_LOSS_T: refused (TEMPORARILY_REJECTED), still disarmed."""
    g = autopilot.ground()
    rec = g["13 ARM in OFFBOARD, stream stopped"]
    assert rec["result"] is not None and rec["result"] != ACCEPTED, rec["result_name"]
    assert not g["13 -> heartbeat"]["armed"]


@pytest.mark.conformance("arming", path="ground_commands.11*")
def test_arming_in_offboard_with_setpoints_is_accepted(autopilot):
    """PX4: ARM in OFFBOARD while setpoints stream (thrust 0): ACCEPTED, armed in OFFBOARD."""
    g = autopilot.ground()
    assert g["11 ARM in OFFBOARD with setpoints (thrust 0)"]["result"] == ACCEPTED
    assert g["11 -> heartbeat"]["mode"] == "OFFBOARD" and g["11 -> heartbeat"]["armed"], g["11 -> heartbeat"]


@pytest.mark.conformance("arming", path="ground_commands.*")
def test_the_ground_sequence_is_px4s(autopilot, px4_reference):
    """PX4: every result and HEARTBEAT state of the ground sequence is the recorded PX4's."""
    g = autopilot.ground()
    diffs = [d for d in compare({"ground_commands": px4_reference["ground_commands"]}, {"ground_commands": g})
             if not d.path.endswith(".latency_ms")]
    assert not diffs, "; ".join(map(str, diffs))


@pytest.mark.conformance("arming", path="")
def test_arming_without_a_position_is_refused(autopilot):
    """ARM in a mode that needs a position (PX4 Hold, ArduCopter LOITER) while there is none: refused."""
    autopilot.need("px4", "ardupilot")
    autopilot.need_motion()
    if autopilot.probe.has_position():
        pytest.skip("the autopilot has a position estimate")
    rec = autopilot.answer("arm_without_position", autopilot.probe.arm_without_position)
    assert rec["arm"]["result"] != ACCEPTED and not rec["armed_seen"], rec


@pytest.mark.conformance("arming", path="guided_nogps.[12]*")
def test_ardupilot_arms_in_guided_nogps(autopilot):
    """ArduPilot: GUIDED_NOGPS entered while disarmed (confirmed by HEARTBEAT), then ARM ACCEPTED (after
    the refusals of its first ~20 s) and HEARTBEAT armed."""
    g = autopilot.guided_nogps()
    mode = g["1 DO_SET_MODE GUIDED_NOGPS, disarmed"]
    assert mode["result"] == ACCEPTED and mode["mode_seen"] == "GUIDED_NOGPS", mode
    arm = g["2 ARM in GUIDED_NOGPS"]
    assert arm["result"] == ACCEPTED and arm["armed_seen"], arm
