"""Lockstep: time advances only when the API link has answered the latest state."""

from __future__ import annotations

import math
import time

import pytest

from mavtest.link import mavlink

pytestmark = pytest.mark.sitl


def scripted_flight(start_plant, *extra: str, seconds_sim: float = 3.0) -> list[tuple]:
    """Fly a fixed script in lockstep on the ideal profile (every ATTITUDE has its position):
    a climb with a rate law computed from the state received."""
    trail = []
    with start_plant("--clock", "lockstep", "--profile", "ideal", "--wind", "paper", "--set", "SIM_TURB_SIG=0.3",
                      "--set", "SIM_TURB_AXES=63", "--seed", "11", *extra) as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        armed_at = plant.offboard_and_arm(thrust=0.0)
        api.setpoint(armed_at, 0.42)  # answer the tick the plant armed at
        lpn = None
        while True:
            for m in api.recv(10.0):
                if m.get_type() == "LOCAL_POSITION_NED":
                    lpn = m
                elif m.get_type() == "ATTITUDE" and m.time_boot_ms > armed_at:
                    t = (m.time_boot_ms - armed_at) / 1000.0
                    thrust = 0.42 if t < 1.5 else 0.3
                    rates = (-2.0 * m.roll + 0.3 * math.sin(3.0 * t), -2.0 * m.pitch, -1.0 * m.yaw)
                    api.setpoint(m.time_boot_ms, thrust, rates)
                    if lpn is not None and lpn.time_boot_ms == m.time_boot_ms:
                        trail.append((t, m.roll, m.pitch, m.yaw, m.rollspeed, lpn.x, lpn.y, lpn.z, lpn.vz))
                    if t >= seconds_sim:
                        return trail


def test_same_inputs_and_seed_give_a_bit_identical_trajectory(sitl_plant_factory):
    first = scripted_flight(sitl_plant_factory)
    second = scripted_flight(sitl_plant_factory)
    assert len(first) >= 700  # 250 Hz for ~3 s
    assert first[-1][7] < -1.0  # it climbed (NED z is negative up)
    assert first == second


STATE_STREAMS = {"ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "ODOMETRY",
                 "HIGHRES_IMU", "VFR_HUD"}


def scripted_flight_px4(start_plant, *extra: str, seconds_sim: float = 2.0) -> list[tuple[str, str]]:
    """The same kind of script on the px4 profile: every state message the API link carried
    after arming, as (type, all fields with stamps counted from arming; floats as decoded
    from the bytes). The rate law uses the newest position."""
    sent = []
    with start_plant("--clock", "lockstep", "--profile", "px4", "--wind", "paper", "--seed", "11", *extra) as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        armed_at = plant.offboard_and_arm(thrust=0.0)
        api.setpoint(armed_at, 0.42)
        z = 0.0
        recording = False  # from the first state after arming on
        while True:
            for m in api.recv(10.0):
                t = m.get_type()
                recording = recording or (t == "ATTITUDE" and m.time_boot_ms > armed_at)
                if recording and t in STATE_STREAMS:
                    # Lockstep engages at a wall-clock-dependent instant: stamps count from arming.
                    fields = m.to_dict()
                    if "time_boot_ms" in fields:
                        fields["time_boot_ms"] -= armed_at
                    if "time_usec" in fields:
                        fields["time_usec"] -= armed_at * 1000
                    sent.append((t, repr(fields)))
                if t == "LOCAL_POSITION_NED":
                    z = m.z
                elif t == "ATTITUDE" and m.time_boot_ms > armed_at:
                    s = (m.time_boot_ms - armed_at) / 1000.0
                    api.setpoint(m.time_boot_ms, 0.42 + 0.05 * max(-1.0, min(1.0, z + 1.0)),
                                 (-2.0 * m.roll, -2.0 * m.pitch, -1.0 * m.yaw))
                    if s >= seconds_sim:
                        return sent


def test_px4_profile_in_lockstep_repeats_bit_for_bit(sitl_plant_factory):
    first = scripted_flight_px4(sitl_plant_factory)
    second = scripted_flight_px4(sitl_plant_factory)
    kinds = {t for t, _ in first}
    assert STATE_STREAMS <= kinds  # the estimate-carrying streams all came
    assert sum(t == "ATTITUDE" for t, _ in first) > 350  # ~220 Hz for 2 s, irregular
    assert first == second
    other = scripted_flight_px4(sitl_plant_factory, "--seed", "12", seconds_sim=0.5)  # other timing and error
    assert other != first[:len(other)]


