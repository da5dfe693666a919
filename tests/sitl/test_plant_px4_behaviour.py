"""sitl-plant behaves as the recorded PX4 on the wire: texts, forwarding, failsafe without RC, status,
takeoff, intervals, protocol version, missions, ACK latency and streamed parameter lists."""

from __future__ import annotations

import math
import struct
import time

import pytest

from mavtest.link import mavlink

pytestmark = pytest.mark.sitl

HOLD = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
ALTCTL, POSCTL, OFFBOARD = 2 << 16, 3 << 16, 6 << 16
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
UNINIT, STANDBY, ACTIVE, CRITICAL = (mavlink.MAV_STATE_UNINIT, mavlink.MAV_STATE_STANDBY, mavlink.MAV_STATE_ACTIVE,
                                     mavlink.MAV_STATE_CRITICAL)


def plant_heartbeat(client, pred=lambda hb: True, timeout=10.0):
    return client.wait(lambda m: m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
                       and pred(m), timeout)


def text(client, wanted: str, timeout: float = 10.0) -> str:
    return client.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == wanted, timeout).text


def texts_within(client, seconds: float) -> list[str]:
    return [m.text for m in client.collect(seconds) if m.get_type() == "STATUSTEXT"]


def test_statustext_goes_only_to_links_that_heard_a_gcs_heartbeat(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api, gcs = plant.api, plant.gcs
        api.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER)  # a companion is no GCS
        api.collect(0.2)
        assert api.command(mavlink.MAV_CMD_NAV_LAND).result == 0
        assert text(gcs, "Landing at current position")
        assert "Landing at current position" not in api.texts() + texts_within(api, 1.0)
        api.heartbeat()  # now the API client is a GCS too
        api.collect(0.2)
        assert api.command(mavlink.MAV_CMD_NAV_LAND).result == 0  # the text comes just before the ACK
        assert "Landing at current position" in api.texts()


def test_other_components_messages_are_forwarded_to_the_other_links_once_and_never_back(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api, gcs = plant.api, plant.gcs
        api.drain()
        gcs.drain()
        for _ in range(3):
            api.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER)
        # For the plant alone: handled, not forwarded. For another system: forwarded.
        api.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SIM_MASS", -1))
        api.send(mavlink.MAVLink_command_long_message(7, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0))
        on_gcs = gcs.collect(1.5)
        on_api = api.collect(0.5)
        companion_hb = [m for m in on_gcs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
        assert len(companion_hb) == 3 and companion_hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert [m.target_system for m in on_gcs if m.get_type() == "COMMAND_LONG"] == [7]
        assert not [m for m in on_gcs if m.get_type() == "PARAM_REQUEST_READ"]
        assert not [m for m in on_api if m.get_srcComponent() == 191]  # nothing comes back where it came from
        assert [m for m in on_api if m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent())
                == (255, 190)], "the GCS's own HEARTBEAT reaches the API link"


def stop_setpoints_after_climb(plant, seconds: float = 1.5, thrust: float = 0.42):
    plant.stream_attitude(250.0)
    plant.offboard_and_arm(thrust=0.0)
    return plant.fly(seconds, thrust=thrust)


@pytest.mark.parametrize("args, mode", [((), POSCTL),
                                        (("--set", "COM_OBL_RC_ACT=1", "--set", "NAV_RCL_ACT=3"), ALTCTL)])
def test_offboard_loss_without_rc_descends_in_place_then_disarms_back_into_offboard(sitl_plant_factory, args, mode):
    # The ideal profile reports the true position, so "in place" and "on the ground" are judged on it.
    with sitl_plant_factory("--clock", "speedup:4", "--profile", "ideal", *args) as plant:
        api, gcs = plant.api, plant.gcs
        stop_setpoints_after_climb(plant, thrust=0.36)
        hb = plant_heartbeat(api, lambda h: h.custom_mode != OFFBOARD, timeout=10.0)
        assert hb.custom_mode == mode and hb.base_mode & ARMED and hb.system_status == CRITICAL
        start = api.wait("LOCAL_POSITION_NED")
        assert start.z < -1.0  # still in the air
        a = api.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= start.time_boot_ms + 2500)
        b = api.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms >= a.time_boot_ms + 1000)
        rate = (b.z - a.z) / ((b.time_boot_ms - a.time_boot_ms) / 1000.0)
        assert b.z < -0.2 and rate == pytest.approx(0.7, abs=0.15)  # descending at MPC_LAND_SPEED
        texts = []
        while "Disarmed by landing" not in texts:
            texts += [m.text for m in gcs.recv(10.0) if m.get_type() == "STATUSTEXT"]
        assert texts[texts.index("Failsafe activated"):] == ["Failsafe activated", "Landing detected",
                                                             "Disarmed by landing"]
        api.drain()  # what queued while the GCS link was read
        ground = api.wait("LOCAL_POSITION_NED")
        assert abs(ground.z) < 0.05 and math.hypot(ground.x - start.x, ground.y - start.y) < 0.6  # in place
        hb = plant_heartbeat(api, lambda h: not h.base_mode & ARMED)
        assert hb.custom_mode == OFFBOARD and hb.system_status == UNINIT  # the intended mode, unarmable without setpoints


