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

Saturation is handled like PX4's sequential desaturation without air-mode
(MC_AIRMODE = 0, its default): the collective thrust may give way downwards to fit
the torques under full power, but is never raised to make room for them, so at low
thrust (on the ground, in a descent) a large torque cannot lift the vehicle; roll,
then pitch are reduced until their motors fit; yaw comes last with whatever room is
left. The result reports which torque axes were limited and in which direction, for
the rate controller's anti-windup.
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


_THRUST = (1.0, 1.0, 1.0, 1.0)
_ROLL = (0.0, -0.5, 0.0, 0.5)
_PITCH = (0.5, 0.0, -0.5, 0.0)


def _desaturation_gain(m: list[float], v: tuple[float, float, float, float]) -> float:
    """PX4's gain along ``v`` that takes the motors ``m`` as far back into [0, 1] as one move can."""
    k_min = k_max = 0.0
    for mi, vi in zip(m, v):
        if abs(vi) < 0.2:
            continue  # a motor the axis hardly moves cannot unsaturate it
        if mi < 0.0:
            k = -mi / vi
        elif mi > 1.0:
            k = (1.0 - mi) / vi
        else:
            continue
        k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(m: list[float], v: tuple[float, float, float, float], reduce_only: bool = False) -> float:
    """Move the motors ``m`` along ``v`` to unsaturate them (in place, in two passes as PX4 does).

    With ``reduce_only`` a move of positive gain is refused. Returns the total gain applied.
    """
    gain = _desaturation_gain(m, v)
    if reduce_only and gain > 0.0:
        return 0.0
    for i in range(4):
        m[i] += gain * v[i]
    half = 0.5 * _desaturation_gain(m, v)
    for i in range(4):
        m[i] += half * v[i]
    return gain + half


def allocate(thrust: float, roll: float, pitch: float, yaw: float) -> Allocation:
    """Motor commands for normalised thrust [0, 1] and FRD torques (see module doc)."""
    m = _mix(thrust, roll, pitch, 0.0)
    shift = _desaturate(m, _THRUST, reduce_only=True)  # thrust gives way downwards only
    roll_applied = roll + _desaturate(m, _ROLL)  # a gain g along _ROLL changes roll = m4 - m2 by g
    pitch_applied = pitch + _desaturate(m, _PITCH)
    t = thrust + shift
    # Yaw with the room left by roll, pitch and thrust.
    room_up = min(1.0 - m[1], 1.0 - m[3], m[0], m[2])  # yaw > 0 raises 2, 4 and lowers 1, 3
    room_dn = min(m[1], m[3], 1.0 - m[0], 1.0 - m[2])
    y = yaw
    if 0.25 * y > room_up:
        y = 4.0 * max(room_up, 0.0)
    elif -0.25 * y > room_dn:
        y = -4.0 * max(room_dn, 0.0)
    m = [min(1.0, max(0.0, v)) for v in _mix(t, roll_applied, pitch_applied, y)]
    pos = (roll_applied < roll, pitch_applied < pitch, y < yaw)
    neg = (roll_applied > roll, pitch_applied > pitch, y > yaw)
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
