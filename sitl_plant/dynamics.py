"""Quadrotor rigid-body dynamics, rotor mixer and fixed-step RK4 integration.

Pure math: no I/O, no clock. Frames: the paper's, world x forward (north), y left
(west), z up; body x forward, y left, z up. MAVLink's NED/FRD is produced at the
MAVLink edge, not here.

The model is the paper's eqs (1)-(10) written as the rigid body they approximate:

* translation (4)-(6): ``m a = R e3 U1 - m g e3 - K_d v + m d_lin``;
* rotation (1)-(3) are Euler's equations with body rates (p, q, r) standing in for
  the Euler-angle rates; we integrate Euler's equations exactly,
  ``I w_dot = -w x I w - w x h_r + tau + I d_ang``, and the attitude as a unit
  quaternion, so there is no gimbal lock. With theta = psi = 0 (the paper's roll
  experiments) p equals phi_dot exactly;
* gyroscopic rotor term: ``h_r = -J_r omega_r e3`` with
  ``omega_r = Omega1 - Omega2 + Omega3 - Omega4``. With the spin directions the
  yaw mixer (10) implies (rotors 1, 3 clockwise seen from above) this gives
  ``+J_r q omega_r`` on roll and ``-J_r p omega_r`` on pitch: the opposite sign to
  the printed (1)-(2), which correspond to the reversed spin directions;
* mixer (7)-(10) with the arm length in the torques: the paper's (12) has
  ``b1 = l / I_xx`` while (1) divides U2 by I_xx alone; we take U2, U3 as torques in
  N m, ``U2 = l k_f (Omega4^2 - Omega2^2)``, ``U3 = l k_f (Omega3^2 - Omega1^2)``;
* each rotor follows its commanded speed with a first-order lag ``motor_tau_s``.

State vector (``STATE_SIZE`` floats): position [m], velocity [m/s] (world),
attitude quaternion (w, x, y, z) body-to-world, body rates [rad/s], the four rotor
speeds [rad/s] and the rotors' accumulated mechanical energy
``integral of sum k_m Omega^3 dt`` [J].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from sitl_plant.airframe import QuadParams

# State indices.
X, Y, Z, VX, VY, VZ, QW, QX, QY, QZ, P, Q, R, W1, W2, W3, W4, E_ROTOR = range(18)
STATE_SIZE = 18

Vec6 = tuple[float, float, float, float, float, float]
NO_DISTURBANCE: Vec6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
"""Disturbance accelerations: world x, y, z [m/s^2]; body roll, pitch, yaw [rad/s^2]."""


def mixer(omega: Sequence[float], p: QuadParams) -> tuple[float, float, float, float]:
    """Paper eqs (7)-(10): rotor speeds [rad/s] -> (U1 [N], U2, U3, U4 [N m])."""
    w1, w2, w3, w4 = (o * o for o in omega)
    lkf = p.arm_length_m * p.kf_n_s2
    return (
        p.kf_n_s2 * (w1 + w2 + w3 + w4),
        lkf * (w4 - w2),
        lkf * (w3 - w1),
        p.km_n_m_s2 * (w1 - w2 + w3 - w4),
    )


def inverse_mixer_squared(u: Sequence[float], p: QuadParams) -> tuple[float, float, float, float]:
    """Exact inverse of :func:`mixer` on squared rotor speeds [rad^2/s^2].

    The result may be negative or above ``omega_max^2``: the caller decides how to
    saturate (:meth:`sitl_plant.vehicle.Vehicle.step_wrench` reads a negative one as 0).
    """
    u1, u2, u3, u4 = u
    a = u1 / p.kf_n_s2
    b = u2 / (p.arm_length_m * p.kf_n_s2)
    c = u3 / (p.arm_length_m * p.kf_n_s2)
    d = u4 / p.km_n_m_s2
    s13 = 0.5 * (a + d)
    s24 = 0.5 * (a - d)
    return (0.5 * (s13 - c), 0.5 * (s24 - b), 0.5 * (s13 + c), 0.5 * (s24 + b))


FULL_EFFICIENCY = (1.0, 1.0, 1.0, 1.0)


def derivative(
    x: Sequence[float],
    omega_cmd: Sequence[float],
    p: QuadParams,
    dist: Vec6 = NO_DISTURBANCE,
    wrench: Sequence[float] | None = None,
    efficiency: Sequence[float] = FULL_EFFICIENCY,
) -> list[float]:
    """Time derivative of the state ``x`` for rotor commands ``omega_cmd`` [rad/s].

    ``efficiency`` scales each rotor's thrust and drag torque (1: nominal; 0.7: a rotor
    that lost 30 %, a damaged propeller, say); it does not act on a directly applied wrench.

    ``dist`` holds disturbance accelerations (world x, y, z in m/s^2; body roll,
    pitch, yaw in rad/s^2), held constant by the caller over a stage.

    With ``wrench`` = (U1 [N], U2, U3, U4 [N m]) the wrench is applied directly
    (ideal actuation, the paper's own simulation): the rotor speeds in ``x`` are
    taken as given (the caller sets them to the speeds the wrench implies) and do
    not evolve; ``omega_cmd`` is ignored.
    """
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    pr, qr, rr = x[P], x[Q], x[R]
    o1, o2, o3, o4 = x[W1], x[W2], x[W3], x[W4]
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    kf = p.kf_n_s2
    m = p.mass_kg
    lkf = p.arm_length_m * kf
    if wrench is None:
        e1, e2, e3, e4 = w1 * efficiency[0], w2 * efficiency[1], w3 * efficiency[2], w4 * efficiency[3]
        u1, u2, u3, u4 = kf * (e1 + e2 + e3 + e4), lkf * (e4 - e2), lkf * (e3 - e1), p.km_n_m_s2 * (e1 - e2 + e3 - e4)
        inv_tau = 1.0 / p.motor_tau_s
        dw = ((omega_cmd[0] - o1) * inv_tau, (omega_cmd[1] - o2) * inv_tau,
              (omega_cmd[2] - o3) * inv_tau, (omega_cmd[3] - o4) * inv_tau)
    else:
        u1, u2, u3, u4 = wrench
        dw = (0.0, 0.0, 0.0, 0.0)
    thrust_acc = u1 / m
    # Third column of the body-to-world rotation matrix (body z in world).
    bzx = 2.0 * (qx * qz + qw * qy)
    bzy = 2.0 * (qy * qz - qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    ax = bzx * thrust_acc - p.drag_x_n_s_m / m * x[VX] + dist[0]
    ay = bzy * thrust_acc - p.drag_y_n_s_m / m * x[VY] + dist[1]
    az = bzz * thrust_acc - p.gravity_m_s2 - p.drag_z_n_s_m / m * x[VZ] + dist[2]

    ixx, iyy, izz = p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2
    hr = p.jr_kg_m2 * (o1 - o2 + o3 - o4)  # = J_r * omega_r
    tau_x = u2 + (iyy - izz) * qr * rr + hr * qr
    tau_y = u3 + (izz - ixx) * pr * rr - hr * pr
    tau_z = u4 + (ixx - iyy) * pr * qr

    return [
        x[VX],
        x[VY],
        x[VZ],
        ax,
        ay,
        az,
        0.5 * (-qx * pr - qy * qr - qz * rr),
        0.5 * (qw * pr + qy * rr - qz * qr),
        0.5 * (qw * qr - qx * rr + qz * pr),
        0.5 * (qw * rr + qx * qr - qy * pr),
        tau_x / ixx + dist[3],
        tau_y / iyy + dist[4],
        tau_z / izz + dist[5],
        dw[0],
        dw[1],
        dw[2],
        dw[3],
        p.km_n_m_s2 * (w1 * o1 + w2 * o2 + w3 * o3 + w4 * o4),
    ]


def rk4_step(
    x: Sequence[float],
    omega_cmd: Sequence[float],
    p: QuadParams,
    h: float,
    dist_start: Vec6 = NO_DISTURBANCE,
    dist_mid: Vec6 = NO_DISTURBANCE,
    dist_end: Vec6 = NO_DISTURBANCE,
    wrench: Sequence[float] | None = None,
    efficiency: Sequence[float] = (1.0, 1.0, 1.0, 1.0),
) -> list[float]:
    """One classical Runge-Kutta step of length ``h`` [s], quaternion renormalised.

    Rotor commands (or the directly applied ``wrench``, see :func:`derivative`) are
    held over the step (zero-order hold); the disturbance is evaluated by the
    caller at the start, middle and end of the step.
    """
    h2 = 0.5 * h
    k1 = derivative(x, omega_cmd, p, dist_start, wrench, efficiency)
    k2 = derivative([a + h2 * b for a, b in zip(x, k1)], omega_cmd, p, dist_mid, wrench, efficiency)
    k3 = derivative([a + h2 * b for a, b in zip(x, k2)], omega_cmd, p, dist_mid, wrench, efficiency)
    k4 = derivative([a + h * b for a, b in zip(x, k3)], omega_cmd, p, dist_end, wrench, efficiency)
    h6 = h / 6.0
    out = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
    n = math.sqrt(out[QW] * out[QW] + out[QX] * out[QX] + out[QY] * out[QY] + out[QZ] * out[QZ])
    out[QW] /= n
    out[QX] /= n
    out[QY] /= n
    out[QZ] /= n
    return out


def vertical_acceleration(x: Sequence[float], p: QuadParams, dist_z: float = 0.0, thrust_n: float | None = None) -> float:
    """World-z acceleration [m/s^2] that thrust, gravity and wind give at state ``x``.

    The thrust is the rotors' unless ``thrust_n`` [N] is given.
    """
    thrust = p.kf_n_s2 * (x[W1] ** 2 + x[W2] ** 2 + x[W3] ** 2 + x[W4] ** 2) if thrust_n is None else thrust_n
    bzz = 1.0 - 2.0 * (x[QX] ** 2 + x[QY] ** 2)
    return bzz * thrust / p.mass_kg - p.gravity_m_s2 - p.drag_z_n_s_m / p.mass_kg * x[VZ] + dist_z


def euler_from_quaternion(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """ZYX Euler angles (roll phi, pitch theta, yaw psi) [rad] of a unit quaternion."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = 2.0 * (qw * qy - qz * qx)
    pitch = math.asin(max(-1.0, min(1.0, sp)))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles [rad]."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def initial_state(
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
    omega_rad_s: float = 0.0,
) -> list[float]:
    """A state at rest at ``position_m`` with attitude ``euler_rad``, rotors at ``omega_rad_s``."""
    x = [0.0] * STATE_SIZE
    x[X], x[Y], x[Z] = position_m
    x[QW], x[QX], x[QY], x[QZ] = quaternion_from_euler(*euler_rad)
    x[W1] = x[W2] = x[W3] = x[W4] = omega_rad_s
    return x