def test_the_offboard_failsafe_ends_when_the_setpoints_come_back(sitl_plant_factory):
    with sitl_plant_factory("--clock", "speedup:2") as plant:
        api = plant.api
        stop_setpoints_after_climb(plant, thrust=0.40)
        plant_heartbeat(api, lambda h: h.custom_mode == POSCTL)
        plant.fly(1.5, thrust=0.32)
        hb = plant_heartbeat(api, lambda h: h.custom_mode == OFFBOARD)
        assert hb.base_mode & ARMED and hb.system_status == ACTIVE


def test_offboard_loss_with_the_disarm_action_stops_the_motors(sitl_plant_factory):
    with sitl_plant_factory("--clock", "speedup:2", "--set", "COM_OBL_RC_ACT=7") as plant:
        stop_setpoints_after_climb(plant, seconds=0.5)
        hb = plant_heartbeat(plant.api, lambda h: not h.base_mode & ARMED)
        assert hb.custom_mode == OFFBOARD


def test_system_status_is_uninit_while_an_arming_check_fails(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        assert plant_heartbeat(api).system_status == STANDBY  # Hold, ready to arm
        for params, mode, status in (((1, 4, 6), LAND, UNINIT), ((1, 6, 0), OFFBOARD, UNINIT),
                                     ((1, 4, 2), TAKEOFF, STANDBY), ((1, 4, 3), HOLD, STANDBY)):
            assert api.command(mavlink.MAV_CMD_DO_SET_MODE, *params).result == 0
            assert plant_heartbeat(api, lambda h: h.custom_mode == mode).system_status == status
        # OFFBOARD with a setpoint stream can arm: STANDBY.
        assert api.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == 0
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            api.setpoint(0, 0.0)
            hb = [m for m in api.collect(0.05) if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
            if hb and hb[-1].system_status == STANDBY:
                break
        else:
            pytest.fail("OFFBOARD with setpoints never showed STANDBY")


def test_nav_takeoff_is_accepted_disarmed_and_the_climb_starts_when_armed(sitl_plant_factory):
    # The ideal profile reports the true altitude, so the climb is judged on it (the px4 profile's
    # estimate wanders by ~0.25 m).
    with sitl_plant_factory("--clock", "speedup:3", "--profile", "ideal") as plant:
        api, gcs = plant.api, plant.gcs
        assert api.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                           float("nan")).result == 0
        hb = plant_heartbeat(api, lambda h: h.custom_mode == TAKEOFF)
        assert not hb.base_mode & ARMED and hb.system_status == STANDBY
        assert api.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert text(gcs, "Using default takeoff altitude: 2.5 m")
        assert text(gcs, "Takeoff detected")
        hb = plant_heartbeat(api, lambda h: h.custom_mode == HOLD, timeout=20.0)
        assert hb.base_mode & ARMED
        assert api.wait("LOCAL_POSITION_NED").z == pytest.approx(-2.5, abs=0.25)


def test_get_message_interval_and_protocol_version_are_answered_before_their_ack(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        intervals = {}
        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 0):
            api.drain()
            ack = api.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mid)
            assert ack.result == 0
            replies = [m for m in api.seen if m.get_type() == "MESSAGE_INTERVAL" and m.message_id == mid]
            assert replies, "MESSAGE_INTERVAL comes before the ACK"
            intervals[mid] = replies[-1].interval_us
        assert intervals == {30: 10000, 24: 125000, 0: 1000000}  # PX4 streams GPS_RAW_INT at 8 Hz on the API link
        assert api.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 4000).result == 0
        assert api.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 30).result == 0
        assert [m.interval_us for m in api.seen if m.get_type() == "MESSAGE_INTERVAL"][-1] == 4000
        api.drain()
        assert api.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1).result == 0
        frames = [bytes(m.get_msgbuf()) for m in api.seen if m.get_type() == "UNKNOWN_300"]
        assert frames, "PROTOCOL_VERSION (not in pymavlink 2.4.50's dialect) arrives as message 300"
        frame = frames[-1]
        payload = frame[10:10 + frame[1]] + bytes(22)
        assert struct.unpack_from("<HHH", payload) == (200, 100, 200)
        crc = mavlink.x25crc(frame[1:10 + frame[1]] + bytes((217,))).crc
        assert struct.unpack_from("<H", frame, 10 + frame[1])[0] == crc  # PROTOCOL_VERSION's CRC extra


