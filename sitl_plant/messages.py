"""The messages the emulated autopilot sends, built from the vehicle and autopilot state.

Codec layer: builds pymavlink message objects, opens no sockets. Values are
converted once from the paper's frame to NED/FRD (:mod:`sitl_plant.frames`).
The vehicle sits at PX4 SIH's default origin (47.397742 N, 8.545594 E,
489.4 m AMSL); global positions use a flat-earth offset from it.
"""

from __future__ import annotations

import math
import platform
import re
import struct
from collections.abc import Callable

from sitl_plant import frames
from sitl_plant.autopilot import Autopilot
from sitl_plant.mavlink_io import MAVLinkMessage, mavlink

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
}
# PX4's default rates [Hz] per link mode (mavlink_main.cpp configure_streams_to_default).
DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "onboard": {1: 5.0, 30: 100.0, 31: 50.0, 32: 30.0, 33: 50.0, 83: 10.0, 105: 50.0, 141: 10.0, 242: 0.5, 245: 5.0},
    "normal": {1: 1.0, 30: 15.0, 31: 10.0, 32: 1.0, 33: 5.0, 83: 2.0, 141: 1.0, 242: 0.5, 245: 1.0},
}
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
    """Builds each outgoing message of the autopilot ``ap`` at the current simulated time."""

    def __init__(self, ap: Autopilot, sysid: int, stats: Callable[[], tuple[int, int, int, int, int]]) -> None:
        self.ap = ap
        self.sysid = sysid
        self._stats = stats
        self._builders: dict[int, Callable[[], MAVLinkMessage]] = {
            1: self.sys_status, 30: self.attitude, 31: self.attitude_quaternion, 32: self.local_position_ned,
            33: self.global_position_int, 83: self.attitude_target, 105: self.highres_imu, 141: self.altitude,
            242: self.home_position, 245: self.extended_sys_state, 148: self.autopilot_version,
        }

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int) -> MAVLinkMessage:
        return self._builders[msg_id]()

    # Time ---------------------------------------------------------------------
    @property
    def time_boot_ms(self) -> int:
        return round(self.ap.vehicle.t_s * 1000.0)

    @property
    def time_usec(self) -> int:
        return round(self.ap.vehicle.t_s * 1e6)

    # Messages -----------------------------------------------------------------
    def heartbeat(self) -> MAVLinkMessage:
        ap = self.ap
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ap.base_mode, ap.custom_mode, ap.system_status, 3)

    def attitude(self) -> MAVLinkMessage:
        return mavlink.MAVLink_attitude_message(*self.attitude_fields())

    def attitude_fields(self) -> tuple[int, float, float, float, float, float, float]:
        """ATTITUDE's fields in wire order (for :meth:`Encoder.pack_scalars`)."""
        v = self.ap.vehicle
        roll, pitch, yaw = frames.flip_euler(v.euler_rad)
        p, q, r = _ned(v.rates_rad_s)
        return self.time_boot_ms, roll, pitch, yaw, p, q, r

    def attitude_quaternion(self) -> MAVLinkMessage:
        v = self.ap.vehicle
        qw, qx, qy, qz = frames.flip_quaternion(v.quaternion)
        p, q, r = _ned(v.rates_rad_s)
        return mavlink.MAVLink_attitude_quaternion_message(self.time_boot_ms, qw, qx, qy, qz, p, q, r, [0.0] * 4)

    def local_position_ned(self) -> MAVLinkMessage:
        return mavlink.MAVLink_local_position_ned_message(*self.local_position_ned_fields())

    def local_position_ned_fields(self) -> tuple[int, float, float, float, float, float, float]:
        """LOCAL_POSITION_NED's fields in wire order (for :meth:`Encoder.pack_scalars`)."""
        v = self.ap.vehicle
        x, y, z = _ned(v.position_m)
        vx, vy, vz = _ned(v.velocity_m_s)
        return self.time_boot_ms, x, y, z, vx, vy, vz

    def _lat_lon(self, north: float, east: float) -> tuple[int, int]:
        lat = LAT0_DEG + math.degrees(north / EARTH_RADIUS_M)
        lon = LON0_DEG + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(LAT0_DEG))))
        return round(lat * 1e7), round(lon * 1e7)

    def global_position_int(self) -> MAVLinkMessage:
        v = self.ap.vehicle
        n, e, d = _ned(v.position_m)
        vn, ve, vd = _ned(v.velocity_m_s)
        lat, lon = self._lat_lon(n, e)
        yaw = -v.euler_rad[2]
        hdg = round(math.degrees(yaw) % 360.0 * 100.0) % 36000
        home_d = self.ap.home_ned[2]
        return mavlink.MAVLink_global_position_int_message(
            self.time_boot_ms, lat, lon, round((ALT0_M - d) * 1000.0), round((home_d - d) * 1000.0),
            round(vn * 100.0), round(ve * 100.0), round(vd * 100.0), hdg)

    def attitude_target(self) -> MAVLinkMessage:
        ap = self.ap
        mask = ap.sp.type_mask if ap.nav_state == "OFFBOARD" and not ap.failsafe else 0
        r = ap.rates_sp_in_force
        return mavlink.MAVLink_attitude_target_message(
            self.time_boot_ms, mask, list(ap.q_sp_in_force), r[0], r[1], r[2], ap.thrust_in_force)

    def highres_imu(self) -> MAVLinkMessage:
        v = self.ap.vehicle
        g = v.params.gravity_m_s2
        a = v.accel_m_s2
        f_body = frames.flip_vector(_rotate_to_body(v.quaternion, (a[0], a[1], a[2] + g)))
        gyro = _ned(v.rates_rad_s)
        q_ned = frames.flip_quaternion(v.quaternion)
        mag = _rotate_to_body(q_ned, MAG_NED_GAUSS)
        alt = ALT0_M + v.position_m[2]
        pressure = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return mavlink.MAVLink_highres_imu_message(
            self.time_usec, f_body[0], f_body[1], f_body[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
            pressure, 0.0, alt, 20.0, 0x1FFF, 0)

    def altitude(self) -> MAVLinkMessage:
        z = self.ap.vehicle.position_m[2]
        rel = z + self.ap.home_ned[2]
        return mavlink.MAVLink_altitude_message(self.time_usec, ALT0_M + z, ALT0_M + z, z, rel, math.nan, z)

    def home_position(self) -> MAVLinkMessage:
        n, e, d = self.ap.home_ned
        lat, lon = self._lat_lon(n, e)
        return mavlink.MAVLink_home_position_message(
            lat, lon, round((ALT0_M - d) * 1000.0), n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_usec)

    def extended_sys_state(self) -> MAVLinkMessage:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state)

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
