"""The messages the emulated autopilot sends, built from the vehicle and autopilot state.

Codec layer: builds pymavlink message objects, opens no sockets. Values are
converted once from the paper's frame to NED/FRD (:mod:`sitl_plant.frames`).
The vehicle sits at PX4 SIH's default origin (47.397742 N, 8.545594 E,
489.4 m AMSL); global positions use a flat-earth offset from it.

The streams sent at 10 Hz or more are built as their field values in wire order
(the ``*_fields`` methods): :meth:`MessageFactory.frame` packs them without a
message object, :meth:`MessageFactory.build` makes the object of the same values.
"""

from __future__ import annotations

import functools
import math
import platform
import re
import struct
from collections.abc import Callable

from mavwire.codec import Encoder, mavlink, message_from_wire
from mavwire.codec import Message as MAVLinkMessage
from sitl_plant import frames
from sitl_plant.autopilot import Autopilot
from sitl_plant.estimator import AttitudeEstimate, PositionEstimate

LAT0_DEG, LON0_DEG, ALT0_M = 47.397742, 8.545594, 489.4
EARTH_RADIUS_M = 6378137.0
MAG_NED_GAUSS = (0.21, 0.015, 0.43)

# Streamable messages: id -> name. HEARTBEAT is fixed at 1 Hz.
STREAMS: dict[int, str] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: "ATTITUDE_TARGET",
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "HIGHRES_IMU",
    mavlink.MAVLINK_MSG_ID_ALTITUDE: "ALTITUDE",
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    mavlink.MAVLINK_MSG_ID_ODOMETRY: "ODOMETRY",
    mavlink.MAVLINK_MSG_ID_TIMESYNC: "TIMESYNC",
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "SERVO_OUTPUT_RAW",
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: "DISTANCE_SENSOR",
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: "ESTIMATOR_STATUS",
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: "SYSTEM_TIME",
    mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE: "SCALED_PRESSURE",
    mavlink.MAVLINK_MSG_ID_VIBRATION: "VIBRATION",
    mavlink.MAVLINK_MSG_ID_PING: "PING",
}
# PX4's default rates [Hz] per link mode, as PX4 SITL sends them (probe.json of
# reference-autopilots/px4-sih: the onboard API link and the GCS link, whose SITL start
# script raises several streams to 50 Hz). Measured rates there are per wall second,
# 1.3 % below these because SIH ran that much slower than real time.
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "onboard": {1: 5.0, 24: 8.0, 29: 1.0, 2: 1.0, 30: 100.0, 31: 50.0, 32: 30.0, 33: 50.0, 36: 10.0, 74: 10.0,
                83: 10.0, 105: 50.0, 111: 10.0, 132: 10.0, 141: 10.0, 147: 0.5, 230: 1.0, 241: 0.5, 242: 0.5,
                245: 5.0, 331: 30.0, 4: 1.0},
    "normal": {1: 1.0, 24: 5.0, 29: 1.0, 30: 50.0, 31: 50.0, 32: 50.0, 33: 50.0, 36: 50.0, 74: 4.0, 83: 50.0,
               132: 0.5, 141: 1.0, 147: 0.5, 230: 0.5, 241: 0.1, 242: 0.5, 245: 1.0, 4: 0.1},
}
IDEAL_RATES_HZ: dict[str, dict[int, float]] = {
    "onboard": {1: 5.0, 30: 100.0, 31: 50.0, 32: 30.0, 33: 50.0, 83: 10.0, 105: 50.0, 141: 10.0, 242: 0.5, 245: 5.0},
    "normal": {1: 1.0, 30: 15.0, 31: 10.0, 32: 1.0, 33: 5.0, 83: 2.0, 141: 1.0, 242: 0.5, 245: 1.0},
}
"""The ideal profile's default streams (PX4's stream set of mavlink_main.cpp without the
SITL start script's additions, and only the messages the companion and tools need)."""
# Requestable once (REQUEST_MESSAGE) besides the streams.
REQUEST_ONLY = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}

# AUTOPILOT_VERSION capabilities: PX4's (59647 in the recording) less MAVLink FTP, which the plant lacks.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
FLIGHT_SW_VERSION = (1 << 24) | (17 << 16) | (0 << 8) | 0  # v1.17.0 development: PX4 main of mid 2025, as recorded
BOARD_VERSION = 1  # PX4 SITL's
# SYS_STATUS sensor bits: gyro, accel, mag, baro, GPS, angular rate and attitude control,
# z/xy position control, motor outputs, AHRS, pre-arm check.
SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x8000 | 0x200000
PREARM_CHECK = 0x10000000


