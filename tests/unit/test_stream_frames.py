"""The streams packed from their wire values give the frames of their message objects, byte for byte.

:meth:`MessageFactory.frame` packs the streams sent every step from their field values in
wire order (:meth:`Encoder.pack_scalars`), without a message object. Its frames are checked
against :meth:`Encoder.pack` of two objects: :meth:`MessageFactory.build`'s (the same values
regrouped by :func:`message_from_wire`) and one built here by the messages' constructors,
argument by argument in their declared field order, independent of the wire order. Over
random states, truth and estimate samples, armed and disarmed, values out of range (NaN,
inf, huge), signed and unsigned, from random sequence numbers on.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from mavwire.codec import Encoder, InputStats, Message, mavlink
from mavwire.signing import EPOCH_UNIX_S, IFLAG_SIGNED, Signer
from sitl_plant import dynamics as dyn
from sitl_plant import frames
from sitl_plant.autopilot import IN_AIR, ON_GROUND, Autopilot, Setpoint
from sitl_plant.estimator import AttitudeEstimate, PositionEstimate
from sitl_plant.mavlink_io import DatagramDecoder
from sitl_plant.messages import (
    ALT0_M,
    DEFAULT_RATES_HZ,
    IDEAL_RATES_HZ,
    MAG_NED_GAUSS,
    STREAMS,
    UNKNOWN_HEADING,
    MessageFactory,
    _i16,
    _i32,
    _rotate_to_body,
    _u16,
)
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

KEY = bytes(range(32))
NOW = EPOCH_UNIX_S + 365 * 86400.0
FAST = (30, 31, 32, 33, 36, 74, 83, 105, 111, 132, 141, 245, 331)
"""The messages built as their wire values: every stream PX4 sends at 10 Hz or more."""
EXTREMES = (math.nan, math.inf, -math.inf, 1e40, -1e40, 1e12, -1e12, 4e9)


# The messages as their constructors take them, field by field in declared order. -----------
def _attitude(f: MessageFactory) -> Message:
    t_ms, (roll, pitch, yaw), _, (p, q, r) = f._reported_attitude()
    return mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r)


def _attitude_quaternion(f: MessageFactory) -> Message:
    t_ms, _, (qw, qx, qy, qz), (p, q, r) = f._reported_attitude()
    return mavlink.MAVLink_attitude_quaternion_message(t_ms, qw, qx, qy, qz, p, q, r, [0.0] * 4)


def _local_position_ned(f: MessageFactory) -> Message:
    t_ms, (x, y, z), (vx, vy, vz) = f._reported_position()
    return mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, vx, vy, vz)


def _global_position_int(f: MessageFactory) -> Message:
    t_ms, (n, e, d), (vn, ve, vd) = f._reported_position()
    lat, lon = f._lat_lon(n, e)
    home_d = f.ap.home_ned[2]
    return mavlink.MAVLink_global_position_int_message(
        t_ms, lat, lon, _i32((ALT0_M - d) * 1000.0), _i32((home_d - d) * 1000.0),
        _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), f._heading_cdeg())


def _attitude_target(f: MessageFactory) -> Message:
    ap = f.ap
    mask = ap.sp.type_mask if ap.nav_state == "OFFBOARD" and not ap.failsafe else 0
    r = ap.rates_sp_in_force
    return mavlink.MAVLink_attitude_target_message(
        f.time_boot_ms, mask, list(ap.q_sp_in_force), r[0], r[1], r[2], ap.thrust_in_force)


def _highres_imu(f: MessageFactory) -> Message:
    v = f.ap.vehicle
    a = v.accel_m_s2
    f_body = frames.flip_vector(_rotate_to_body(v.quaternion, (a[0], a[1], a[2] + v.params.gravity_m_s2)))
    gyro = frames.flip_vector(v.rates_rad_s) if f.att is None else f.att.rates_rad_s
    mag = _rotate_to_body(frames.flip_quaternion(v.quaternion), MAG_NED_GAUSS)
    alt = ALT0_M + v.position_m[2]
    pressure = 1013.25 * max(1.0 - 2.25577e-5 * alt, 0.0) ** 5.25588
    t_us = f.time_usec if f.att is None else f.att.t_ms * 1000
    return mavlink.MAVLink_highres_imu_message(
        t_us, f_body[0], f_body[1], f_body[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
        pressure, 0.0, alt, 20.0, 0x1FFF, 0)


def _altitude(f: MessageFactory) -> Message:
    z_true = f.ap.vehicle.position_m[2]
    if f.pos is not None:
        up, t_us, clearance = -f.pos.position_m[2], f.pos.t_ms * 1000, max(z_true, 0.0)
    else:
        up, t_us, clearance = z_true, f.time_usec, z_true
    return mavlink.MAVLink_altitude_message(t_us, ALT0_M + up, ALT0_M + up, up, up + f.ap.home_ned[2], math.nan,
                                            clearance)


def _vfr_hud(f: MessageFactory) -> Message:
    _, (_, _, d), (vn, ve, vd) = f._reported_position()
    throttle = _u16(100.0 * f.ap.thrust_in_force) if f.ap.armed else 0
    hdg = f._heading_cdeg()
    heading = hdg // 100 if hdg != UNKNOWN_HEADING else 0
    return mavlink.MAVLink_vfr_hud_message(math.nan, math.hypot(vn, ve), heading, throttle, ALT0_M - d, -vd)


def _odometry(f: MessageFactory) -> Message:
    t_ms, (x, y, z), (vx, vy, vz) = f._reported_position()
    _, _, q, (p, qr, r) = f._reported_attitude()
    pose_cov = [math.nan] * 21
    vel_cov = [math.nan] * 21
    for i, value in zip((0, 6, 11, 15, 18, 20), (0.04, 0.04, 0.07, 3.5e-4, 3.5e-4, 0.034)):
        pose_cov[i] = value
    for i, value in zip((0, 6, 11), (0.009, 0.009, 0.005)):
        vel_cov[i] = value
    return mavlink.MAVLink_odometry_message(
        t_ms * 1000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, x, y, z, list(q), vx, vy, vz, p,
        qr, r, pose_cov, vel_cov, 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)


def _timesync(f: MessageFactory) -> Message:
    return mavlink.MAVLink_timesync_message(0, f.time_usec * 1000)


def _servo_output_raw(f: MessageFactory) -> Message:
    v = f.ap.vehicle
    if f.ap.armed:
        w_max = v.params.omega_max_rad_s
        pwm = [_u16(1000.0 + 1000.0 * min(max(w / w_max, 0.0), 1.0)) for w in v.rotor_speeds_rad_s]
    else:
        pwm = [900] * 4
    return mavlink.MAVLink_servo_output_raw_message(f.time_usec % (1 << 32), 0, *pwm, *([900] * 4), *([900] * 8))


def _distance_sensor(f: MessageFactory) -> Message:
    height_cm = _u16(max(f.ap.vehicle.position_m[2], 0.0) * 100.0)
    return mavlink.MAVLink_distance_sensor_message(
        f.time_boot_ms % (1 << 32), 0, 10000, min(height_cm, 10000), mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
        mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0, 0.0, 0.0, [0.0] * 4, 0)


def _extended_sys_state(f: MessageFactory) -> Message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, f.ap.landed_state)


BY_CONSTRUCTOR: dict[int, Callable[[MessageFactory], Message]] = {
    30: _attitude, 31: _attitude_quaternion, 32: _local_position_ned, 33: _global_position_int, 36: _servo_output_raw,
    74: _vfr_hud, 83: _attitude_target, 105: _highres_imu, 111: _timesync, 132: _distance_sensor, 141: _altitude,
    245: _extended_sys_state, 331: _odometry,
}


# Random states. --------------------------------------------------------------------------
def _value(rng: np.random.Generator, scale: float, extreme: bool) -> float:
    """A value of about ``scale``; with ``extreme``, one time in four NaN, inf or huge."""
    if extreme and rng.random() < 0.25:
        return float(rng.choice(EXTREMES))
    return float(rng.normal(0.0, scale))


def _vec(rng: np.random.Generator, scale: float, extreme: bool) -> tuple[float, float, float]:
    return _value(rng, scale, extreme), _value(rng, scale, extreme), _value(rng, scale, extreme)


def _quat(rng: np.random.Generator, extreme: bool) -> tuple[float, float, float, float]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = (float(c) for c in q)
    if extreme and rng.random() < 0.25:
        x = float(rng.choice(EXTREMES))
    return w, x, y, z


def random_factory(rng: np.random.Generator, estimate: bool, armed: bool, extreme: bool) -> MessageFactory:
    """A factory at a random vehicle and autopilot state. ``extreme``: velocities, rates,
    attitudes, rotor speeds and accelerations may be NaN, inf or huge, positions huge (beyond
    float32's range too), times beyond 32 bits (the fields that derive from them saturate)."""
    params = ParamTable()
    v = Vehicle(params.vehicle(), dt_s=1e-3)
    pos_scale = float(rng.choice([50.0, 1e11, 1e39])) if extreme else 50.0
    v.x[dyn.X], v.x[dyn.Y], v.x[dyn.Z] = (float(rng.normal(0.0, pos_scale)) for _ in range(3))
    v.x[dyn.VX], v.x[dyn.VY], v.x[dyn.VZ] = _vec(rng, 10.0, extreme)
    v.x[dyn.QW], v.x[dyn.QX], v.x[dyn.QY], v.x[dyn.QZ] = _quat(rng, extreme)
    v.x[dyn.P], v.x[dyn.Q], v.x[dyn.R] = _vec(rng, 2.0, extreme)
    for w in (dyn.W1, dyn.W2, dyn.W3, dyn.W4):
        v.x[w] = abs(_value(rng, 300.0, extreme))
    v.accel_m_s2 = _vec(rng, 5.0, extreme)
    v.t_s = float(rng.uniform(0.0, 5e6 if extreme else 600.0))
    ap = Autopilot(params, v)
    ap.armed = armed
    ap.nav_state = str(rng.choice(["OFFBOARD", "AUTO_LOITER", "POSCTL"]))
    ap.failsafe = bool(rng.random() < 0.2)
    ap.sp = Setpoint(type_mask=int(rng.integers(0, 256)))
    ap.landed_state = int(rng.choice([ON_GROUND, IN_AIR]))
    ap.home_ned = _vec(rng, 10.0, False)
    ap.thrust_in_force = abs(_value(rng, 0.5, extreme))
    ap.rates_sp_in_force = _vec(rng, 1.0, extreme)
    ap.q_sp_in_force = _quat(rng, extreme)
    f = MessageFactory(ap, 1, lambda: (0, 0, 0, 0, 0))
    if estimate:
        t_ms = int(rng.integers(0, 1 << 34 if extreme else 1 << 20))
        f.att = AttitudeEstimate(t_ms, _vec(rng, 1.0, extreme), _quat(rng, extreme), _vec(rng, 2.0, extreme))
        f.pos = PositionEstimate(t_ms, _vec(rng, 50.0, False), _vec(rng, 10.0, extreme))
    return f


def _encoders(signed: bool, link_id: int, seq: int) -> list[Encoder]:
    """Three encoders as the plant's links have them, at sequence number ``seq``; signed, each
    with a signer of its own on the same key and clock (so they sign alike)."""
    encs = []
    for _ in range(3):
        enc = Encoder(1, 1, Signer(KEY, lambda: NOW) if signed else None, link_id, saturate=True)
        enc.mav.seq = seq
        encs.append(enc)
    return encs


def _by_constructor(enc: Encoder, f: MessageFactory, mid: int) -> bytes:
    return enc.pack(BY_CONSTRUCTOR[mid](f))


def _by_build(enc: Encoder, f: MessageFactory, mid: int) -> bytes:
    return enc.pack(f.build(mid))


def _fast(enc: Encoder, f: MessageFactory, mid: int) -> bytes:
    return f.frame(mid, enc)


def _outcome(pack: Callable[[Encoder, MessageFactory, int], bytes], enc: Encoder, f: MessageFactory,
             mid: int) -> bytes | type[BaseException]:
    """The frame, or the error's type (where a builder fails, every path must fail alike)."""
    try:
        return pack(enc, f, mid)
    except (ValueError, OverflowError) as exc:
        return type(exc)


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("estimate", [False, True])
@pytest.mark.parametrize("armed", [False, True])
@pytest.mark.parametrize("extreme", [False, True])
def test_fast_frames_equal_the_objects_frames(signed, estimate, armed, extreme):
    rng = np.random.default_rng([signed, estimate, armed, extreme])
    for _ in range(60):
        f = random_factory(rng, estimate, armed, extreme)
        fast, built, by_ctor = _encoders(signed, int(rng.integers(0, 256)), int(rng.integers(0, 256)))
        for mid in FAST:
            want = _outcome(_by_constructor, by_ctor, f, mid)
            assert _outcome(_by_build, built, f, mid) == want, STREAMS[mid]
            assert _outcome(_fast, fast, f, mid) == want, STREAMS[mid]
        assert fast.mav.seq == built.mav.seq == by_ctor.mav.seq


def test_fast_frames_decode_signed_in_sequence_across_the_wrap():
    """Signed frames of every fast stream, over 300 frames: accepted by a verifying decoder,
    with consecutive sequence numbers through 255 -> 0."""
    rng = np.random.default_rng(7)
    f = random_factory(rng, estimate=True, armed=True, extreme=False)
    enc = Encoder(1, 1, Signer(KEY, lambda: NOW), 3, saturate=True)
    enc.mav.seq = 200
    decoder = DatagramDecoder(InputStats(), Signer(KEY, lambda: NOW))
    seqs = []
    for i in range(300):
        mid = FAST[i % len(FAST)]
        frame = f.frame(mid, enc)
        assert frame[2] & IFLAG_SIGNED
        (msg,) = decoder.decode(frame)
        assert msg.get_msgId() == mid
        seqs.append(msg.get_seq())
    assert seqs == [(200 + i) & 0xFF for i in range(300)]
    assert decoder.stats.dropped == 0


def test_saturated_values_give_the_objects_frame():
    """Every packed value out of its type's range (arrays too): both paths clamp alike."""
    f = random_factory(np.random.default_rng(1), estimate=True, armed=True, extreme=False)
    f.att = AttitudeEstimate(1 << 40, (1.0, 2.0, 3.0), (1e40, -1e40, math.nan, math.inf), (1e40, 0.0, -1e40))
    f.pos = PositionEstimate(-5, (1.0, 2.0, -1e39), (1e40, math.nan, -math.inf))
    f.ap.q_sp_in_force = (1e40, -1e40, math.nan, 0.5)
    f.ap.sp = Setpoint(type_mask=300)
    f.ap.nav_state = "OFFBOARD"
    for mid in FAST:
        a, b = Encoder(1, 1, saturate=True), Encoder(1, 1, saturate=True)
        assert a.pack(BY_CONSTRUCTOR[mid](f)) == f.frame(mid, b), STREAMS[mid]


def test_every_stream_at_10_hz_or_more_is_a_fast_one():
    for rates in (*DEFAULT_RATES_HZ.values(), *IDEAL_RATES_HZ.values()):
        for mid, hz in rates.items():
            if hz >= 10.0:
                assert mid in FAST, STREAMS[mid]


@pytest.mark.parametrize("estimate", [False, True])
def test_a_diverged_state_still_sends_every_stream(estimate):
    """NaN attitude, infinite position: every message still packs (saturated), the heading is
    GLOBAL_POSITION_INT's "unknown" and the position's lat/lon 0, as no field can hold them."""
    f = random_factory(np.random.default_rng(7), estimate=estimate, armed=True, extreme=False)
    v = f.ap.vehicle
    v.x[dyn.X], v.x[dyn.Y] = math.inf, -math.inf
    v.x[dyn.QW], v.x[dyn.QX], v.x[dyn.QY], v.x[dyn.QZ] = (math.nan,) * 4
    if estimate:
        f.att = AttitudeEstimate(10, (math.nan, math.nan, math.nan), (math.nan,) * 4, (0.0, 0.0, 0.0))
        f.pos = PositionEstimate(10, (math.inf, math.nan, -1.0), (0.0, 0.0, 0.0))
    decoder = DatagramDecoder(InputStats())
    for mid in sorted(STREAMS):
        if not f.can_build(mid):
            continue
        (msg,) = decoder.decode(Encoder(1, 1, saturate=True).pack(f.build(mid)))
        assert msg.get_msgId() == mid
        if mid in FAST:
            assert f.frame(mid, Encoder(1, 1, saturate=True)) == Encoder(1, 1, saturate=True).pack(f.build(mid))
    gpi = f.build(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert (gpi.hdg, gpi.lat, gpi.lon) == (UNKNOWN_HEADING, 0, 0)
    assert f.build(mavlink.MAVLINK_MSG_ID_VFR_HUD).heading == 0