def test_mission_download_upload_read_back_and_clear(sitl_plant_factory):
    with sitl_plant_factory(clock="realtime") as plant:
        gcs = plant.gcs

        def mission(kind, timeout=3.0):
            return gcs.wait(lambda m: m.get_type() == kind and m.get_srcComponent() == 1, timeout)

        gcs.send(mavlink.MAVLink_mission_request_list_message(1, 0, 0))
        assert mission("MISSION_COUNT").count == 0
        gcs.send(mavlink.MAVLink_mission_ack_message(1, 0, 0, 0))
        items = [(47.3977 + i * 1e-4, 8.5456, 5.0 + i) for i in range(3)]
        gcs.send(mavlink.MAVLink_mission_count_message(1, 0, len(items), 0))
        for seq, (lat, lon, alt) in enumerate(items):
            req = mission("MISSION_REQUEST_INT")
            assert req.seq == seq
            gcs.send(mavlink.MAVLink_mission_item_int_message(
                1, 0, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                float("nan"), round(lat * 1e7), round(lon * 1e7), alt, 0))
        ack = mission("MISSION_ACK")
        assert (ack.type, ack.target_system, ack.target_component) == (mavlink.MAV_MISSION_ACCEPTED, 255, 190)
        gcs.send(mavlink.MAVLink_mission_request_list_message(1, 0, 0))
        assert mission("MISSION_COUNT").count == 3
        back = []
        for seq in range(3):
            gcs.send(mavlink.MAVLink_mission_request_int_message(1, 0, seq, 0))
            it = mission("MISSION_ITEM_INT")
            back.append((it.seq, it.x, it.y, it.z))
        gcs.send(mavlink.MAVLink_mission_ack_message(1, 0, 0, 0))
        assert back == [(i, round(lat * 1e7), round(lon * 1e7), alt) for i, (lat, lon, alt) in enumerate(items)]
        gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 0, 0))
        assert mission("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
        gcs.send(mavlink.MAVLink_mission_request_list_message(1, 0, 0))
        assert mission("MISSION_COUNT").count == 0
        # No ACK this time: PX4 gives up after 5 s with "Operation timeout".
        assert text(gcs, "Operation timeout", timeout=10.0)


def ack_latencies_in_lockstep(start_plant, n: int = 12) -> list[int]:
    """Simulated milliseconds from the tick a command was sent at to the tick its ACK came with."""
    with start_plant("--clock", "lockstep", "--seed", "5") as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        plant.offboard_and_arm(thrust=0.0)
        tick = api.next_tick()  # the plant waits for the answer to this tick
        out = []
        for i in range(n):
            cmd = mavlink.MAV_CMD_DO_SET_MODE if i % 2 else mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            params = (1, 6, 0) if i % 2 else (mavlink.MAVLINK_MSG_ID_ALTITUDE, 1e5)
            p7 = list(params) + [0.0] * (7 - len(params))
            api.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p7))  # handled at this tick
            api.setpoint(tick, 0.0)
            sent_at = tick
            acked = False
            while True:
                msgs = api.recv(5.0)
                assert msgs, "the plant went silent"
                ticks = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
                acked = acked or any(m.get_type() == "COMMAND_ACK" and m.command == cmd for m in msgs)
                if ticks:
                    tick = ticks[-1]
                # The ACK travels with its step's tick, unless something the plant forwards (a GCS
                # HEARTBEAT, at wall-clock times) flushed it ahead: then it is the next tick's.
                if acked and ticks:
                    out.append(tick - sent_at)
                    break
                if ticks:
                    api.setpoint(tick, 0.0)
        return out


def test_command_acks_come_2_to_18_ms_later_in_simulated_time_and_the_same_each_run(sitl_plant_factory):
    first = ack_latencies_in_lockstep(sitl_plant_factory)
    assert all(2 <= d <= 22 for d in first), first  # 2-18 ms, sent with the next 4 ms tick
    assert len(set(first)) > 1  # not one fixed delay
    assert ack_latencies_in_lockstep(sitl_plant_factory) == first


def test_the_parameter_list_is_streamed_over_many_steps_and_a_flood_of_requests_never_stalls_time(sitl_plant_factory):
    with sitl_plant_factory("--clock", "lockstep") as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        tick = plant.offboard_and_arm(thrust=0.0)
        api.send(mavlink.MAVLink_param_request_list_message(1, 1))
        api.setpoint(tick, 0.0)
        names, per_tick, ticks = set(), [], []
        while True:
            msgs = api.recv(5.0)
            params = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
            names |= {m.param_id for m in params}
            atts = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
            if params:
                per_tick.append(len(params))
                ticks.append(atts[-1] if atts else ticks[-1])
            if atts:
                api.setpoint(atts[-1], 0.0)
            if params and len(names) == params[0].param_count:
                break
        assert max(per_tick) <= 20 and ticks[-1] - ticks[0] >= 40  # a few per step, over tens of milliseconds
    with sitl_plant_factory(clock="realtime") as plant:
        api = plant.api
        t0 = api.wait("ATTITUDE").time_boot_ms
        wall0 = time.monotonic()
        for _ in range(2000):
            api.send(mavlink.MAVLink_param_request_list_message(1, 1))
        seen, count, newest = set(), None, t0
        while newest < t0 + 1000 or count is None or len(seen) < count:
            msgs = api.recv(5.0)
            assert msgs and time.monotonic() - wall0 < 10.0, "the plant stalled under the flood"
            newest = max([newest] + [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"])
            for m in msgs:
                if m.get_type() == "PARAM_VALUE":
                    seen.add(m.param_id)
                    count = m.param_count
        assert time.monotonic() - wall0 < 5.0  # a second of simulated time went by at its pace, the list complete
