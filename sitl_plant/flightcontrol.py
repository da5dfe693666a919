"""The emulated autopilot's inner controllers, in PX4's structure and units (pure math).

Everything here is NED / FRD, as inside PX4:

* :func:`rate_control` - PX4's multicopter rate controller: normalised torque
  ``K (P e + I_int + D (-d omega/dt) + FF omega_sp)`` per axis, with the integral
  frozen in the direction the allocator reports saturated, attenuated for large
  rate errors and clamped to its limit;
* :func:`attitude_control` - quaternion error to body-rate setpoint
  ``P * 2 sign(qe_w) qe_xyz`` plus feed-forward, limited to the maximum rates;
* :func:`position_control` - PX4-style cascade for hold and land: position P to
  velocity setpoint, velocity PID to an acceleration; the attitude setpoint comes
  from the horizontal acceleration against gravity (PX4's MPC_ACC_DECOUPLE), the
  collective thrust from the vertical one via the hover thrust, and the vertical
  integral stops growing into a saturated thrust (PX4's anti-windup).

Gains are passed as plain floats so the caller can take them from the live
parameter table (MC_ROLLRATE_P and friends).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mavwire.px4 import RATE_I_ATTENUATION_RAD_S

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class RateGains(NamedTuple):
    p: Vec3
    i: Vec3
    d: Vec3
    ff: Vec3
    k: Vec3
    int_lim: Vec3


class RateState(NamedTuple):
    integral: Vec3 = (0.0, 0.0, 0.0)
    rate_prev: Vec3 | None = None


def rate_control(
    g: RateGains,
    st: RateState,
    rate: Vec3,
    rate_sp: Vec3,
    dt: float,
    sat_pos: tuple[bool, bool, bool],
    sat_neg: tuple[bool, bool, bool],
    landed: bool,
) -> tuple[Vec3, RateState]:
    """Normalised FRD torque for a body-rate setpoint [rad/s]; ``dt`` [s].

    The integral is reset while ``landed`` (as PX4 does before take-off).
    """
    out = []
    integ = []
    for i in range(3):
        e = rate_sp[i] - rate[i]
        accel = 0.0 if st.rate_prev is None or dt <= 0.0 else (rate[i] - st.rate_prev[i]) / dt
        torque = g.k[i] * (g.p[i] * e + st.integral[i] - g.d[i] * accel + g.ff[i] * rate_sp[i])
        out.append(torque)
        acc = st.integral[i]
        if landed:
            acc = 0.0
        elif not ((sat_pos[i] and e > 0.0) or (sat_neg[i] and e < 0.0)):
            # PX4 reduces the integration for large errors: factor 1 - (e / 400 deg/s)^2.
            r = e / RATE_I_ATTENUATION_RAD_S
            factor = max(0.0, 1.0 - r * r)
            acc = max(-g.int_lim[i], min(g.int_lim[i], acc + factor * g.i[i] * e * dt))
        integ.append(acc)
    return (out[0], out[1], out[2]), RateState((integ[0], integ[1], integ[2]), rate)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conjugate(q: Quat) -> Quat:
    return q[0], -q[1], -q[2], -q[3]


def attitude_control(q: Quat, q_sp: Quat, gains: Vec3, rate_ff: Vec3, rate_max: Vec3) -> Vec3:
    """Body-rate setpoint [rad/s] that turns attitude ``q`` towards ``q_sp`` (both body-to-NED)."""
    qe = quat_multiply(quat_conjugate(q), q_sp)
    s = 2.0 if qe[0] >= 0.0 else -2.0
    out = []
    for i in range(3):
        r = gains[i] * s * qe[i + 1] + rate_ff[i]
        out.append(max(-rate_max[i], min(rate_max[i], r)))
    return out[0], out[1], out[2]


def quaternion_from_thrust_and_yaw(thrust_dir_ned: Vec3, yaw: float) -> Quat:
    """Attitude whose body -z axis points along ``thrust_dir_ned`` with heading ``yaw``.

    ``thrust_dir_ned`` is the desired direction of the thrust force (unit, NED; up
    is (0, 0, -1)). Body z (down) is its opposite; body x is the heading projected
    on the plane normal to body z.
    """
    zx, zy, zz = (-thrust_dir_ned[0], -thrust_dir_ned[1], -thrust_dir_ned[2])
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    # y_c is the heading's "right" direction in the horizontal plane.
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    # body x = y_c x z, body y = z x x.
    xx, xy, xz = yc[1] * zz - yc[2] * zy, yc[2] * zx - yc[0] * zz, yc[0] * zy - yc[1] * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    # Rotation matrix columns (x, y, z) -> quaternion.
    m00, m11, m22 = xx, yy, zz
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (yz - zy) / s, (zx - xz) / s, (xy - yx) / s)
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return ((yz - zy) / s, 0.25 * s, (yx + xy) / s, (zx + xz) / s)
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return ((zx - xz) / s, (yx + xy) / s, 0.25 * s, (zy + yz) / s)
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return ((xy - yx) / s, (zx + xz) / s, (zy + yz) / s, 0.25 * s)


class PosGains(NamedTuple):
    xy_p: float
    z_p: float
    xy_vel_p: float
    xy_vel_i: float
    xy_vel_d: float
    z_vel_p: float
    z_vel_i: float
    z_vel_d: float
    xy_vel_max: float
    z_vel_max_up: float
    z_vel_max_dn: float
    hover_thrust: float
    thrust_min: float
    thrust_max: float
    tilt_max_rad: float


class PosState(NamedTuple):
    vel_integral: Vec3 = (0.0, 0.0, 0.0)
    vel_prev: Vec3 | None = None


def position_control(
    g: PosGains,
    st: PosState,
    pos: Vec3,
    vel: Vec3,
    pos_sp: Vec3,
    vel_ff: Vec3,
    dt: float,
    g_m_s2: float,
) -> tuple[Vec3, float, PosState]:
    """Thrust direction (unit, NED) and collective thrust [0, 1] to hold ``pos_sp``.

    ``vel_ff`` adds a velocity setpoint (LAND uses it for its descent rate; a NaN
    component in ``pos_sp`` means "velocity control only" on that axis).
    """
    vsp = []
    for i in range(3):
        kp = g.z_p if i == 2 else g.xy_p
        v = vel_ff[i] if math.isnan(pos_sp[i]) else kp * (pos_sp[i] - pos[i]) + vel_ff[i]
        vsp.append(v)
    h = math.hypot(vsp[0], vsp[1])
    if h > g.xy_vel_max:
        vsp[0] *= g.xy_vel_max / h
        vsp[1] *= g.xy_vel_max / h
    vsp[2] = max(-g.z_vel_max_up, min(g.z_vel_max_dn, vsp[2]))
    acc = []
    errors = []
    for i in range(3):
        kp, kd = (g.z_vel_p, g.z_vel_d) if i == 2 else (g.xy_vel_p, g.xy_vel_d)
        e = vsp[i] - vel[i]
        dv = 0.0 if st.vel_prev is None or dt <= 0.0 else (vel[i] - st.vel_prev[i]) / dt
        acc.append(kp * e + st.vel_integral[i] - kd * dv)
        errors.append(e)
    # The attitude comes from the horizontal acceleration against gravity alone (PX4's
    # MPC_ACC_DECOUPLE, on by default), so the thrust always points up, however hard the
    # vertical channel asks to go down; NED, gravity +z.
    fx, fy, fz = acc[0], acc[1], -g_m_s2
    horiz = math.hypot(fx, fy)
    max_h = g_m_s2 * math.tan(g.tilt_max_rad)
    if horiz > max_h:
        fx *= max_h / horiz
        fy *= max_h / horiz
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    direction = (fx / norm, fy / norm, fz / norm)
    # Collective thrust from the vertical acceleration via the hover thrust, projected on the tilt.
    thrust = g.hover_thrust * (1.0 - acc[2] / g_m_s2) / -direction[2]
    thrust = max(g.thrust_min, min(g.thrust_max, thrust))
    # Vertical anti-windup, as PX4: no integration further into a saturated thrust.
    if (thrust <= g.thrust_min and errors[2] >= 0.0) or (thrust >= g.thrust_max and errors[2] <= 0.0):
        errors[2] = 0.0
    integ = []
    for i in range(3):
        ki = g.z_vel_i if i == 2 else g.xy_vel_i
        integ.append(max(-g_m_s2, min(g_m_s2, st.vel_integral[i] + ki * errors[i] * dt)))
    return direction, thrust, PosState((integ[0], integ[1], integ[2]), vel)
