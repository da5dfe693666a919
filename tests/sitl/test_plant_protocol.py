"""sitl-plant over MAVLink as PX4 behaves: heartbeat, commands, offboard, failsafe, parameters, streams."""

from __future__ import annotations

import struct
import time

import pytest

from mavtest.link import mavlink

pytestmark = pytest.mark.sitl

HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)
RTL = (4 << 16) | (5 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
POSCTL = 3 << 16
OFFBOARD = 6 << 16
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def heartbeat(client, pred=lambda hb: True, timeout=10.0):
    """The plant's next HEARTBEAT matching ``pred`` (other components' are forwarded too)."""
    return client.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
                       and pred(m), timeout)


def test_heartbeat_identifies_a_px4_quadrotor_on_every_link(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        for client in (plant.api, plant.gcs):
            hb = heartbeat(client)
            assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
            assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
            assert hb.custom_mode == HOLD and hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert not hb.base_mode & ARMED and hb.system_status == mavlink.MAV_STATE_STANDBY
        a = heartbeat(plant.api)
        t0 = time.monotonic()
        heartbeat(plant.api)
        assert 0.8 < time.monotonic() - t0 < 1.2  # 1 Hz of (real)time
        del a


def test_every_command_is_acknowledged_as_px4_does(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ALTITUDE, 1e5).result == 0
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1e5).result == mavlink.MAV_RESULT_FAILED
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_RC_CHANNELS_SCALED,
                           1e5).result == mavlink.MAV_RESULT_FAILED
        # REQUEST_MESSAGE: the message first, then the ACK.
        api.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        order = []
        while "COMMAND_ACK" not in order:
            order += [m.get_type() for m in api.recv(5.0) if m.get_type() in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
        assert order.index("AUTOPILOT_VERSION") < order.index("COMMAND_ACK")
        version = [m for m in api.seen if m.get_type() == "AUTOPILOT_VERSION"][-1]
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert api.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_RC_CHANNELS_SCALED).result == \
            mavlink.MAV_RESULT_DENIED
        assert api.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == 0
        assert api.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500).result == mavlink.MAV_RESULT_UNSUPPORTED
        assert api.command(mavlink.MAV_CMD_NAV_LAND).result == 0
        assert heartbeat(api, lambda hb: hb.custom_mode == LAND).custom_mode == LAND
        ack = api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        assert ack.result == 0 and (ack.target_system, ack.target_component) == (1, 191)
        # A command for another system gets no answer at all.
        with pytest.raises(AssertionError):
            api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3, target=(7, 1), timeout=1.0)


def test_offboard_is_refused_without_a_setpoint_stream_and_accepted_with_one(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        # Disarmed: the mode is taken (as PX4), but arming is then refused.
        assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == 0
        assert heartbeat(api, lambda hb: hb.custom_mode == OFFBOARD).system_status == mavlink.MAV_STATE_UNINIT
        ack = api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        plant.gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text.startswith("Arming denied: Resolve"))
        # Armed in Hold, OFFBOARD without setpoints is refused.
        assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == 0
        assert api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        ack = api.command(mavlink.MAV_CMD_DO_SET_MODE, 1 | ARMED, 6, 0)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        plant.gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "Switching to Offboard is currently not "
                       "available")
        # MAVSDK's order: one setpoint, then the mode, then stream at 20 Hz.
        att = api.wait("ATTITUDE")
        api.setpoint(att.time_boot_ms, 0.2)
        assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1 | ARMED, 6, 0).result == 0
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            api.setpoint(att.time_boot_ms, 0.2)
            api.collect(0.05)
        hb = heartbeat(api)
        assert hb.custom_mode == OFFBOARD and hb.base_mode & ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE


@pytest.mark.parametrize("action, mode", [(None, POSCTL), (3, RTL), (4, LAND), (5, HOLD)])
def test_offboard_loss_triggers_the_failsafe_within_the_timeout(sitl_plant_factory, action, mode):
    args = ["--set", f"COM_OBL_RC_ACT={action}"] if action is not None else []
    with sitl_plant_factory(*args, clock="realtime") as plant:
        plant.api.heartbeat()  # a GCS on the API link too, to hear the failsafe's STATUSTEXT
        plant.stream_attitude(250.0)
        plant.offboard_and_arm(thrust=0.0)
        last = plant.fly(1.0, thrust=0.45)  # climb for a second
        t_last_setpoint = last.time_boot_ms
        latest_attitude = t_last_setpoint
        # Stop streaming; find the simulated time of the failsafe from the ATTITUDE stream.
        while True:
            msgs = plant.api.recv(5.0)
            assert msgs, "plant went silent"
            for m in msgs:
                if m.get_type() == "ATTITUDE":
                    latest_attitude = m.time_boot_ms
                elif m.get_type() == "STATUSTEXT" and "Failsafe activated" in m.text:
                    break
            else:
                continue
            break
        delay_s = (latest_attitude - t_last_setpoint) / 1000.0
        assert 1.0 - 0.01 <= delay_s <= 1.0 + 0.2, delay_s  # COM_OF_LOSS_T = 1 s
        hb = heartbeat(plant.api)
        assert hb.custom_mode == mode and hb.system_status == mavlink.MAV_STATE_CRITICAL


