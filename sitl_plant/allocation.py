"""Control allocation and motor model of the emulated autopilot (pure math).

The autopilot works, as PX4 does, with normalised quantities: collective thrust
``thrust`` in [0, 1] (fraction of the four rotors' maximum thrust) and torques
``roll``, ``pitch``, ``yaw`` in FRD. Each motor takes a command ``m_i`` in [0, 1]
and produces the thrust fraction ``m_i`` of one rotor's maximum (a linearised ESC,
PX4's THR_MDL_FAC = 0), i.e. a rotor speed command ``omega_max * sqrt(m_i)``.

Normalised torque 1 is a full-range differential on one pair of rotors:
``roll = m4 - m2`` (left minus right), ``pitch = m1 - m3`` (front minus rear, FRD
pitch up), ``yaw = m2 + m4 - m1 - m3`` (FRD yaw is clockwise from above; rotors 2
and 4 spin counter-clockwise, so their reaction torque turns the body clockwise).

Saturation is handled like PX4's sequential desaturation without air-mode: roll
and pitch first (shifting the collective thrust, and scaling the torques only if
the spread alone exceeds the range), then yaw with whatever room is left. The
result reports which torque axes were limited and in which direction, for the
rate controller's anti-windup.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sitl_plant.airframe import QuadParams


class Allocation(NamedTuple):
    motors: tuple[float, float, float, float]
    """Motor commands in [0, 1], rotors 1 (front), 2 (right), 3 (rear), 4 (left)."""
    saturation_positive: tuple[bool, bool, bool]
    """Roll, pitch, yaw torque could not be raised further."""
    saturation_negative: tuple[bool, bool, bool]
    thrust_limited: bool


def _mix(t: float, roll: float, pitch: float, yaw: float) -> list[float]:
    return [t + 0.5 * pitch - 0.25 * yaw, t - 0.5 * roll + 0.25 * yaw,
            t - 0.5 * pitch - 0.25 * yaw, t + 0.5 * roll + 0.25 * yaw]


def allocate(thrust: float, roll: float, pitch: float, yaw: float) -> Allocation:
    """Motor commands for normalised thrust [0, 1] and FRD torques (see module doc)."""
    # Roll and pitch with the thrust: shift, then scale if the spread is too wide.
    m = _mix(thrust, roll, pitch, 0.0)
    lo, hi = min(m), max(m)
    spread = hi - lo
    r_scale = 1.0
    if spread > 1.0:
        r_scale = 1.0 / spread
        roll *= r_scale
        pitch *= r_scale
        m = _mix(thrust, roll, pitch, 0.0)
        lo, hi = min(m), max(m)
    shift = 0.0
    if hi > 1.0:
        shift = 1.0 - hi
    elif lo < 0.0:
        shift = -lo
    t = thrust + shift
    # Yaw with the room left by roll, pitch and thrust.
    m = _mix(t, roll, pitch, 0.0)
    room_up = min(1.0 - m[1], 1.0 - m[3], m[0], m[2])  # yaw > 0 raises 2, 4 and lowers 1, 3
    room_dn = min(m[1], m[3], 1.0 - m[0], 1.0 - m[2])
    y = yaw
    if 0.25 * y > room_up:
        y = 4.0 * max(room_up, 0.0)
    elif -0.25 * y > room_dn:
        y = -4.0 * max(room_dn, 0.0)
    m = [min(1.0, max(0.0, v)) for v in _mix(t, roll, pitch, y)]
    rp_limited = r_scale < 1.0
    pos = (rp_limited and roll > 0, rp_limited and pitch > 0, y < yaw)
    neg = (rp_limited and roll < 0, rp_limited and pitch < 0, y > yaw)
    return Allocation((m[0], m[1], m[2], m[3]), pos, neg, shift != 0.0)


def rotor_speed_commands(motors: tuple[float, float, float, float], p: QuadParams) -> tuple[float, float, float, float]:
    """Rotor speed commands [rad/s] of motor commands in [0, 1] (thrust linear in command)."""
    lo, hi = p.omega_min_rad_s, p.omega_max_rad_s
    m1, m2, m3, m4 = (max(lo, hi * math.sqrt(m)) for m in motors)
    return m1, m2, m3, m4


def torque_scale_n_m(p: QuadParams) -> tuple[float, float, float]:
    """Physical torque [N m] of a normalised torque of 1 about roll, pitch and yaw."""
    rotor_max = p.kf_n_s2 * p.omega_max_rad_s**2
    return (p.arm_length_m * rotor_max, p.arm_length_m * rotor_max, p.km_n_m_s2 / p.kf_n_s2 * rotor_max)
