"""The one place the plant converts between the paper's frame and MAVLink's.

Paper frame: world x north, y west, z up (NWU); body x forward, y left, z up (FLU).
MAVLink/PX4: world NED, body FRD. Both pairs differ by a half turn about x, so
vectors map as (x, -y, -z), Euler angles as (roll, -pitch, -yaw) and quaternions
as (w, x, -y, -z). The map is its own inverse.
"""

from __future__ import annotations

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def flip_vector(v: Vec3) -> Vec3:
    """A position, velocity, rate, force or torque, paper frame <-> NED/FRD."""
    return v[0], -v[1], -v[2]


def flip_euler(e: Vec3) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) [rad], paper frame <-> NED/FRD."""
    return e[0], -e[1], -e[2]


def flip_quaternion(q: Quat) -> Quat:
    """Body-to-world attitude quaternion (w, x, y, z), paper frame <-> NED/FRD."""
    return q[0], q[1], -q[2], -q[3]
