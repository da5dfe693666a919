"""The companion's session with a (fake) autopilot: heartbeat, modes, arming, commands."""

from __future__ import annotations

import pytest

from companion.session import HeartbeatTimeout, Session, SessionTimeouts
from mavwire.link import open_link
from tests.sitl.conftest import FAST
from tests.sitl.fake_autopilot import (
    AP_GUIDED_NOGPS,
    AP_LAND,
    PX4_LAND,
    PX4_OFFBOARD,
    free_port,
    mavlink,
    wait_until,
)

pytestmark = pytest.mark.sitl

CMD_MODE = mavlink.MAV_CMD_DO_SET_MODE
CMD_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def modes(fake):
    return [m for _, m in fake.mode_history]


def test_waits_for_the_autopilot_heartbeat_and_announces_itself(fake_autopilot):
    fake = fake_autopilot("px4")
    link = open_link(fake.companion_endpoint)
    try:
        session = Session(link, timeouts=FAST)
        autopilot = session.wait_autopilot()
        assert autopilot.name == "px4"
        assert session.target == (1, 1)
        wait_until(lambda: (session.pump(0.01), fake.heartbeats_received)[1] > 0, what="the companion's HEARTBEAT")
        assert fake.companion_ids == (1, 191)
    finally:
        link.close()


def test_no_heartbeat_is_a_clear_error_naming_the_endpoint():
    endpoint = f"udpin:127.0.0.1:{free_port()}"
    link = open_link(endpoint)
    try:
        session = Session(link, timeouts=SessionTimeouts(heartbeat_wait_s=0.3))
        with pytest.raises(HeartbeatTimeout, match=rf"no autopilot HEARTBEAT on {endpoint} within 0.3 s"):
            session.wait_autopilot()
    finally:
        link.close()


def test_px4_streams_first_then_offboard_then_arm_then_lands_and_disarms(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    report = companion(mission_file(0.3), fake).result()
    assert report.autopilot == "px4" and report.steps == 75  # 0.3 s at 250 Hz
    # Retransmissions (same command, confirmation > 0) may repeat a step on a loaded machine.
    steps = []
    for c in fake.commands:
        if c.command in (CMD_MODE, CMD_ARM) and (c.command, c.params[:3]) not in steps:
            steps.append((c.command, c.params[:3]))
    assert steps == [(CMD_MODE, (1.0, 6.0, 0.0)), (CMD_ARM, (1.0, 0.0, 0.0)), (CMD_MODE, (129.0, 4.0, 6.0))]
    first_mode = next(c for c in fake.commands if c.command == CMD_MODE)
    assert any(sp.sim_ms <= first_mode.sim_ms for sp in fake.setpoints), "setpoints must stream before OFFBOARD"
    assert modes(fake)[-2:] == [PX4_OFFBOARD, PX4_LAND]
    assert not fake.armed
    assert fake.intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 4
    assert fake.intervals[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 4


def test_px4_land_falls_back_to_nav_land_and_disarms_if_the_autopilot_does_not(fake_autopilot, mission_file,
                                                                                 companion):
    fake = fake_autopilot("px4", auto_disarm=False)
    fake.bad.refuse_modes.add(PX4_LAND)
    companion(mission_file(0.2), fake).result()
    after_flight = [c.command for c in fake.commands if c.command in (CMD_MODE, CMD_ARM, mavlink.MAV_CMD_NAV_LAND)]
    assert after_flight[-2:] == [mavlink.MAV_CMD_NAV_LAND, CMD_ARM]
    disarm = [c for c in fake.commands if c.command == CMD_ARM][-1]
    assert disarm.params[0] == 0.0 and not fake.armed
    assert modes(fake)[-1] == PX4_LAND


def test_refused_mode_fails_naming_command_and_result(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.bad.refuse[CMD_MODE] = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    err = companion(mission_file(), fake).aborted()
    assert err.reason == "DO_SET_MODE(OFFBOARD) refused: TEMPORARILY_REJECTED"
    assert not err.landed
    assert not any(c.command == CMD_ARM for c in fake.commands)


def test_missing_ack_is_retried_then_fails_clearly(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.bad.drop.add(CMD_ARM)
    err = companion(mission_file(), fake).aborted()
    assert err.reason == "COMPONENT_ARM_DISARM(arm): no COMMAND_ACK from the autopilot after 3 attempts"
    arms = [c for c in fake.commands if c.command == CMD_ARM]
    assert [c.confirmation for c in arms] == [0, 1, 2]


def test_a_mode_accepted_but_not_shown_is_sent_again(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.bad.ignore_mode_requests = 1
    companion(mission_file(), fake).result()
    offboard = [c for c in fake.commands if c.command == CMD_MODE and c.params[1] == 6.0 and c.confirmation == 0]
    assert len(offboard) == 2


def test_ardupilot_sets_guid_options_flies_guided_nogps_retries_arming_and_lands(fake_autopilot, mission_file,
                                                                                  companion):
    fake = fake_autopilot("ardupilot", arm_refused_ms=3000)
    fake.bad.ignore_mode_requests = 1  # early after boot, DO_SET_MODE may be dropped
    report = companion(mission_file(0.3), fake).result()
    assert report.autopilot == "ardupilot" and report.steps == 75
    assert fake.params["GUID_OPTIONS"] == 1  # set to 1 | 8 for the flight, restored after (test_companion_params)
    mode_cmds = [c.params[:2] for c in fake.commands if c.command == CMD_MODE]
    assert mode_cmds[:2] == [(1.0, 20.0), (1.0, 20.0)] and mode_cmds[-1] == (1.0, 9.0)
    arms = [c for c in fake.commands if c.command == CMD_ARM and c.params[0] == 1.0]
    assert len(arms) > 1, "arming is refused while ArduPilot settles: it must be retried"
    assert arms[-1].sim_ms >= 3000
    assert AP_GUIDED_NOGPS in modes(fake) and modes(fake)[-1] == AP_LAND
    hover = fake.params["MOT_THST_HOVER"]
    in_flight = [sp.thrust for sp in fake.setpoints if sp.custom_mode == AP_GUIDED_NOGPS and sp.thrust > 0.0]
    assert in_flight and max(in_flight) <= 1.0 and min(in_flight) > 0.5 * hover
    assert not fake.armed


def test_ardupilot_arming_refused_for_too_long_fails(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("ardupilot", arm_refused_ms=60_000)
    err = companion(mission_file(), fake,
                    timeouts=SessionTimeouts(**{**FAST.__dict__, "arm_retry_s": 0.5})).aborted()
    assert err.reason.startswith("COMPONENT_ARM_DISARM(arm) refused: FAILED (tried for 0.5 s)")