def param(client, name):
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    return client.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0)


def set_param(client, name, value, kind=mavlink.MAV_PARAM_TYPE_REAL32):
    if kind == mavlink.MAV_PARAM_TYPE_INT32:
        value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
    client.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, kind))
    return client.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3.0)


def test_parameters_are_listed_read_and_set(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        gcs = plant.gcs
        gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
        first = gcs.wait("PARAM_VALUE")
        names = {first.param_id}
        while len(names) < first.param_count:
            names.add(gcs.wait("PARAM_VALUE", 3.0).param_id)
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "MC_ROLLRATE_P", "SIM_MASS", "SIM_IXX",
                "SIM_KF", "SIM_T_TAU", "SIM_WIND_AMP"} <= names
        mass = param(gcs, "SIM_MASS")
        assert mass.param_value == pytest.approx(0.65) and mass.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", mass.param_index))
        assert gcs.wait("PARAM_VALUE").param_id == "SIM_MASS"
        assert set_param(gcs, "MC_ROLLRATE_P", 0.2).param_value == pytest.approx(0.2)
        refused = set_param(gcs, "MC_ROLLRATE_P", 99.0)
        assert refused.param_value == pytest.approx(0.2)  # the old value, as the echo of a refused set
        act = set_param(gcs, "COM_OBL_RC_ACT", 4, mavlink.MAV_PARAM_TYPE_INT32)
        assert act.param_type == mavlink.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 4
        hover = param(gcs, "MPC_THR_HOVER").param_value
        set_param(gcs, "SIM_MASS", 0.8)
        assert param(gcs, "MPC_THR_HOVER").param_value == pytest.approx(hover * 0.8 / 0.65, rel=1e-5)
        # An unknown name gets no PARAM_VALUE, as PX4 does (and a log line).
        gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32))
        gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
        assert not [m for m in gcs.collect(1.0) if m.get_type() == "PARAM_VALUE"]
        plant.stop()
        assert "unknown param: NO_SUCH_PARAM" in plant.log()


def rate_of(client, type_name, seconds=1.0):
    client.drain()
    msgs = client.collect(seconds)
    return sum(1 for m in msgs if m.get_type() == type_name) / seconds


def test_message_intervals_change_stop_and_restore(sitl_plant_factory):
    with sitl_plant_factory(profile="ideal", clock="realtime") as plant:  # exact rates (px4: test_plant_px4_profile)
        api = plant.api
        assert 80 <= rate_of(api, "ATTITUDE") <= 120  # PX4's onboard default, 100 Hz
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 250).result == 0
        assert 220 <= rate_of(api, "ATTITUDE") <= 280
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
        api.collect(0.1)
        assert rate_of(api, "ATTITUDE", 0.5) == 0
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0).result == 0
        assert 80 <= rate_of(api, "ATTITUDE") <= 120
        assert 10 <= rate_of(plant.gcs, "ATTITUDE") <= 20  # the GCS link's own default (15 Hz)


def test_timesync_and_stream_timestamps_are_simulated_time(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        att = api.wait("ATTITUDE")
        api.send(mavlink.MAVLink_timesync_message(0, 123456789))
        reply = api.wait("TIMESYNC")
        assert reply.ts1 == 123456789
        assert abs(reply.tc1 / 1e6 - att.time_boot_ms) < 500
        imu = api.wait("HIGHRES_IMU")
        assert imu.zacc == pytest.approx(-9.81, abs=1e-6) and abs(imu.xacc) < 1e-9  # resting: specific force up
        assert api.wait("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_land_then_auto_disarm(sitl_plant_factory):
    with sitl_plant_factory("--clock", "speedup:5", "--profile", "ideal") as plant:  # the true height, 0 on the ground
        plant.stream_attitude(250.0)
        plant.offboard_and_arm()
        plant.fly(1.0, thrust=0.45)  # up to about 2 m (2 s at 0.5 went to 10 m: 15 s of simulated descent)
        assert plant.api.command(mavlink.MAV_CMD_NAV_LAND).result == 0
        assert plant.api.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                              and m.landed_state == mavlink.MAV_LANDED_STATE_LANDING).landed_state
        touchdown = plant.api.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                                   and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, 60.0)
        assert touchdown
        hb = heartbeat(plant.api, lambda hb: not hb.base_mode & ARMED, timeout=15.0)
        assert hb.system_status == mavlink.MAV_STATE_UNINIT  # as PX4: disarmed in Land, arming would be refused
        assert plant.api.wait("LOCAL_POSITION_NED").z == pytest.approx(0.0, abs=1e-6)


def test_arming_without_take_off_disarms_after_the_preflight_timeout(sitl_plant_factory):
    with sitl_plant_factory("--set", "COM_DISARM_PRFLT=1", clock="realtime") as plant:
        assert plant.api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert heartbeat(plant.api, lambda hb: hb.base_mode & ARMED).base_mode & ARMED
        text = plant.gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "Disarmed" in m.text, 5.0).text
        assert "auto preflight disarming" in text
