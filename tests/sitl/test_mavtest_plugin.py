"""The mavtest pytest plugin: its fixtures, lockstep time control, faults and assertions."""

from __future__ import annotations

import importlib.util

import pytest

from mavtest import assert_altitude_held, assert_failsafe, assert_landed_and_disarmed, assert_mode, faults

pytestmark = pytest.mark.sitl
pytest_plugins = ["pytester"]


@pytest.mark.sitl_plant(profile="ideal", seed=3)
def test_step_and_run_until_move_simulated_time_only_as_far_as_asked(sitl_plant):
    sitl_plant.stream_attitude(250.0)
    sitl_plant.offboard_and_arm(thrust=0.0)
    start = sitl_plant.api.last_attitude_ms
    last = sitl_plant.step(50, thrust=0.0)
    assert last.time_boot_ms - start == 50 * 4  # 250 Hz ticks, one answer each
    t = sitl_plant.run_until(lambda p: p.api.last.get("LOCAL_POSITION_NED") is not None
                             and -p.api.last["LOCAL_POSITION_NED"].z > 0.5, within_s=5.0, thrust=0.8)
    assert t < start / 1e3 + 5.2
    with pytest.raises(AssertionError, match="within 0.5 s of simulated time"):
        sitl_plant.run_until(lambda p: False, within_s=0.5, what="nothing")


# The failsafe's descent and disarm run in realtime (nobody answers the ticks): a fast descent and a
# short disarm delay keep that part of the flight to a few seconds.
@pytest.mark.sitl_plant(profile="ideal", params={"COM_OF_LOSS_T": 0.5, "MPC_LAND_SPEED": 2.0, "COM_DISARM_LAND": 0.5},
                        lockstep_timeout=0.2)
def test_offboard_loss_assertions_on_the_gcs_link(sitl_plant):
    sitl_plant.stream_attitude(250.0)
    sitl_plant.offboard_and_arm(thrust=0.0)
    sitl_plant.run_until(lambda p: -p.api.last["LOCAL_POSITION_NED"].z > 0.5, within_s=3.0, thrust=0.7)
    gcs = sitl_plant.gcs
    assert_mode(gcs, "OFFBOARD", within_s=1.0)
    # The API link stops answering: the lockstep clock runs on in realtime after 0.2 s, and
    # PX4's offboard loss puts the vehicle in Position mode, which descends and lands.
    assert_failsafe(gcs, within_s=2.0)
    assert_mode(gcs, "POSCTL", within_s=1.0)
    assert_landed_and_disarmed(gcs, within_s=20.0)
    with pytest.raises(AssertionError, match="mode did not become AUTO_RTL"):
        assert_mode(gcs, "AUTO_RTL", within_s=1.0)


@pytest.mark.sitl_plant(profile="ideal", faults=[faults.rotor(2, 0.0, start_s=0.0)])
def test_altitude_held_fails_on_a_dead_rotor(sitl_plant):
    sitl_plant.stream_attitude(250.0)
    sitl_plant.offboard_and_arm(thrust=0.0)
    sitl_plant.step(250, thrust=0.9)
    with pytest.raises(AssertionError, match="altitude left"):
        assert_altitude_held(sitl_plant.api, alt_m=1.0, tol_m=0.5, window_s=1.0)


@pytest.mark.sitl_plant(profile="ideal")
def test_a_rotor_failing_at_run_time_tips_the_vehicle_over(sitl_plant):
    sitl_plant.stream_attitude(250.0)
    sitl_plant.offboard_and_arm(thrust=0.0)
    sitl_plant.step(250, thrust=0.6)
    assert abs(sitl_plant.api.last["ATTITUDE"].roll) < 0.1
    sitl_plant.set_fault(rotor=1, efficiency=0.0)
    sitl_plant.run_until(lambda p: max(abs(p.api.last["ATTITUDE"].roll), abs(p.api.last["ATTITUDE"].pitch)) > 0.5,
                         within_s=2.0, what="a tilt over 0.5 rad")
    assert sitl_plant.set_param("SIM_FLT_ROTOR", 0) == 0


def test_fault_builders_check_their_specs():
    assert faults.outage(10.0, 2.0) == "link=api,dir=both,outage=10:2"
    assert faults.link("gcs", "out", loss=0.1, jitter_ms=5, seed=2) == "link=gcs,dir=out,loss=0.1,jitter_ms=5,seed=2"
    assert faults.gust("z", 2.0, 1.0, 0.5) == "z=gust:2:1:0.5:0"
    with pytest.raises(ValueError, match="efficiency must be in"):
        faults.rotor(1, 1.5)
    with pytest.raises(ValueError, match="loss must be in"):
        faults.link(loss=2.0)


@pytest.mark.sitl_plant(profile="ideal", clock="realtime")
def test_mavlink_fixture_is_a_pymavlink_connection_on_another_gcs_link(sitl_plant, mavlink):
    hb = mavlink.recv_match(type="HEARTBEAT", blocking=True, timeout=10, condition="HEARTBEAT.autopilot == 12")
    assert hb is not None and hb.get_srcSystem() == 1  # the plant's, not another client's forwarded
    assert sitl_plant.api.command(400, 1).result == 0  # arm on the API link
    armed = mavlink.recv_match(type="HEARTBEAT", blocking=True, timeout=10,
                               condition="HEARTBEAT.autopilot == 12 and HEARTBEAT.base_mode & 128")
    assert armed is not None


def test_a_failing_test_reports_its_tlog(pytester):
    pytester.makepyfile("""
        def test_fails(sitl_plant):
            sitl_plant.api.wait("HEARTBEAT")
            assert False, "on purpose"
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*- mavtest -*", "plant 0: tlog *plant0.tlog (* frames)"])


def test_the_tlog_reads_back_with_pymavlink(sitl_plant):
    sitl_plant.api.wait("HEARTBEAT")
    sitl_plant.gcs.wait("HEARTBEAT")
    path = sitl_plant.tlog.path
    sitl_plant.close()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE"} <= types



@pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None, reason="the mavsdk package is not installed")
def test_mavsdk_system_arms_the_plant(sitl_plant, mavsdk_system):
    from mavsdk.plugins.action import Action

    Action(mavsdk_system).arm()
    sitl_plant.gcs.until(lambda m: m.get_type() == "HEARTBEAT" and sitl_plant.gcs.armed, within_s=5.0)


def test_zenoh_telemetry_captures_the_plants_truth(sitl_plant_factory, zenoh_telemetry):
    sitl_plant_factory("--zenoh-truth", "--zenoh-connect", zenoh_telemetry.endpoint, profile="ideal",
                       clock="realtime")
    truth = zenoh_telemetry.wait("plant/truth", count=5)
    assert len(truth) >= 5
    assert "uav/1/plant/truth" in zenoh_telemetry.keys()
