"""The one place the companion converts between MAVLink's frames and the paper's.

MAVLink (PX4, ArduPilot): world NED, body FRD. The paper's equations: world
z up (x north, y west: NWU), body FLU (x forward, y left, z up). The two pairs
differ by a half turn about x, so vectors map as (x, -y, -z) and ZYX Euler
angles as (roll, -pitch, -yaw); the map is its own inverse.

:func:`to_paper_frame` converts a measurement once, at the edge; the inverse
direction is needed only for torques (the controller's U2..U4, FLU, to the FRD
axes of the autopilot's rate loop): :func:`torques_to_frd`.
"""

from __future__ import annotations

from typing import NamedTuple

Vec3 = tuple[float, float, float]


class PaperMeasurement(NamedTuple):
    """A measured state in the paper's frame (SI units)."""

    x_m: float
    y_m: float
    z_m: float
    """Altitude above the local origin [m], up positive."""
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float


def to_paper_frame(position_ned_m: Vec3, velocity_ned_m_s: Vec3, euler_frd_rad: Vec3, rates_frd_rad_s: Vec3) -> PaperMeasurement:
    """NED position [m] and velocity [m/s], FRD Euler angles (roll, pitch, yaw) [rad]
    and FRD body rates [rad/s] -> the same state in the paper's frame (z up, FLU)."""
    return PaperMeasurement(
        position_ned_m[0], -position_ned_m[1], -position_ned_m[2],
        velocity_ned_m_s[0], -velocity_ned_m_s[1], -velocity_ned_m_s[2],
        euler_frd_rad[0], -euler_frd_rad[1], -euler_frd_rad[2],
        rates_frd_rad_s[0], -rates_frd_rad_s[1], -rates_frd_rad_s[2],
    )


def torques_to_frd(roll_n_m: float, pitch_n_m: float, yaw_n_m: float) -> Vec3:
    """Body torques U2, U3, U4 [N m] about FLU axes -> the same torques about FRD axes."""
    return roll_n_m, -pitch_n_m, -yaw_n_m
