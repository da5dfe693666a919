"""Compiled inner loop of the emulated autopilot for the common case (numba).

The plain reference is the composition of :func:`sitl_plant.flightcontrol.rate_control`,
the yaw-torque filter of :meth:`sitl_plant.autopilot.Autopilot._control`,
:func:`sitl_plant.allocation.allocate`, :func:`sitl_plant.allocation.rotor_speed_commands`
and :func:`sitl_plant.dynamics.rk4_step`, stepped one millisecond at a time in
Python. :func:`offboard_rate_steps` fuses them for the case that dominates a
companion-flown flight (armed, airborne, OFFBOARD with a body-rate setpoint held
between two control ticks) and runs several steps per call. It mirrors the
reference operation for operation, so both give the same floating-point results
(tests compare them); it is used only when numba is importable and
``SITL_PLANT_PURE_PYTHON`` is not set.

Array layouts (float64):

* ``x``: the vehicle state of :mod:`sitl_plant.dynamics` (18), updated in place;
* ``prm``: mass, Ixx, Iyy, Izz, arm, kf, km, Jr, omega_max, omega_min, tau, Kdx, Kdy, Kdz, g, and the
  four rotors' efficiencies (19);
* ``gains``: P(3), I(3), D(3), FF(3), K(3), INT_LIM(3), yaw low-pass alpha (0: off) (19);
* ``ctl``: the controller state the kernel and its caller
  (:meth:`sitl_plant.autopilot.Autopilot._advance_compiled`) share, updated in
  place, laid out by the ``CTL_*`` offsets below (:data:`CTL_SIZE` values);
* ``wind``: disturbance accelerations per step at its start, middle and end (n, 3, 6).
"""

from __future__ import annotations

import math
import os

import numpy as np

from mavwire.px4 import RATE_I_ATTENUATION_RAD_S

try:  # numba is a dependency; the plain path stays the reference and the fallback.
    if os.environ.get("SITL_PLANT_PURE_PYTHON"):
        raise ImportError("disabled by SITL_PLANT_PURE_PYTHON")
    from numba import njit
except ImportError:  # pragma: no cover - exercised by the pure-Python test run
    njit = None

# The ``ctl`` array: where each part of the shared controller state starts (3 values for
# the per-axis ones roll, pitch, yaw; 1 for the others). Plain ints, which numba compiles
# in as constants.
CTL_INTEGRAL = 0
"""Rate integrators, per axis."""
CTL_RATE_PREV = 3
"""Body rates FRD of the previous step [rad/s], per axis (for the D term)."""
CTL_HAS_RATE_PREV = 6
"""1.0 when CTL_RATE_PREV holds a previous step's rates, else 0.0."""
CTL_YAW_LP = 7
"""State of the yaw-torque low-pass."""
CTL_SAT_POS = 8
"""1.0 where the allocator saturated the axis' torque upwards, per axis."""
CTL_SAT_NEG = 11
"""1.0 where the allocator saturated the axis' torque downwards, per axis."""
CTL_THRUST_SHIFTED = 14
"""1.0 when the allocator shifted the collective thrust to fit the torques."""
CTL_RATE_SP = 15
"""The rate setpoint in force at the last step [rad/s], per axis."""
CTL_ACCEL = 18
"""The vehicle's acceleration over the last step [m/s^2], world x, y, z."""
CTL_SIZE = 21
"""Length of the ``ctl`` array."""