UNKNOWN_HEADING = 0xFFFF
"""GLOBAL_POSITION_INT.hdg of a heading that is not known (UINT16_MAX)."""

SIM_EPOCH_UNIX_US = 1_767_225_600_000_000
"""SYSTEM_TIME's Unix time at boot: 2026-01-01T00:00:00Z [us]."""

ODOMETRY_POSE_COVARIANCE = tuple(
    {0: 0.04, 6: 0.04, 11: 0.07, 15: 3.5e-4, 18: 3.5e-4, 20: 0.034}.get(i, math.nan) for i in range(21))
"""ODOMETRY's pose covariance, the upper triangle (row-major) of x, y, z, roll, pitch, yaw
[m^2, rad^2]: the variances on its diagonal, NaN (unknown) elsewhere."""
ODOMETRY_VELOCITY_COVARIANCE = tuple({0: 0.009, 6: 0.009, 11: 0.005}.get(i, math.nan) for i in range(21))
"""ODOMETRY's velocity covariance [m^2/s^2]: the linear velocities' variances, NaN elsewhere."""

_PWM_IDLE_8 = (900,) * 8
WireFields = tuple[float, ...]
"""A message's field values in wire order, arrays flattened (see :func:`mavwire.codec.message_from_wire`)."""


def _i16(x: float) -> int:
    """``x`` rounded and clamped to int16 (a field of that type never raises)."""
    return max(-32768, min(32767, round(x))) if math.isfinite(x) else 0


def _u16(x: float) -> int:
    """``x`` rounded and clamped to uint16."""
    return max(0, min(65535, round(x))) if math.isfinite(x) else 0


def _i32(x: float) -> int:
    """``x`` rounded and clamped to int32."""
    return max(-(1 << 31), min((1 << 31) - 1, round(x))) if math.isfinite(x) else 0


