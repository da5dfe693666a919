"""The px4 profile on the wire: PX4 SITL's timing, default streams and estimate, against
the recordings of real PX4 (reference-autopilots/px4-sih); the plant runs in process."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mavtest.inprocess import InProcessPlant, mavlink
from sitl_plant.estimator import Estimator
from sitl_plant.server import px4_seed_sequences
from tests.reference_stats import (
    PX4_SIH,
    STEPS_MS,
    error_stats,
    position_ages,
    recorded_altitude_error,
    recorded_position_ages,
    recorded_roughness,
    recorded_timing,
    roughness,
    stamp_ms,
    step_shares,
    stream_timing,
    tlog_sequence,
)

pytestmark = pytest.mark.sitl
needs_recordings = pytest.mark.skipif(not PX4_SIH.is_dir(), reason="reference recordings not available")
ATTITUDE, POSITION = mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SIH_REALTIME_FACTOR = 0.987
"""The recorded SIH's simulated seconds per wall second (29.856 s of time_boot_ms in 30.259 s)."""


@functools.cache
def streaming_at_250_hz(seed: int) -> InProcessPlant:
    """30 s of a plant asked for ATTITUDE and LOCAL_POSITION_NED at 250 Hz, run once per seed and
    shared by the tests that compare it with each recording (which only read it)."""
    p = InProcessPlant(seed=seed)
    p.request(ATTITUDE, 250.0)
    p.request(POSITION, 250.0)
    p.run(30.0)
    return p


