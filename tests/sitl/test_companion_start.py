"""Readiness and lift-off as real autopilots report them, against the scripted autopilot.

ArduCopter streams LOCAL_POSITION_NED only once its EKF has a position (40-47 s
after boot) and refuses to arm until its pre-arm checks pass; after arming it keeps
the motors off for ARMING_DELAY (2 s) and leaves the ground about 2.5 s after the
arm ACK. The companion must wait for both, and start mission time (and its
integrators) only at lift-off.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import replace

import pytest

from companion import cli
from companion.errors import InputError
from tests.sitl.conftest import FAST
from tests.sitl.fake_autopilot import AP_GUIDED_NOGPS, PREARM_TEXT, PX4_OFFBOARD, mavlink, wait_until

pytestmark = pytest.mark.sitl

CMD_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def arm_commands(fake):
    return [c for c in fake.commands if c.command == CMD_ARM and c.params[0] == 1.0]


def test_ardupilot_is_flown_once_its_ekf_has_a_position_45_s_after_boot(fake_autopilot, mission_file, companion,
                                                                         caplog):
    caplog.set_level(logging.INFO, logger="companion")
    # 45 s of ArduCopter's start-up at 4 times real time: 11 s, longer than the 10 s the
    # companion used to wait for a position.
    fake = fake_autopilot("ardupilot", lockstep=True, ekf_position_ms=45_000, prearm_ok_ms=45_000, time_scale=4.0)
    report = companion(mission_file(0.3), fake, timeouts=replace(FAST, heartbeat_wait_s=3.0)).result(timeout_s=40.0)
    assert report.autopilot == "ardupilot" and report.steps == 75 and report.replaced == {}
    assert fake.positions_sent and min(fake.positions_sent) >= 45_000
    arms = arm_commands(fake)
    assert arms and arms[0].sim_ms >= 45_000, "no arm command before the autopilot reports itself ready"
    progress = [r.getMessage() for r in caplog.records if r.getMessage().startswith("waiting for the autopilot")]
    assert any("EKF has no good horizontal velocity, horizontal position" in m for m in progress)
    assert any(f"pre-arm checks failing: {PREARM_TEXT}" in m for m in progress)


def test_an_autopilot_never_ready_fails_naming_what_was_not_ready(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("ardupilot", ekf_position_ms=10**9, prearm_ok_ms=10**9)
    err = companion(mission_file(), fake, timeouts=replace(FAST, ready_timeout_s=1.5)).aborted()
    assert err.reason.startswith("autopilot not ready to fly after 1.5 s: no LOCAL_POSITION_NED with an ATTITUDE")
    assert "EKF has no good horizontal velocity, horizontal position (EKF_STATUS_REPORT flags 0xa5)" in err.reason
    assert f"pre-arm checks failing: {PREARM_TEXT}" in err.reason
    assert not err.landed and not arm_commands(fake)


def test_px4_unhealthy_sensor_is_waited_for(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.bad.unhealthy_sensors = 0x1 | 0x200000  # gyro and estimator
    err = companion(mission_file(), fake, timeouts=replace(FAST, ready_timeout_s=1.0)).aborted()
    assert "unhealthy gyro, AHRS/estimator (SYS_STATUS)" in err.reason and not arm_commands(fake)


def test_mission_time_and_integrators_start_at_lift_off_not_at_the_arm_ack(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("ardupilot", lockstep=True, arming_delay_ms=2000)
    flight = companion(mission_file(0.3), fake)
    report = flight.result()
    arm = arm_commands(fake)[-1].sim_ms
    assert fake.liftoff_ms is not None and fake.liftoff_ms >= arm + 2000
    steps = flight.sink.steps
    assert report.steps == len(steps) == 75
    assert steps[0]["t_boot_ms"] >= fake.liftoff_ms and steps[0]["t_mission_s"] == 0.0
    assert all(ch["omega"] == 0.0 for ch in steps[0]["channels"].values()), "integrators held until lift-off"
    start = next(e for e in flight.sink.events if e[0] == "mission_start")
    assert start[1] == steps[0]["t_boot_ms"] and start[3]["liftoff_by"] == "landed_state"
    assert start[3]["liftoff_s"] == pytest.approx((steps[0]["t_boot_ms"] - arm) / 1000.0, abs=0.05)
    assert report.liftoff_s >= 2.0
    # Between the arm ACK and lift-off: slightly above hover, level, in GUIDED_NOGPS.
    hover = fake.params["MOT_THST_HOVER"]
    waiting = [sp for sp in fake.setpoints if arm < sp.time_boot_ms < fake.liftoff_ms]
    assert len(waiting) > 400  # 2 s at 250 Hz
    assert all(sp.thrust == pytest.approx(1.05 * hover) and sp.rates == (0.0, 0.0, 0.0)
               and sp.custom_mode == AP_GUIDED_NOGPS for sp in waiting)


def test_without_a_landed_state_a_measured_climb_is_the_lift_off(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.bad.no_landed_state = True
    flight = companion(mission_file(0.2), fake)
    hover = fake.params["MPC_THR_HOVER"]
    wait_until(lambda: fake.armed and sum(sp.thrust == pytest.approx(1.05 * hover) for sp in fake.setpoints) > 50,
               what="lift-off thrust after arming")
    assert not flight.sink.steps, "no mission before lift-off"
    fake.position_ned[2] = -0.35  # the estimate climbed 0.35 m
    report = flight.result()
    start = next(e for e in flight.sink.events if e[0] == "mission_start")
    assert start[3]["liftoff_by"] == "climb" and report.steps == 50
    assert flight.sink.steps[0]["state"]["z_m"] == pytest.approx(0.35)


def test_no_lift_off_in_time_aborts_and_lands(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("ardupilot", lockstep=True, arming_delay_ms=10**9)
    err = companion(mission_file(), fake, liftoff_timeout_s=0.5).aborted()
    assert err.reason.startswith("armed but still on the ground after 0.5 s") and err.landed
    assert not fake.armed


def test_cli_exits_3_when_more_ticks_than_allowed_were_replaced(fake_autopilot, tmp_path, capsys):
    fake = fake_autopilot("px4")
    path = tmp_path / "m.toml"
    path.write_text('name = "degraded"\n[timing]\nduration_s = 1.0\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n')
    result: list[int] = []
    run = threading.Thread(target=lambda: result.append(cli.main(
        ["--connect", fake.companion_endpoint, "--mission", str(path), "--no-telemetry", "--stale-s", "0.05",
         "--max-replaced", "0.02"])))
    run.start()
    try:
        wait_until(lambda: sum(sp.custom_mode == PX4_OFFBOARD and sp.thrust > 0 for sp in fake.setpoints) > 20,
                   timeout_s=10.0, what="the mission to start")
        fake.bad.position_lag_ms = 200  # positions stop being fresh: stale after 0.05 s
        n0 = len(fake.attitudes_sent)
        wait_until(lambda: len(fake.attitudes_sent) > n0 + 40, what="stale ticks")
        fake.bad.position_lag_ms = 0
    finally:
        run.join(15.0)
    assert result == [3]
    out, err = capsys.readouterr()
    assert out.startswith("mission degraded flown but not clean with itsmc3 on px4: ")
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("companion: not a clean flight: ")
    assert "more than --max-replaced 0.02" in lines[0]


def test_stale_time_too_long_for_the_setpoint_timeout_is_bad_input(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")  # COM_OF_LOSS_T = 1 s
    with pytest.raises(InputError, match=r"stale time 0.6 s is too long for the autopilot's setpoint timeout of 1 s"):
        companion(mission_file(), fake, stale_s=0.6).result()
    assert not arm_commands(fake)