def test_a_different_seed_gives_a_different_trajectory(sitl_plant_factory):
    first = scripted_flight(sitl_plant_factory, seconds_sim=1.0)
    assert first != scripted_flight(sitl_plant_factory, "--seed", "12", seconds_sim=1.0)


def test_lockstep_waits_for_the_answer_then_falls_back_to_realtime(sitl_plant_factory):
    with sitl_plant_factory("--clock", "lockstep", "--lockstep-timeout", "0.5") as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        plant.offboard_and_arm()
        answered = plant.fly(0.1, thrust=0.0)  # engage lockstep and run a few ticks
        att = api.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > answered.time_boot_ms)
        # Do not answer this tick: nothing newer may come until the timeout.
        waited_from = time.monotonic()
        nxt = api.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > att.time_boot_ms, 5.0)
        assert time.monotonic() - waited_from >= 0.45
        # Then it runs in realtime: about 250 states per second of wall time.
        t_wall = time.monotonic()
        later = api.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms >= nxt.time_boot_ms + 500, 5.0)
        assert 0.35 < time.monotonic() - t_wall < 0.8
        assert later.time_boot_ms > nxt.time_boot_ms
        plant.stop()
        assert "running in realtime" in plant.log()


def lossy_flight(start_plant, seconds_sim: float = 2.0) -> tuple[list[int], str]:
    """Lockstep with 20 % of the outgoing datagrams lost (SIM_FLT_LOSS set once armed): the
    ATTITUDE stamps that arrived, counted from arming, and the plant's log."""
    with start_plant("--clock", "lockstep", "--profile", "ideal", "--seed", "5") as plant:
        api = plant.api
        plant.stream_attitude(250.0)
        armed_at = plant.offboard_and_arm(thrust=0.0)
        api.send(mavlink.MAVLink_param_set_message(1, 1, b"SIM_FLT_LOSS", 0.2, mavlink.MAV_PARAM_TYPE_REAL32))
        api.setpoint(armed_at, 0.4)
        stamps = []
        while not stamps or stamps[-1] < seconds_sim * 1000:
            for m in api.recv(10.0):
                if m.get_type() == "ATTITUDE" and m.time_boot_ms > armed_at:
                    stamps.append(m.time_boot_ms - armed_at)
                    api.setpoint(m.time_boot_ms, 0.4)
        plant.stop()
        return stamps, plant.log()


def test_lockstep_with_injected_loss_never_waits_for_a_lost_tick_and_repeats(sitl_plant_factory):
    first, log = lossy_flight(sitl_plant_factory)
    after = log.split("param SIM_FLT_LOSS = 0.2", 1)[1]  # (arming itself may meet the harness's one timeout)
    assert "lockstep: no setpoint" not in after
    assert 0.1 < 1 - len(first) / 500 < 0.3  # 250 Hz for 2 s, a fifth lost
    second, _ = lossy_flight(sitl_plant_factory)
    assert first == second


def test_lockstep_with_answers_lost_on_the_way_in_does_not_wait_for_them(sitl_plant_factory):
    with sitl_plant_factory(profile="ideal", faults=["link=api,dir=in,loss=0.3,seed=2"]) as plant:
        api = plant.api
        api.wait("ATTITUDE")

        def command(*args: float) -> None:
            for _ in range(20):  # the command itself may be lost: ask again
                try:
                    assert api.command(*args, timeout=1.0).result == 0
                    return
                except AssertionError as exc:
                    if "no message matching" not in str(exc):
                        raise
            raise AssertionError(f"command {args} never acknowledged")

        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 4000)
        api.setpoint(api.last_attitude_ms, 0.0)
        command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        start = api.last_attitude_ms
        mark = len(plant.log())
        wall0 = time.monotonic()
        last = plant.fly(2.0, thrust=0.4)
        wall = time.monotonic() - wall0
        assert last.time_boot_ms - start >= 2000
        plant.stop()
        after = plant.log()[mark:]
    assert "lockstep: no setpoint" not in after, after
    assert wall < 30.0  # ~150 lost answers, each would have cost the 2 s timeout
