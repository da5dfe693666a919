"""Bad input is dropped and counted, never fatal, and never reaches the motors."""

from __future__ import annotations

import math
import os
import random

import pytest
from pymavlink.dialects.v10 import common as mavlink1

from mavtest.link import mavlink

pytestmark = pytest.mark.sitl


def sys_status(client):
    client.drain()
    return client.wait("SYS_STATUS", 5.0)


def assert_alive(plant):
    """The plant still answers commands and streams finite, sane state."""
    assert plant.api.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
    lpn = plant.api.wait("LOCAL_POSITION_NED")
    assert all(math.isfinite(v) for v in (lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz))
    assert plant.proc.poll() is None


def armed_offboard_plant(start_plant):
    plant = start_plant(clock="realtime")
    plant.stream_attitude(100.0)
    plant.offboard_and_arm(thrust=0.0)
    return plant


def good_frame(client):
    return mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(client.tx)


@pytest.mark.parametrize("kind", ["random", "bad_crc", "truncated", "mavlink1", "unknown_id", "wrong_target"])
def test_malformed_or_foreign_frames_are_counted_and_ignored(sitl_plant_factory, kind):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        before = sys_status(api)
        rng = random.Random(7)
        for _ in range(50):
            if kind == "random":
                api.send_raw(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
            elif kind == "bad_crc":
                frame = bytearray(good_frame(api))
                frame[-1] ^= 0x5A
                api.send_raw(bytes(frame))
            elif kind == "truncated":
                api.send_raw(good_frame(api)[:-4])
            elif kind == "mavlink1":
                tx1 = mavlink1.MAVLink(None, 1, 191)
                api.send_raw(mavlink1.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx1))
            elif kind == "unknown_id":
                frame = bytearray(good_frame(api))
                frame[7:10] = (60000).to_bytes(3, "little")  # no such message in the dialect
                api.send_raw(bytes(frame))
            else:
                api.send(mavlink.MAVLink_command_long_message(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        after = sys_status(api)
        assert after.errors_comm >= before.errors_comm + 50
        counter = {"random": "errors_count1", "bad_crc": "errors_count1", "truncated": "errors_count1",
                   "mavlink1": "errors_count2", "unknown_id": "errors_count2", "wrong_target": "errors_count3"}[kind]
        assert getattr(after, counter) >= getattr(before, counter) + 50
        hb = api.wait("HEARTBEAT")
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # the MAVLink 1 ARM never took effect
        assert_alive(plant)


@pytest.mark.parametrize("bad", [
    dict(thrust=math.nan),
    dict(thrust=math.inf),
    dict(thrust=1.5),
    dict(thrust=-0.1),
    dict(thrust=0.3, rates=(math.nan, 0.0, 0.0)),
    dict(thrust=0.3, rates=(100.0, 0.0, 0.0)),
    dict(thrust=0.3, mask=7, q=(2.0, 0.0, 0.0, 0.0)),  # not a unit quaternion
    dict(thrust=0.3, mask=7, q=(math.nan, 0.0, 0.0, 0.0)),
    dict(thrust=0.3, target=(9, 1)),
])
def test_a_bad_setpoint_never_reaches_the_motors(sitl_plant_factory, bad):
    plant = armed_offboard_plant(sitl_plant_factory)
    api = plant.api
    t = api.wait("ATTITUDE").time_boot_ms
    api.setpoint(t, 0.25)  # the last good setpoint
    before = sys_status(api)
    for _ in range(20):
        api.setpoint(t, **bad)
    for _ in range(5):
        target = api.wait("ATTITUDE_TARGET")
        assert target.thrust == pytest.approx(0.25) and all(math.isfinite(v) for v in target.q)
        assert all(abs(r) < 10.0 for r in (target.body_roll_rate, target.body_pitch_rate, target.body_yaw_rate))
    after = sys_status(api)
    assert after.errors_comm >= before.errors_comm + 20
    assert_alive(plant)


def test_a_flood_of_ten_thousand_messages_leaves_the_plant_running(sitl_plant_factory):
    plant = armed_offboard_plant(sitl_plant_factory)
    api = plant.api
    t = api.wait("ATTITUDE").time_boot_ms
    api.setpoint(t, 0.0)
    garbage = [os.urandom(64), mavlink.MAVLink_set_attitude_target_message(
        t, 1, 1, 128, [1, 0, 0, 0], math.nan, 0, 0, math.nan).pack(api.tx)]
    for i in range(10_000):
        if i % 2:
            api.setpoint(t, 0.0)
        else:
            api.send_raw(garbage[i % 4 // 2])
    status = sys_status(api)
    assert status.errors_comm >= 2_000  # the kernel may drop some of the flood; what arrives is counted
    hb = api.wait("HEARTBEAT")
    assert hb.custom_mode == 6 << 16 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert_alive(plant)