@needs_recordings
@pytest.mark.parametrize("name", ["paper-z-step", "paper-roll-step"])
def test_asked_for_250_hz_the_plant_delivers_like_the_recorded_px4(name):
    ref = recorded_timing(name, "requested")
    p = streaming_at_250_hz(seed=5)
    got = stream_timing(p.stamps("ATTITUDE", after_ms=100), p.stamps("LOCAL_POSITION_NED", after_ms=100))
    assert got.attitude_hz == pytest.approx(ref.attitude_hz, rel=0.05), (got, ref)
    assert got.position_hz == pytest.approx(ref.position_hz, rel=0.05), (got, ref)
    for step in STEPS_MS:
        assert abs(got.step_share[step] - ref.step_share[step]) < 0.05, (step, got, ref)
    assert abs(got.same_stamp_share - ref.same_stamp_share) < 0.05, (got, ref)
    ages = position_ages([(m.get_type(), m.time_boot_ms) for m in p.messages
                          if m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED") and m.time_boot_ms >= 100])
    ref_ages = recorded_position_ages(name)
    for age in (0, 4, 8):
        assert abs(ages.get(age, 0.0) - ref_ages.get(age, 0.0)) < 0.05, (age, ages, ref_ages)


@needs_recordings
def test_the_other_state_streams_have_the_recorded_jitter():
    """With the companion's rates in force, at PX4's defaults for the rest: 50 Hz
    ATTITUDE_QUATERNION and HIGHRES_IMU, 30 Hz ODOMETRY, 50 Hz GLOBAL_POSITION_INT."""
    kinds = ("ATTITUDE_QUATERNION", "HIGHRES_IMU", "ODOMETRY", "GLOBAL_POSITION_INT")
    rec = tlog_sequence(PX4_SIH / "paper-z-step-autopilot-to-companion.tlog", "requested", kinds)
    p = InProcessPlant(seed=10)
    p.request(ATTITUDE, 250.0)
    p.request(POSITION, 250.0)
    p.run(30.0)
    for kind in kinds:
        ref = step_shares([t for k, t in rec if k == kind])
        got = step_shares([stamp_ms(m) for m in p.messages if m.get_type() == kind and stamp_ms(m) >= 100])
        for step in set(ref) | set(got):
            assert abs(got.get(step, 0.0) - ref.get(step, 0.0)) < 0.05, (kind, step, got, ref)


@needs_recordings
def test_at_its_default_rates_the_plant_delivers_like_the_recorded_px4():
    ref = recorded_timing("paper-z-step", "default")
    p = InProcessPlant(seed=6)
    p.run(30.0)
    got = stream_timing(p.stamps("ATTITUDE"), p.stamps("LOCAL_POSITION_NED"))
    assert got.attitude_hz == pytest.approx(ref.attitude_hz, rel=0.05), (got, ref)
    assert got.position_hz == pytest.approx(ref.position_hz, rel=0.05), (got, ref)
    for step in STEPS_MS:
        assert abs(got.step_share[step] - ref.step_share[step]) < 0.05, (step, got, ref)


@needs_recordings
def test_a_flight_like_the_recorded_one_has_its_whole_file_statistics():
    """The altitude-step tlog as a whole: 1.9 s at PX4's defaults, then 250 Hz asked for
    (the figures of about 211 Hz and 118 Hz quoted for it mix both)."""
    ref_seq = tlog_sequence(PX4_SIH / "paper-z-step-autopilot-to-companion.tlog", "all")
    ref = stream_timing([t for k, t in ref_seq if k == "ATTITUDE"], [t for k, t in ref_seq if k == "LOCAL_POSITION_NED"])
    p = InProcessPlant(seed=9)
    p.request(ATTITUDE, 250.0, at_ms=1900)
    p.request(POSITION, 250.0, at_ms=1900)
    p.run(30.0)
    got = stream_timing(p.stamps("ATTITUDE"), p.stamps("LOCAL_POSITION_NED"))
    assert got.attitude_hz == pytest.approx(ref.attitude_hz, rel=0.05), (got, ref)
    assert got.position_hz == pytest.approx(ref.position_hz, rel=0.05), (got, ref)
    for step in STEPS_MS:
        assert abs(got.step_share[step] - ref.step_share[step]) < 0.05, (step, got, ref)
    assert abs(got.same_stamp_share - ref.same_stamp_share) < 0.05, (got, ref)


@needs_recordings
def test_px4s_default_streams_come_at_its_rates_with_plausible_content():
    """The default-rate part of the probe: each stream PX4 sent on each link comes at PX4's
    rate (probe.json, per wall second of an SIH running 1.3 % slow), or is listed in
    docs/protocol.md as not sent."""
    probe = json.loads((PX4_SIH / "probe.json").read_text())["default_rates_hz"]
    doc = (Path(__file__).parents[2] / "docs" / "protocol.md").read_text()
    p = InProcessPlant(gcs=True, seed=7)
    p.run(40.0)
    for link, msgs in (("api", p.messages), ("gcs", p.gcs_messages)):
        counts: dict[str, int] = {}
        for m in msgs:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        for name, wall_hz in probe[link].items():
            if "@" in name:
                continue  # another component's heartbeat, forwarded: protocol, not streams
            if name not in counts:
                assert name in doc, f"{link}: {name} is neither sent nor listed as a difference"
                continue
            hz, want = counts[name] / 40.0, wall_hz / SIH_REALTIME_FACTOR
            assert abs(hz - want) <= max(0.1 * want, 0.15), (link, name, hz, want)
    msgs = p.messages
    last = {m.get_type(): m for m in msgs}
    gps, hud, bat, odo = last["GPS_RAW_INT"], last["VFR_HUD"], last["BATTERY_STATUS"], last["ODOMETRY"]
    assert gps.fix_type == 3 and abs(gps.lat - 473977420) < 100 and gps.satellites_visible > 5
    assert 489.0 < hud.alt < 490.5 and hud.throttle == 0 and math.isnan(hud.airspeed)
    assert bat.voltages[0] == 16200 and bat.battery_remaining == 100
    assert odo.frame_id == mavlink.MAV_FRAME_LOCAL_NED and abs(odo.z) < 1.0
    assert last["SERVO_OUTPUT_RAW"].servo1_raw == 900  # disarmed
    assert last["DISTANCE_SENSOR"].current_distance == 0  # on the ground
    assert last["TIMESYNC"].tc1 == 0 and last["TIMESYNC"].ts1 > 0


def test_the_reported_state_is_an_estimate_with_the_recorded_error():
    """Take off and hover in Hold: LOCAL_POSITION_NED (and ATTITUDE) minus the truth of the
    same instant is, sample by sample, the error of the plant's estimator; that process, run on for 900 s in
    the air, has the recorded statistics. (A hover short enough for a test pins the mean of a
    drift this slow only to about +-0.07 m, so the statistics are taken on the long run.)"""
    seed = 8
    p = InProcessPlant(seed=seed)
    p.request(ATTITUDE, 250.0)  # the truth is sampled at each API tick: make them dense
    p.request(POSITION, 250.0)
    p.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    p.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    p.run(30.0)
    truth = {s["t_boot_ms"]: s for s in p.truth}
    wire = {m.time_boot_ms: -m.z - truth[m.time_boot_ms]["position_m"][2] for m in p.messages
            if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms in truth}
    assert len(wire) > 1500 and max(truth[t]["position_m"][2] for t in wire) > 2.0  # 30 s matched to truth; it flew

    roll_wire = {m.time_boot_ms: m.roll - truth[m.time_boot_ms]["euler_rad"][0] for m in p.messages
                 if m.get_type() == "ATTITUDE" and m.time_boot_ms in truth}  # roll: the same in both frames

    # The same estimator, fed the same samples: its error is what the wire carried.
    est = Estimator(np.random.default_rng(px4_seed_sequences(seed, 1)[0]))
    replay, roll_replay = {}, {}
    landed = True
    end_ms = max(max(wire), max(roll_wire)) + 4
    for t in range(0, end_ms, 4):
        if t in truth:
            landed = not truth[t]["armed"] or truth[t]["position_m"][2] < 0.05
        roll_replay[t] = est.attitude(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).euler_rad[0]
        if t % 8 == 0:
            replay[t] = -est.position(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), landed).position_m[2]
    diffs = [abs(e - replay[t]) for t, e in wire.items() if t >= 5000]
    assert max(diffs) < 2e-3, max(diffs)  # float32 on the wire, the landing detector's few ms
    assert max(abs(e - roll_replay[t]) for t, e in roll_wire.items()) < 1e-5  # float32 of the angle
    assert np.std(list(wire.values())) > 0.05 and np.std(list(roll_wire.values())) > 0.002  # not the truth

    if PX4_SIH.is_dir():
        err, vz_err, roll_err = [], [], []
        for t in range(end_ms, end_ms + 900_000, 4):
            roll = est.attitude(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).euler_rad[0]
            if t % 8 == 0:
                pos = est.position(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)
                err.append(-pos.position_m[2])
                vz_err.append(-pos.velocity_m_s[2])
                roll_err.append(roll)
        got, ref = error_stats(err, 0.008), recorded_altitude_error()
        for f in ("mean", "std", "corr_s"):
            assert getattr(ref, f) / 1.5 <= getattr(got, f) <= getattr(ref, f) * 1.5, (f, got, ref)
        rough, ref_rough = roughness(err, vz_err, roll_err, 0.008), recorded_roughness()
        pairs = [*zip(rough.alt_sf_m.values(), ref_rough.alt_sf_m.values()),
                 (rough.vz_diff_std_m_s, ref_rough.vz_diff_std_m_s),
                 *zip(rough.roll_sf_rad.values(), ref_rough.roll_sf_rad.values())]
        assert all(r / 1.3 <= g <= r * 1.3 for g, r in pairs), (rough, ref_rough)


def test_the_ideal_profile_reports_the_truth_on_an_exact_grid():
    p = InProcessPlant(seed=8, profile="ideal")
    p.request(ATTITUDE, 250.0)
    p.request(POSITION, 250.0)
    p.run(3.0)
    att, pos = p.stamps("ATTITUDE", after_ms=20), p.stamps("LOCAL_POSITION_NED", after_ms=20)
    assert set(np.diff(att)) == {4} and att == pos
    assert all(m.z == 0.0 for m in p.messages if m.get_type() == "LOCAL_POSITION_NED")
    assert "ODOMETRY" not in {m.get_type() for m in p.messages}