def _ned(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return frames.flip_vector(v)


def _rotate_to_body(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """World vector ``v`` in the body frame of attitude ``q`` (body-to-world)."""
    w, x, y, z = q
    # R^T v with R the rotation of q.
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return (r00 * v[0] + r10 * v[1] + r20 * v[2], r01 * v[0] + r11 * v[1] + r21 * v[2], r02 * v[0] + r12 * v[1] + r22 * v[2])


class MessageFactory:
    """Builds each outgoing message of the autopilot ``ap`` at the current simulated time.

    With ``att`` and ``pos`` unset (the ideal profile) the state messages carry the
    truth of this instant. Set (the px4 profile), ATTITUDE, ATTITUDE_QUATERNION,
    HIGHRES_IMU's gyro, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ODOMETRY, ALTITUDE and
    VFR_HUD carry these estimate samples, stamped with the sample's time.
    """

    def __init__(self, ap: Autopilot, sysid: int, stats: Callable[[], tuple[int, int, int, int, int]]) -> None:
        self.ap = ap
        self.sysid = sysid
        self._stats = stats
        self.att: AttitudeEstimate | None = None
        """The attitude sample to report (None: the truth now)."""
        self.pos: PositionEstimate | None = None
        """The position sample to report (None: the truth now)."""
        self._ping_seq = 0
        self._wire: dict[int, tuple[type[MAVLinkMessage], Callable[[], WireFields]]] = {
            30: (mavlink.MAVLink_attitude_message, self.attitude_fields),
            31: (mavlink.MAVLink_attitude_quaternion_message, self.attitude_quaternion_fields),
            32: (mavlink.MAVLink_local_position_ned_message, self.local_position_ned_fields),
            33: (mavlink.MAVLink_global_position_int_message, self.global_position_int_fields),
            36: (mavlink.MAVLink_servo_output_raw_message, self.servo_output_raw_fields),
            74: (mavlink.MAVLink_vfr_hud_message, self.vfr_hud_fields),
            83: (mavlink.MAVLink_attitude_target_message, self.attitude_target_fields),
            105: (mavlink.MAVLink_highres_imu_message, self.highres_imu_fields),
            111: (mavlink.MAVLink_timesync_message, self.timesync_fields),
            132: (mavlink.MAVLink_distance_sensor_message, self.distance_sensor_fields),
            141: (mavlink.MAVLink_altitude_message, self.altitude_fields),
            245: (mavlink.MAVLink_extended_sys_state_message, self.extended_sys_state_fields),
            331: (mavlink.MAVLink_odometry_message, self.odometry_fields),
        }
        """The messages built as their wire values: id -> (message class, fields builder)."""
        self._builders: dict[int, Callable[[], MAVLinkMessage]] = {
            1: self.sys_status, 242: self.home_position, 148: self.autopilot_version, 24: self.gps_raw_int,
            147: self.battery_status, 230: self.estimator_status, 2: self.system_time, 29: self.scaled_pressure,
            241: self.vibration, 4: self.ping,
        }
        for mid in self._wire:
            self._builders[mid] = functools.partial(self._from_wire, mid)

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int) -> MAVLinkMessage:
        """Message ``msg_id`` of this instant as an object (requests, anything but the streams)."""
        return self._builders[msg_id]()

    def frame(self, msg_id: int, encoder: Encoder) -> bytes:
        """Message ``msg_id`` of this instant packed by ``encoder`` (with its next sequence number):
        the frame of ``encoder.pack(self.build(msg_id))``, without the object where the message
        is built as its wire values (the streams sent every step)."""
        wire = self._wire.get(msg_id)
        if wire is None:
            return encoder.pack(self._builders[msg_id]())
        return encoder.pack_scalars(wire[0], *wire[1]())

    def _from_wire(self, msg_id: int) -> MAVLinkMessage:
        cls, fields = self._wire[msg_id]
        return message_from_wire(cls, fields())

    # Time ---------------------------------------------------------------------
    @property
    def time_boot_ms(self) -> int:
        return round(self.ap.vehicle.t_s * 1000.0)

    @property
    def time_usec(self) -> int:
        return round(self.ap.vehicle.t_s * 1e6)

    # What is reported ---------------------------------------------------------
    def _reported_position(self) -> tuple[int, tuple[float, float, float], tuple[float, float, float]]:
        """Stamp [ms], NED position [m] and velocity [m/s] to report (estimate or truth)."""
        if self.pos is not None:
            return self.pos.t_ms, self.pos.position_m, self.pos.velocity_m_s
        v = self.ap.vehicle
        return self.time_boot_ms, _ned(v.position_m), _ned(v.velocity_m_s)

    def _reported_attitude(self) -> tuple[int, tuple[float, float, float], tuple[float, float, float, float],
                                          tuple[float, float, float]]:
        """Stamp [ms], NED Euler angles [rad], quaternion and FRD rates [rad/s] to report."""
        if self.att is not None:
            a = self.att
            return a.t_ms, a.euler_rad, a.q, a.rates_rad_s
        v = self.ap.vehicle
        return (self.time_boot_ms, frames.flip_euler(v.euler_rad), frames.flip_quaternion(v.quaternion),
                _ned(v.rates_rad_s))

    # Messages -----------------------------------------------------------------
    def heartbeat(self) -> MAVLinkMessage:
        ap = self.ap
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ap.base_mode, ap.custom_mode, ap.system_status, 3)

    def attitude_fields(self) -> tuple[int, float, float, float, float, float, float]:
        """ATTITUDE's fields in wire order: time_boot_ms [ms], roll, pitch, yaw [rad], their rates [rad/s]."""
        if self.att is not None:
            a = self.att
            return (a.t_ms, *a.euler_rad, *a.rates_rad_s)
        v = self.ap.vehicle
        roll, pitch, yaw = frames.flip_euler(v.euler_rad)
        p, q, r = _ned(v.rates_rad_s)
        return self.time_boot_ms, roll, pitch, yaw, p, q, r

    def attitude_quaternion_fields(self) -> WireFields:
        """ATTITUDE_QUATERNION in wire order: time_boot_ms [ms], q1..q4 (w, x, y, z), the FRD rates
        [rad/s], repr_offset_q[4] (zeros: none)."""
        if self.att is not None:
            a = self.att
            return (a.t_ms, *a.q, *a.rates_rad_s, 0.0, 0.0, 0.0, 0.0)
        v = self.ap.vehicle
        return (self.time_boot_ms, *frames.flip_quaternion(v.quaternion), *_ned(v.rates_rad_s), 0.0, 0.0, 0.0, 0.0)

    def local_position_ned_fields(self) -> tuple[int, float, float, float, float, float, float]:
        """LOCAL_POSITION_NED's fields in wire order: time_boot_ms [ms], x, y, z [m], vx, vy, vz [m/s]."""
        if self.pos is not None:
            return (self.pos.t_ms, *self.pos.position_m, *self.pos.velocity_m_s)
        v = self.ap.vehicle
        x, y, z = _ned(v.position_m)
        vx, vy, vz = _ned(v.velocity_m_s)
        return self.time_boot_ms, x, y, z, vx, vy, vz

    def _lat_lon(self, north: float, east: float) -> tuple[int, int]:
        """Latitude and longitude [degE7] of a NED position [m] from the origin, clamped to int32
        (0 for a position that is not finite: a diverged simulation still sends its streams)."""
        lat = LAT0_DEG + math.degrees(north / EARTH_RADIUS_M)
        lon = LON0_DEG + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(LAT0_DEG))))
        return _i32(lat * 1e7), _i32(lon * 1e7)

    def _heading_cdeg(self) -> int:
        """The reported heading [cdeg, 0..35999]; UINT16_MAX, MAVLink's "unknown", when the yaw is
        not finite (as PX4 fills GLOBAL_POSITION_INT.hdg)."""
        yaw = self._reported_attitude()[1][2]
        if not math.isfinite(yaw):
            return UNKNOWN_HEADING
        return round(math.degrees(yaw) % 360.0 * 100.0) % 36000

    def global_position_int_fields(self) -> WireFields:
        """GLOBAL_POSITION_INT in wire order: time_boot_ms [ms], lat, lon [degE7], alt (AMSL),
        relative_alt [mm], vx, vy, vz [cm/s], hdg [cdeg]."""
        if self.pos is not None:
            t_ms, (n, e, d), (vn, ve, vd) = self._reported_position()
            lat, lon = self._lat_lon(n, e)
            home_d = self.ap.home_ned[2]
            return (t_ms, lat, lon, _i32((ALT0_M - d) * 1000.0), _i32((home_d - d) * 1000.0),
                    _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), self._heading_cdeg())
        v = self.ap.vehicle
        n, e, d = _ned(v.position_m)
        vn, ve, vd = _ned(v.velocity_m_s)
        lat, lon = self._lat_lon(n, e)
        home_d = self.ap.home_ned[2]
        return (self.time_boot_ms, lat, lon, _i32((ALT0_M - d) * 1000.0), _i32((home_d - d) * 1000.0),
                _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), self._heading_cdeg())

    def attitude_target_fields(self) -> WireFields:
        """ATTITUDE_TARGET in wire order: time_boot_ms [ms], q[4] (w, x, y, z), the body rates
        [rad/s], thrust (0..1), type_mask (the setpoint's in OFFBOARD, else 0)."""
        ap = self.ap
        mask = ap.sp.type_mask if ap.nav_state == "OFFBOARD" and not ap.failsafe else 0
        return (self.time_boot_ms, *ap.q_sp_in_force, *ap.rates_sp_in_force, ap.thrust_in_force, mask)

    def highres_imu_fields(self) -> WireFields:
        """HIGHRES_IMU in wire order: time_usec [us], specific force [m/s^2] and rates [rad/s] (FRD),
        magnetic field [gauss], abs_pressure, diff_pressure [hPa], pressure_alt [m], temperature
        [degC], fields_updated, id."""
        v = self.ap.vehicle
        g = v.params.gravity_m_s2
        a = v.accel_m_s2
        f_body = frames.flip_vector(_rotate_to_body(v.quaternion, (a[0], a[1], a[2] + g)))
        gyro = _ned(v.rates_rad_s) if self.att is None else self.att.rates_rad_s
        q_ned = frames.flip_quaternion(v.quaternion)
        mag = _rotate_to_body(q_ned, MAG_NED_GAUSS)
        alt = ALT0_M + v.position_m[2]
        pressure = 1013.25 * max(1.0 - 2.25577e-5 * alt, 0.0) ** 5.25588
        t_us = self.time_usec if self.att is None else self.att.t_ms * 1000
        return (t_us, f_body[0], f_body[1], f_body[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
                pressure, 0.0, alt, 20.0, 0x1FFF, 0)

    def altitude_fields(self) -> WireFields:
        """ALTITUDE in wire order: time_usec [us], altitude monotonic, AMSL, local, relative,
        terrain (NaN: unknown) and bottom clearance [m]."""
        if self.pos is not None:
            up = -self.pos.position_m[2]
            rel = up + self.ap.home_ned[2]
            clearance = max(self.ap.vehicle.position_m[2], 0.0)
            return (self.pos.t_ms * 1000, ALT0_M + up, ALT0_M + up, up, rel, math.nan, clearance)
        z = self.ap.vehicle.position_m[2]
        rel = z + self.ap.home_ned[2]
        return (self.time_usec, ALT0_M + z, ALT0_M + z, z, rel, math.nan, z)

    # The rest of PX4's default streams (px4 profile; requestable in both) ------------
    def gps_raw_int(self) -> MAVLinkMessage:
        """The GNSS receiver: the true position (SIH's GPS noise is below the estimate's error)."""
        v = self.ap.vehicle
        n, e, d = _ned(v.position_m)
        vn, ve, _ = _ned(v.velocity_m_s)
        lat, lon = self._lat_lon(n, e)
        alt_mm = _i32((ALT0_M - d) * 1000.0)
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000 if speed > 0.05 else 0
        return mavlink.MAVLink_gps_raw_int_message(
            self.time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm, 70, 110, _u16(speed * 100.0), cog, 10,
            alt_mm, 900, 1780, 400, 0, 0)

    def vfr_hud_fields(self) -> WireFields:
        """VFR_HUD in wire order: airspeed (NaN: none) and groundspeed [m/s], alt (AMSL) [m],
        climb [m/s], heading [deg], throttle [%] (0 disarmed)."""
        _, (_, _, d), (vn, ve, vd) = self._reported_position()
        hdg = self._heading_cdeg()
        heading = hdg // 100 if hdg != UNKNOWN_HEADING else 0  # VFR_HUD has no "unknown"
        throttle = _u16(100.0 * self.ap.thrust_in_force) if self.ap.armed else 0
        return (math.nan, math.hypot(vn, ve), ALT0_M - d, -vd, heading, throttle)

    def battery_status(self) -> MAVLinkMessage:
        """SIH's battery: a full 4S pack that never drains."""
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, [16200] + [65535] * 9, -100, 0,
            -1, 100, 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0)

    def odometry_fields(self) -> WireFields:
        """ODOMETRY in wire order: time_usec [us], x, y, z [m] (NED), q[4], vx, vy, vz [m/s], the FRD
        rates [rad/s], the pose and velocity covariances (21 each), frame_id, child_frame_id
        (local NED), reset_counter, estimator_type (autopilot), quality."""
        t_ms, (x, y, z), (vx, vy, vz) = self._reported_position()
        _, _, q, (p, qr, r) = self._reported_attitude()
        return (t_ms * 1000, x, y, z, *q, vx, vy, vz, p, qr, r, *ODOMETRY_POSE_COVARIANCE,
                *ODOMETRY_VELOCITY_COVARIANCE, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, 0,
                mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def timesync_fields(self) -> WireFields:
        """A TIMESYNC request in wire order: tc1 = 0, ts1 the simulated time [ns]."""
        return (0, self.time_usec * 1000)

    def servo_output_raw_fields(self) -> WireFields:
        """SERVO_OUTPUT_RAW in wire order: time_usec [us, mod 2^32], servo1..8 [us], port, servo9..16:
        the rotors' PWM, 900 us disarmed, 1000-2000 us for 0..omega_max armed; 900 on the rest."""
        v = self.ap.vehicle
        t_us = self.time_usec % (1 << 32)
        if self.ap.armed:
            w_max = v.params.omega_max_rad_s
            return (t_us, *[_u16(1000.0 + 1000.0 * min(max(w / w_max, 0.0), 1.0)) for w in v.rotor_speeds_rad_s],
                    900, 900, 900, 900, 0, *_PWM_IDLE_8)
        return (t_us, 900, 900, 900, 900, 900, 900, 900, 900, 0, *_PWM_IDLE_8)

    def distance_sensor_fields(self) -> WireFields:
        """SIH's downward range finder (0-100 m) as DISTANCE_SENSOR in wire order: time_boot_ms [ms,
        mod 2^32], min, max and current distance [cm], type, id, orientation, covariance,
        horizontal and vertical fov [rad], quaternion[4], signal_quality."""
        height_cm = _u16(max(self.ap.vehicle.position_m[2], 0.0) * 100.0)
        return (self.time_boot_ms % (1 << 32), 0, 10000, min(height_cm, 10000), mavlink.MAV_DISTANCE_SENSOR_LASER,
                0, mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)

    def estimator_status(self) -> MAVLinkMessage:
        return mavlink.MAVLink_estimator_status_message(
            self.time_usec, 0x3FF, 0.04, 0.03, 0.006, 0.1, 0.0006, math.nan, 0.29, 0.29)

    def system_time(self) -> MAVLinkMessage:
        """Unix time of the simulated clock (a fixed epoch plus simulated time), so runs repeat."""
        return mavlink.MAVLink_system_time_message(SIM_EPOCH_UNIX_US + self.time_usec, self.time_boot_ms % (1 << 32))

    def scaled_pressure(self) -> MAVLinkMessage:
        alt = ALT0_M + self.ap.vehicle.position_m[2]
        pressure_hpa = 1013.25 * max(1.0 - 2.25577e-5 * alt, 0.0) ** 5.25588
        return mavlink.MAVLink_scaled_pressure_message(self.time_boot_ms % (1 << 32), pressure_hpa, 0.0, 1500, 0)

    def vibration(self) -> MAVLinkMessage:
        return mavlink.MAVLink_vibration_message(self.time_usec, 0.0, 0.01, 0.1, 0, 0, 0)

    def ping(self) -> MAVLinkMessage:
        """A PING request to every system (PX4 measures link latency with it)."""
        self._ping_seq = (self._ping_seq + 1) % (1 << 32)
        return mavlink.MAVLink_ping_message(self.time_usec, self._ping_seq, 0, 0)

    def home_position(self) -> MAVLinkMessage:
        n, e, d = self.ap.home_ned
        lat, lon = self._lat_lon(n, e)
        return mavlink.MAVLink_home_position_message(
            lat, lon, round((ALT0_M - d) * 1000.0), n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_usec)

    def extended_sys_state_fields(self) -> WireFields:
        """EXTENDED_SYS_STATE in wire order: vtol_state (undefined), landed_state (MAV_LANDED_STATE)."""
        return (mavlink.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state)

    def sys_status(self) -> MAVLinkMessage:
        dropped, c1, c2, c3, c4 = self._stats()
        health = SENSORS | (PREARM_CHECK if self.ap.landed else 0)
        return mavlink.MAVLink_sys_status_message(
            SENSORS | PREARM_CHECK, SENSORS | PREARM_CHECK, health, 100, 16200, -1, 100, 0,
            min(dropped, 65535), min(c1, 65535), min(c2, 65535), min(c3, 65535), min(c4, 65535))

    def autopilot_version(self) -> MAVLinkMessage:
        """Filled as PX4 SITL fills it: flight and middleware version alike, the host's OS version."""
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, FLIGHT_SW_VERSION, host_os_version(), BOARD_VERSION, [0] * 8, [0] * 8,
            [0] * 8, 0, 0, 0x5150_0000 + self.sysid, [0] * 18)

    def statustext(self, severity: int, text: str) -> MAVLinkMessage:
        return mavlink.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)

    def statustext_chunks(self, severity: int, text: str, text_id: int) -> list[MAVLinkMessage]:
        """A text over 50 characters as PX4 sends it: 50-character chunks sharing ``text_id``,
        numbered by ``chunk_seq``; a text of whole chunks ends with an empty one."""
        raw = text.encode()
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)]
        if len(raw) % 50 == 0:
            chunks.append(b"")
        return [mavlink.MAVLink_statustext_message(severity, c, text_id, seq) for seq, c in enumerate(chunks)]

    def protocol_version_payload(self) -> bytes:
        """PROTOCOL_VERSION (id 300) packed: MAVLink 2 (200) in use, 1.0 to 2.0 supported, no hashes."""
        return struct.pack("<HHH8s8s", 200, 100, 200, bytes(8), bytes(8))


def host_os_version() -> int:
    """The host's kernel release in AUTOPILOT_VERSION's layout (major, minor, patch, 0xFF), as PX4 SITL reports."""
    parts = [int(p) for p in re.findall(r"\d+", platform.release())[:3]]
    parts += [0] * (3 - len(parts))
    major, minor, patch = (min(p, 255) for p in parts)
    return (major << 24) | (minor << 16) | (patch << 8) | 0xFF