def _derivative(x, cmd, prm, d, out):  # noqa: ANN001 - compiled
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    pr, qr, rr = x[10], x[11], x[12]
    o1, o2, o3, o4 = x[13], x[14], x[15], x[16]
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    m = prm[0]
    kf = prm[5]
    lkf = prm[4] * kf
    e1, e2, e3, e4 = w1 * prm[15], w2 * prm[16], w3 * prm[17], w4 * prm[18]
    u1 = kf * (e1 + e2 + e3 + e4)
    u2 = lkf * (e4 - e2)
    u3 = lkf * (e3 - e1)
    u4 = prm[6] * (e1 - e2 + e3 - e4)
    inv_tau = 1.0 / prm[10]
    thrust_acc = u1 / m
    bzx = 2.0 * (qx * qz + qw * qy)
    bzy = 2.0 * (qy * qz - qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    ixx, iyy, izz = prm[1], prm[2], prm[3]
    hr = prm[7] * (o1 - o2 + o3 - o4)
    tau_x = u2 + (iyy - izz) * qr * rr + hr * qr
    tau_y = u3 + (izz - ixx) * pr * rr - hr * pr
    tau_z = u4 + (ixx - iyy) * pr * qr
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = bzx * thrust_acc - prm[11] / m * x[3] + d[0]
    out[4] = bzy * thrust_acc - prm[12] / m * x[4] + d[1]
    out[5] = bzz * thrust_acc - prm[14] - prm[13] / m * x[5] + d[2]
    out[6] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    out[7] = 0.5 * (qw * pr + qy * rr - qz * qr)
    out[8] = 0.5 * (qw * qr - qx * rr + qz * pr)
    out[9] = 0.5 * (qw * rr + qx * qr - qy * pr)
    out[10] = tau_x / ixx + d[3]
    out[11] = tau_y / iyy + d[4]
    out[12] = tau_z / izz + d[5]
    out[13] = (cmd[0] - o1) * inv_tau
    out[14] = (cmd[1] - o2) * inv_tau
    out[15] = (cmd[2] - o3) * inv_tau
    out[16] = (cmd[3] - o4) * inv_tau
    out[17] = prm[6] * (w1 * o1 + w2 * o2 + w3 * o3 + w4 * o4)


def _rk4(x, cmd, prm, h, d0, dm, d1, xn, k1, k2, k3, k4, tmp):  # noqa: ANN001 - compiled
    h2 = 0.5 * h
    n = x.shape[0]
    _derivative(x, cmd, prm, d0, k1)
    for i in range(n):
        tmp[i] = x[i] + h2 * k1[i]
    _derivative(tmp, cmd, prm, dm, k2)
    for i in range(n):
        tmp[i] = x[i] + h2 * k2[i]
    _derivative(tmp, cmd, prm, dm, k3)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    _derivative(tmp, cmd, prm, d1, k4)
    h6 = h / 6.0
    for i in range(n):
        xn[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    q = math.sqrt(xn[6] * xn[6] + xn[7] * xn[7] + xn[8] * xn[8] + xn[9] * xn[9])
    xn[6] /= q
    xn[7] /= q
    xn[8] /= q
    xn[9] /= q


def _mix(t, roll, pitch, yaw, m):  # noqa: ANN001 - compiled
    m[0] = t + 0.5 * pitch - 0.25 * yaw
    m[1] = t - 0.5 * roll + 0.25 * yaw
    m[2] = t - 0.5 * pitch - 0.25 * yaw
    m[3] = t + 0.5 * roll + 0.25 * yaw


def _allocate(thrust, roll, pitch, yaw, m, ctl):  # noqa: ANN001 - compiled
    _mix(thrust, roll, pitch, 0.0, m)
    lo = min(min(m[0], m[1]), min(m[2], m[3]))
    hi = max(max(m[0], m[1]), max(m[2], m[3]))
    spread = hi - lo
    r_scale = 1.0
    if spread > 1.0:
        r_scale = 1.0 / spread
        roll *= r_scale
        pitch *= r_scale
        _mix(thrust, roll, pitch, 0.0, m)
        lo = min(min(m[0], m[1]), min(m[2], m[3]))
        hi = max(max(m[0], m[1]), max(m[2], m[3]))
    shift = 0.0
    if hi > 1.0:
        shift = 1.0 - hi
    elif lo < 0.0:
        shift = -lo
    t = thrust + shift
    _mix(t, roll, pitch, 0.0, m)
    room_up = min(min(1.0 - m[1], 1.0 - m[3]), min(m[0], m[2]))
    room_dn = min(min(m[1], m[3]), min(1.0 - m[0], 1.0 - m[2]))
    y = yaw
    if 0.25 * y > room_up:
        y = 4.0 * max(room_up, 0.0)
    elif -0.25 * y > room_dn:
        y = -4.0 * max(room_dn, 0.0)
    _mix(t, roll, pitch, y, m)
    for i in range(4):
        m[i] = min(1.0, max(0.0, m[i]))
    limited = r_scale < 1.0
    ctl[CTL_SAT_POS] = 1.0 if (limited and roll > 0) else 0.0
    ctl[CTL_SAT_POS + 1] = 1.0 if (limited and pitch > 0) else 0.0
    ctl[CTL_SAT_POS + 2] = 1.0 if y < yaw else 0.0
    ctl[CTL_SAT_NEG] = 1.0 if (limited and roll < 0) else 0.0
    ctl[CTL_SAT_NEG + 1] = 1.0 if (limited and pitch < 0) else 0.0
    ctl[CTL_SAT_NEG + 2] = 1.0 if y > yaw else 0.0
    ctl[CTL_THRUST_SHIFTED] = 1.0 if shift != 0.0 else 0.0


def _offboard_rate_steps(x, n, h, rate_cmd, thrust, prm, gains, ctl, wind):  # noqa: ANN001 - compiled
    xn = np.empty_like(x)
    k1 = np.empty_like(x)
    k2 = np.empty_like(x)
    k3 = np.empty_like(x)
    k4 = np.empty_like(x)
    tmp = np.empty_like(x)
    rate = np.empty(3)
    rate_sp = np.empty(3)
    torque = np.empty(3)
    m = np.empty(4)
    cmd = np.empty(4)
    done = 0
    for step in range(n):
        # Body rates FRD from the paper-frame state.
        rate[0] = x[10]
        rate[1] = -x[11]
        rate[2] = -x[12]
        for i in range(3):
            rate_sp[i] = rate[i] if math.isnan(rate_cmd[i]) else rate_cmd[i]
        for i in range(3):
            e = rate_sp[i] - rate[i]
            accel = 0.0
            if ctl[CTL_HAS_RATE_PREV] != 0.0 and h > 0.0:
                accel = (rate[i] - ctl[CTL_RATE_PREV + i]) / h
            torque[i] = gains[12 + i] * (gains[i] * e + ctl[CTL_INTEGRAL + i] - gains[6 + i] * accel
                                         + gains[9 + i] * rate_sp[i])
            sat_p = ctl[CTL_SAT_POS + i] != 0.0
            sat_n = ctl[CTL_SAT_NEG + i] != 0.0
            if not ((sat_p and e > 0.0) or (sat_n and e < 0.0)):
                r = e / RATE_I_ATTENUATION_RAD_S
                factor = max(0.0, 1.0 - r * r)
                lim = gains[15 + i]
                ctl[CTL_INTEGRAL + i] = max(-lim, min(lim, ctl[CTL_INTEGRAL + i] + factor * gains[3 + i] * e * h))
        for i in range(3):
            ctl[CTL_RATE_PREV + i] = rate[i]
        ctl[CTL_HAS_RATE_PREV] = 1.0
        yaw_t = torque[2]
        a = gains[18]
        if a > 0.0:
            ctl[CTL_YAW_LP] += a * (yaw_t - ctl[CTL_YAW_LP])
            yaw_t = ctl[CTL_YAW_LP]
        _allocate(thrust, torque[0], torque[1], yaw_t, m, ctl)
        for i in range(4):
            cmd[i] = max(prm[9], prm[8] * math.sqrt(m[i]))
        _rk4(x, cmd, prm, h, wind[step, 0], wind[step, 1], wind[step, 2], xn, k1, k2, k3, k4, tmp)
        if xn[2] < 0.0:
            break  # touching down: the reference path handles the ground
        inv_h = 1.0 / h
        for i in range(3):
            ctl[CTL_ACCEL + i] = (xn[3 + i] - x[3 + i]) * inv_h
        for i in range(3):
            ctl[CTL_RATE_SP + i] = rate_sp[i]
        for i in range(x.shape[0]):
            x[i] = xn[i]
        done += 1
    return done


def warm_up() -> None:
    """Compile (or load from numba's cache) before flying, so no step ever waits for it."""
    if offboard_rate_steps is None:
        return
    x = np.zeros(18)
    x[2] = 10.0
    x[6] = 1.0
    prm = np.array([0.65, 7.5e-3, 7.5e-3, 1.3e-2, 0.23, 3.13e-5, 7.5e-7, 6e-5, 400.0, 0.0, 0.02, 0.01, 0.01, 0.01, 9.81, 1.0, 1.0, 1.0, 1.0])
    offboard_rate_steps(x, 1, 1e-3, np.zeros(3), 0.3, prm, np.zeros(19), np.zeros(CTL_SIZE), np.zeros((1, 3, 6)))


if njit is not None:
    _derivative = njit(cache=True)(_derivative)
    _rk4 = njit(cache=True)(_rk4)
    _mix = njit(cache=True)(_mix)
    _allocate = njit(cache=True)(_allocate)
    offboard_rate_steps = njit(cache=True)(_offboard_rate_steps)
    AVAILABLE = True
else:
    offboard_rate_steps = None
    AVAILABLE = False
