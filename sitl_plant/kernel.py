"""Compiled inner loop of the emulated autopilot for the common case (numba).

The plain reference is the composition of :func:`sitl_plant.flightcontrol.rate_control`,
the yaw-torque filter of :meth:`sitl_plant.autopilot.Autopilot._control`,
:func:`sitl_plant.allocation.allocate`, :func:`sitl_plant.allocation.rotor_speed_commands`
and :func:`sitl_plant.dynamics.rk4_step`, stepped one millisecond at a time in
Python. :func:`offboard_rate_steps` fuses them for the case that dominates a
companion-flown flight (armed, airborne, OFFBOARD with a body-rate setpoint held
between two control ticks) and runs several steps per call. :func:`position_steps`
puts :func:`sitl_plant.flightcontrol.position_control`,
:func:`~sitl_plant.flightcontrol.quaternion_from_thrust_and_yaw` and
:func:`~sitl_plant.flightcontrol.attitude_control` in front of the same rate loop and
physics, for the autopilot's own position-controlled modes in the air (Hold, Takeoff,
Land, Return, the failsafe's descent in place) with the position setpoint fixed over
the call. Both mirror the reference operation for operation (``math.hypot`` as
CPython computes it, Python's ``min``/``max``), so both give the same floating-point
results (tests compare them); both stop before a step that ends below the ground,
leaving the controller state as it was before that step. They are used only when
numba is importable and ``SITL_PLANT_PURE_PYTHON`` is not set.

:func:`wind_samples` is :meth:`sitl_plant.vehicle.Vehicle._wind_sample` (per physics step the
disturbance at its start, middle and end) for several steps in one call, for a wind that is a
pure function of time (constants, sines, gusts and their sums, as
:meth:`sitl_plant.disturbance.Wind.terms` lays them out), the reference's operations in its
order (tests compare the floats). Under the paper's wind the four steps of a control tick took
20 us in Python, 2.2 us here. A wind with turbulence keeps the reference path, which draws its
random numbers step by step.

:func:`estimate_attitude` and :func:`estimate_position` are the px4 profile's estimator
(:class:`sitl_plant.estimator.Estimator`, its code the reference) after its time check,
on the normals it drew: the same operations in the same order (Python's float ``%``
included), so the same estimates to the bit (tests compare with ``==``). Per call, with
the draw and the result built, min of 7 timeit, alternated at a load of 2 on 2 cores:
attitude 2.3-3.9 us against 6.6-11.3 us, position 2.1-3.3 us against 9.6-16.3 us.

Array layouts (float64):

* ``x``: the vehicle state of :mod:`sitl_plant.dynamics` (18), updated in place;
* ``prm``: mass, Ixx, Iyy, Izz, arm, kf, km, Jr, omega_max, omega_min, tau, Kdx, Kdy, Kdz, g, and the
  four rotors' efficiencies (19);
* ``gains``: P(3), I(3), D(3), FF(3), K(3), INT_LIM(3), yaw low-pass alpha (0: off) (19);
* ``ctl``: the controller state the kernel and its caller
  (:meth:`sitl_plant.autopilot.Autopilot._advance_compiled`) share, updated in
  place, laid out by the ``CTL_*`` offsets below (:data:`CTL_SIZE` values);
* ``wind``: disturbance accelerations per step at its start, middle and end (n, 3, 6);
* ``nav`` (position modes): position setpoint NED [m] (3, NaN: velocity only), velocity
  feed-forward NED [m/s] (3), -sin and cos of the held heading, flies on the estimate
  (0/1), the estimate's NED position [m] (3) and velocity [m/s] (3), stop at the Takeoff
  altitude (0/1), its tolerance [m] (17);
* ``pg`` (position modes): MPC_XY_P, MPC_Z_P, the velocity PID's xy P, I, D and z P, I, D,
  MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN, hover, minimum and maximum thrust,
  the largest horizontal acceleration ``g tan(MPC_TILTMAX_AIR)`` [m/s^2], the attitude P
  gains (3), the rate limits [rad/s] (3) (21);
* ``pctl`` (position modes): velocity integral (3), previous velocity (3), has previous
  velocity, thrust and attitude setpoint (4, NED) of the last step (12), updated in place;
* ``s`` (estimator): its error processes' parameters and states and the altitude bias, laid
  out by the ``EST_*`` offsets below (:data:`EST_SIZE` values), updated in place.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mavwire.px4 import RATE_I_ATTENUATION_RAD_S
from sitl_plant.airframe import QuadParams
from sitl_plant.disturbance import TERM_CONSTANT, TERM_SINE

njit: Callable[..., Any] | None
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
NAV_SIZE = 17
POS_GAINS_SIZE = 21
PCTL_SIZE = 12


# The estimator's array (:class:`sitl_plant.estimator.Estimator`): its error processes' parameters and
# states, where each block starts. A cascade of order k takes 2 + k values (rate a [1/s], the first
# stage's std, the stages x1..xk), a first-order process 3 (time constant [s], std, value).
EST_TILT = 0
"""The slow roll and pitch errors: two cascades of order 2 [rad]."""
EST_TILT_WANDER = 8
"""The roll and pitch errors' first-order parts [rad], two processes."""
EST_YAW = 14
"""The yaw error, first order [rad]."""
EST_ATTITUDE_WHITE = 17
"""Std of the white noise on each Euler angle [rad]."""
EST_RATE_WHITE = 18
"""Std of the white noise on each body rate [rad/s]."""
EST_ALT = 19
"""The altitude drift: a cascade of order 3 [m]."""
EST_XY = 24
"""The north and east drifts: two cascades of order 3 [m]."""
EST_ALT_WANDER = 34
"""The altitude wander: a cascade of order 2 [m]."""
EST_ALT_NOISE = 38
"""The altitude error of the position alone: a cascade of order 2 [m]."""
EST_BIAS = 42
"""The altitude bias [m]."""
EST_GROUND_OFFSET = 43
"""The bias' target on the ground [m]."""
EST_FLIGHT_BIAS = 44
"""The bias' target in the air [m]."""
EST_BIAS_TAU = 45
"""The bias' time constant [s]."""
EST_SIZE = 46
"""Length of the estimator's array."""


def _derivative(x, cmd, prm, d, out):  # noqa: ANN001 - compiled
    o1, o2, o3, o4 = x[13], x[14], x[15], x[16]
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    kf = prm[5]
    lkf = prm[4] * kf
    e1, e2, e3, e4 = w1 * prm[15], w2 * prm[16], w3 * prm[17], w4 * prm[18]
    _body_derivative(x, kf * (e1 + e2 + e3 + e4), lkf * (e4 - e2), lkf * (e3 - e1), prm[6] * (e1 - e2 + e3 - e4),
                     prm, d, out)
    inv_tau = 1.0 / prm[10]
    out[13] = (cmd[0] - o1) * inv_tau
    out[14] = (cmd[1] - o2) * inv_tau
    out[15] = (cmd[2] - o3) * inv_tau
    out[16] = (cmd[3] - o4) * inv_tau


def _derivative_applied(x, u, prm, d, out):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.dynamics.derivative` with a directly applied wrench ``u`` (4): the rotors hold."""
    _body_derivative(x, u[0], u[1], u[2], u[3], prm, d, out)
    for i in range(13, 17):
        out[i] = 0.0


def _body_derivative(x, u1, u2, u3, u4, prm, d, out):  # noqa: ANN001 - compiled
    """The rigid body's derivative under the wrench (u1 [N], u2..u4 [N m]) and the rotors' power."""
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    pr, qr, rr = x[10], x[11], x[12]
    o1, o2, o3, o4 = x[13], x[14], x[15], x[16]
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    m = prm[0]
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
    out[17] = prm[6] * (w1 * o1 + w2 * o2 + w3 * o3 + w4 * o4)


def _rk4(x, cmd, prm, h, d0, dm, d1, xn, k1, k2, k3, k4, tmp, applied=False):  # noqa: ANN001 - compiled
    """One RK4 step of ``x`` into ``xn``: rotor commands ``cmd``, or with ``applied`` the wrench ``cmd``."""
    h2 = 0.5 * h
    n = x.shape[0]
    _stage(x, cmd, prm, d0, k1, applied)
    for i in range(n):
        tmp[i] = x[i] + h2 * k1[i]
    _stage(tmp, cmd, prm, dm, k2, applied)
    for i in range(n):
        tmp[i] = x[i] + h2 * k2[i]
    _stage(tmp, cmd, prm, dm, k3, applied)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    _stage(tmp, cmd, prm, d1, k4, applied)
    h6 = h / 6.0
    for i in range(n):
        xn[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    q = math.sqrt(xn[6] * xn[6] + xn[7] * xn[7] + xn[8] * xn[8] + xn[9] * xn[9])
    xn[6] /= q
    xn[7] /= q
    xn[8] /= q
    xn[9] /= q


def _stage(x, cmd, prm, d, out, applied):  # noqa: ANN001 - compiled
    if applied:
        _derivative_applied(x, cmd, prm, d, out)
    else:
        _derivative(x, cmd, prm, d, out)


def _rk4_step(x, cmd, applied, prm, h, wind, xn):  # noqa: ANN001 - compiled
    k1 = np.empty_like(x)
    k2 = np.empty_like(x)
    k3 = np.empty_like(x)
    k4 = np.empty_like(x)
    tmp = np.empty_like(x)
    _rk4(x, cmd, prm, h, wind[0], wind[1], wind[2], xn, k1, k2, k3, k4, tmp, applied)


def _mix(t, roll, pitch, yaw, m):  # noqa: ANN001 - compiled
    m[0] = t + 0.5 * pitch - 0.25 * yaw
    m[1] = t - 0.5 * roll + 0.25 * yaw
    m[2] = t - 0.5 * pitch - 0.25 * yaw
    m[3] = t + 0.5 * roll + 0.25 * yaw


def _desaturation_gain(m, v):  # noqa: ANN001 - compiled
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        if abs(v[i]) < 0.2:
            continue
        if m[i] < 0.0:
            k = -m[i] / v[i]
        elif m[i] > 1.0:
            k = (1.0 - m[i]) / v[i]
        else:
            continue
        k_min = min(k_min, k)
        k_max = max(k_max, k)
    return k_min + k_max


def _desaturate(m, v, reduce_only):  # noqa: ANN001 - compiled
    gain = _desaturation_gain(m, v)
    if reduce_only and gain > 0.0:
        return 0.0
    for i in range(4):
        m[i] += gain * v[i]
    half = 0.5 * _desaturation_gain(m, v)
    for i in range(4):
        m[i] += half * v[i]
    return gain + half


def _allocate(thrust, roll, pitch, yaw, m, ctl):  # noqa: ANN001 - compiled
    _mix(thrust, roll, pitch, 0.0, m)
    shift = _desaturate(m, (1.0, 1.0, 1.0, 1.0), True)
    roll_applied = roll + _desaturate(m, (0.0, -0.5, 0.0, 0.5), False)
    pitch_applied = pitch + _desaturate(m, (0.5, 0.0, -0.5, 0.0), False)
    t = thrust + shift
    room_up = min(min(1.0 - m[1], 1.0 - m[3]), min(m[0], m[2]))
    room_dn = min(min(m[1], m[3]), min(1.0 - m[0], 1.0 - m[2]))
    y = yaw
    if 0.25 * y > room_up:
        y = 4.0 * max(room_up, 0.0)
    elif -0.25 * y > room_dn:
        y = -4.0 * max(room_dn, 0.0)
    _mix(t, roll_applied, pitch_applied, y, m)
    for i in range(4):
        m[i] = min(1.0, max(0.0, m[i]))
    ctl[CTL_SAT_POS] = 1.0 if roll_applied < roll else 0.0
    ctl[CTL_SAT_POS + 1] = 1.0 if pitch_applied < pitch else 0.0
    ctl[CTL_SAT_POS + 2] = 1.0 if y < yaw else 0.0
    ctl[CTL_SAT_NEG] = 1.0 if roll_applied > roll else 0.0
    ctl[CTL_SAT_NEG + 1] = 1.0 if pitch_applied > pitch else 0.0
    ctl[CTL_SAT_NEG + 2] = 1.0 if y > yaw else 0.0
    ctl[CTL_THRUST_SHIFTED] = 1.0 if shift != 0.0 else 0.0


def _rate_step(x, h, rate, rate_sp, thrust, prm, gains, ctl, wind, xn, k1, k2, k3, k4, tmp, torque, m, cmd):  # noqa: ANN001
    """Rate PID, yaw-torque filter, allocation, rotor commands and one RK4 step of ``x`` into ``xn``."""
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
    _rk4(x, cmd, prm, h, wind[0], wind[1], wind[2], xn, k1, k2, k3, k4, tmp)


def _accept_step(x, xn, h, rate_sp, ctl):  # noqa: ANN001 - compiled
    inv_h = 1.0 / h
    ctl[CTL_ACCEL] = (xn[3] - x[3]) * inv_h
    ctl[CTL_ACCEL + 1] = (xn[4] - x[4]) * inv_h
    ctl[CTL_ACCEL + 2] = (xn[5] - x[5]) * inv_h
    for i in range(3):
        ctl[CTL_RATE_SP + i] = rate_sp[i]
    for i in range(x.shape[0]):
        x[i] = xn[i]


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
    saved = np.empty_like(ctl)
    done = 0
    for step in range(n):
        # Body rates FRD from the paper-frame state.
        rate[0] = x[10]
        rate[1] = -x[11]
        rate[2] = -x[12]
        for i in range(3):
            rate_sp[i] = rate[i] if math.isnan(rate_cmd[i]) else rate_cmd[i]
        saved[:] = ctl
        _rate_step(x, h, rate, rate_sp, thrust, prm, gains, ctl, wind[step], xn, k1, k2, k3, k4, tmp, torque, m, cmd)
        if xn[2] < 0.0:
            ctl[:] = saved
            break  # touching down: the reference path handles the ground (and runs this step again)
        _accept_step(x, xn, h, rate_sp, ctl)
        done += 1
    return done


def _pmin(a, b):  # noqa: ANN001 - compiled
    """Python's ``min(a, b)``: the first unless the second is smaller."""
    return b if b < a else a


def _pmax(a, b):  # noqa: ANN001 - compiled
    """Python's ``max(a, b)``: the first unless the second is larger."""
    return b if b > a else a


def _split(x):  # noqa: ANN001 - compiled
    t = x * 134217729.0  # Veltkamp's constant, 2**27 + 1
    hi = t - (t - x)
    return hi, x - hi


def _mul_exact(x, y):  # noqa: ANN001 - compiled
    """Dekker's product: (hi, lo) with hi + lo == x * y exactly."""
    xh, xl = _split(x)
    yh, yl = _split(y)
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    return z, p - z + q + xl * yl


def _hypot(a, b):  # noqa: ANN001 - compiled
    """CPython's ``math.hypot(a, b)`` to the last bit (its vector_norm); the C library's differs by an ulp at times."""
    a = abs(a)
    b = abs(b)
    mx = 0.0
    if a > mx:
        mx = a
    if b > mx:
        mx = b
    if math.isinf(mx):
        return mx
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    factor = 1.0
    _, e = math.frexp(mx)
    if e < -1023:  # subnormal: scale to normal first, as CPython does
        dbl_min = 2.2250738585072014e-308
        a /= dbl_min
        b /= dbl_min
        mx /= dbl_min
        factor = dbl_min
        _, e = math.frexp(mx)
    scale = math.ldexp(1.0, -e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for v in (a, b):
        v *= scale
        hi, lo = _mul_exact(v, v)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    r = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _mul_exact(-r, r)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    d = csum - 1.0 + (frac1 + frac2)
    r += d / (2.0 * r)
    return factor * (r / scale)


def _position_control(pg, nav, pos, vel, h, g, pctl, direction):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.flightcontrol.position_control`: the thrust direction into ``direction``; returns the thrust."""
    vsp0 = nav[3] if math.isnan(nav[0]) else pg[0] * (nav[0] - pos[0]) + nav[3]
    vsp1 = nav[4] if math.isnan(nav[1]) else pg[0] * (nav[1] - pos[1]) + nav[4]
    vsp2 = nav[5] if math.isnan(nav[2]) else pg[1] * (nav[2] - pos[2]) + nav[5]
    hv = _hypot(vsp0, vsp1)
    if hv > pg[8]:
        vsp0 *= pg[8] / hv
        vsp1 *= pg[8] / hv
    vsp2 = _pmax(-pg[9], _pmin(pg[10], vsp2))
    e0 = vsp0 - vel[0]
    e1 = vsp1 - vel[1]
    e2 = vsp2 - vel[2]
    dv0 = dv1 = dv2 = 0.0
    if pctl[6] != 0.0 and h > 0.0:
        dv0 = (vel[0] - pctl[3]) / h
        dv1 = (vel[1] - pctl[4]) / h
        dv2 = (vel[2] - pctl[5]) / h
    acc0 = pg[2] * e0 + pctl[0] - pg[4] * dv0
    acc1 = pg[2] * e1 + pctl[1] - pg[4] * dv1
    acc2 = pg[5] * e2 + pctl[2] - pg[7] * dv2
    fx, fy, fz = acc0, acc1, -g
    horiz = _hypot(fx, fy)
    max_h = pg[14]
    if horiz > max_h:
        fx *= max_h / horiz
        fy *= max_h / horiz
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    direction[0] = fx / norm
    direction[1] = fy / norm
    direction[2] = fz / norm
    thrust = pg[11] * (1.0 - acc2 / g) / -direction[2]
    thrust = _pmax(pg[12], _pmin(pg[13], thrust))
    if (thrust <= pg[12] and e2 >= 0.0) or (thrust >= pg[13] and e2 <= 0.0):
        e2 = 0.0
    pctl[0] = _pmax(-g, _pmin(g, pctl[0] + pg[3] * e0 * h))
    pctl[1] = _pmax(-g, _pmin(g, pctl[1] + pg[3] * e1 * h))
    pctl[2] = _pmax(-g, _pmin(g, pctl[2] + pg[6] * e2 * h))
    pctl[3] = vel[0]
    pctl[4] = vel[1]
    pctl[5] = vel[2]
    pctl[6] = 1.0
    return thrust


def _quaternion_from_thrust_and_yaw(d, ycx, ycy, q):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.flightcontrol.quaternion_from_thrust_and_yaw` with the heading's (-sin, cos) given."""
    zx, zy, zz = -d[0], -d[1], -d[2]
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    ycz = 0.0
    xx, xy, xz = ycy * zz - ycz * zy, ycz * zx - ycx * zz, ycx * zy - ycy * zx
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    m00, m11, m22 = xx, yy, zz
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q[0], q[1], q[2], q[3] = 0.25 * s, (yz - zy) / s, (zx - xz) / s, (xy - yx) / s
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q[0], q[1], q[2], q[3] = (yz - zy) / s, 0.25 * s, (yx + xy) / s, (zx + xz) / s
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q[0], q[1], q[2], q[3] = (zx - xz) / s, (yx + xy) / s, 0.25 * s, (zy + yz) / s
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q[0], q[1], q[2], q[3] = (xy - yx) / s, (zx + xz) / s, (zy + yz) / s, 0.25 * s


def _attitude_control(x, q_sp, pg, rate_sp):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.flightcontrol.attitude_control` without feed-forward, from the paper-frame state."""
    aw, ax, ay, az = x[6], -x[7], x[8], x[9]  # conjugate of the NED attitude (w, x, -y, -z)
    bw, bx, by, bz = q_sp[0], q_sp[1], q_sp[2], q_sp[3]
    qe0 = aw * bw - ax * bx - ay * by - az * bz
    qe1 = aw * bx + ax * bw + ay * bz - az * by
    qe2 = aw * by - ax * bz + ay * bw + az * bx
    qe3 = aw * bz + ax * by - ay * bx + az * bw
    s = 2.0 if qe0 >= 0.0 else -2.0
    rate_sp[0] = _pmax(-pg[18], _pmin(pg[18], pg[15] * s * qe1 + 0.0))
    rate_sp[1] = _pmax(-pg[19], _pmin(pg[19], pg[16] * s * qe2 + 0.0))
    rate_sp[2] = _pmax(-pg[20], _pmin(pg[20], pg[17] * s * qe3 + 0.0))


def _position_steps(x, n, h, nav, prm, gains, pg, ctl, pctl, wind):  # noqa: ANN001 - compiled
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
    pos = np.empty(3)
    vel = np.empty(3)
    direction = np.empty(3)
    q_sp = np.empty(4)
    saved = np.empty_like(ctl)
    saved_p = np.empty_like(pctl)
    g = prm[14]
    done = 0
    for step in range(n):
        if nav[8] != 0.0:  # flying on the estimate: it holds still between two of them
            for i in range(3):
                pos[i] = nav[9 + i]
                vel[i] = nav[12 + i]
        else:
            pos[0], pos[1], pos[2] = x[0], -x[1], -x[2]
            vel[0], vel[1], vel[2] = x[3], -x[4], -x[5]
        if nav[15] != 0.0 and abs(pos[2] - nav[2]) < nav[16]:
            break  # Takeoff has reached its altitude: the commander hands over to Hold
        saved[:] = ctl
        saved_p[:] = pctl
        thrust = _position_control(pg, nav, pos, vel, h, g, pctl, direction)
        _quaternion_from_thrust_and_yaw(direction, nav[6], nav[7], q_sp)
        _attitude_control(x, q_sp, pg, rate_sp)
        rate[0] = x[10]
        rate[1] = -x[11]
        rate[2] = -x[12]
        _rate_step(x, h, rate, rate_sp, thrust, prm, gains, ctl, wind[step], xn, k1, k2, k3, k4, tmp, torque, m, cmd)
        if xn[2] < 0.0:
            ctl[:] = saved
            pctl[:] = saved_p
            break  # touching down: the reference path handles the ground (and runs this step again)
        _accept_step(x, xn, h, rate_sp, ctl)
        pctl[7] = thrust
        for i in range(4):
            pctl[8 + i] = q_sp[i]
        done += 1
    return done


def _cascade_step(s, i, order, h, n):  # noqa: ANN001 - compiled
    """:meth:`sitl_plant.estimator._Cascade.step` of the cascade of ``order`` stages at ``s[i]``, in place."""
    a = s[i]
    x = i + 2
    phi = math.exp(-a * h)
    x1 = phi * s[x] + s[i + 1] * math.sqrt(1.0 - phi * phi) * n
    ah = a * h
    for k in range(order - 1, 0, -1):  # the last stage first: each reads the stages before it as they were
        acc, term = 0.0, 1.0
        for j in range(k, 0, -1):
            acc += (s[x + j] - x1) * term
            term *= ah / (k - j + 1)
        s[x + k] = x1 + phi * acc
    s[x] = x1


def _cascade_rate(s, i, order):  # noqa: ANN001 - compiled
    """:attr:`sitl_plant.estimator._Cascade.rate` of the cascade at ``s[i]``."""
    return s[i] * (s[i + order] - s[i + order + 1])


def _gauss_markov_step(s, i, h, n):  # noqa: ANN001 - compiled
    """:meth:`sitl_plant.estimator._GaussMarkov.step` of the process at ``s[i]``, in place."""
    phi = math.exp(-h / s[i])
    s[i + 2] = phi * s[i + 2] + s[i + 1] * math.sqrt(1.0 - phi * phi) * n


def _wrap_angle(a):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.estimator._wrap` (numba's float ``%`` is Python's: the divisor's sign)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _euler_to_quaternion(roll, pitch, yaw):  # noqa: ANN001 - compiled
    """:func:`sitl_plant.estimator.euler_to_quaternion`."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _estimate_attitude(s, h, n, euler, rates):  # noqa: ANN001 - compiled
    """:meth:`sitl_plant.estimator.Estimator.attitude` after its time check: the error processes
    stepped by ``h`` [s] (none if 0) with ``n[0:5]``, the white noise from ``n[5:11]``.
    Returns the Euler angles, quaternion and body rates."""
    if h > 0.0:
        _cascade_step(s, EST_TILT, 2, h, n[0])
        _cascade_step(s, EST_TILT + 4, 2, h, n[1])
        _gauss_markov_step(s, EST_TILT_WANDER, h, n[2])
        _gauss_markov_step(s, EST_TILT_WANDER + 3, h, n[3])
        _gauss_markov_step(s, EST_YAW, h, n[4])
    e_roll = s[EST_TILT + 3] + s[EST_TILT_WANDER + 2]
    e_pitch = s[EST_TILT + 7] + s[EST_TILT_WANDER + 5]
    e_yaw = s[EST_YAW + 2]
    w = s[EST_ATTITUDE_WHITE]
    roll = euler[0] + e_roll + w * n[5]
    pitch = euler[1] + e_pitch + w * n[6]
    yaw = _wrap_angle(euler[2] + e_yaw + w * n[7])
    r = s[EST_RATE_WHITE]
    return ((roll, pitch, yaw), _euler_to_quaternion(roll, pitch, yaw),
            (rates[0] + r * n[8], rates[1] + r * n[9], rates[2] + r * n[10]))


def _estimate_position(s, h, n, position, velocity, landed):  # noqa: ANN001 - compiled
    """:meth:`sitl_plant.estimator.Estimator.position` after its time check: the bias and the
    error processes stepped by ``h`` [s] with ``n[0:5]`` (none, and ``n`` unread, if 0).
    Returns the position and velocity."""
    target = s[EST_GROUND_OFFSET] if landed else s[EST_FLIGHT_BIAS]
    bias_rate = 0.0
    if h > 0.0:
        tau = s[EST_BIAS_TAU]
        phi = math.exp(-h / tau)
        s[EST_BIAS] = target + (s[EST_BIAS] - target) * phi
        bias_rate = (target - s[EST_BIAS]) / tau
        _cascade_step(s, EST_ALT, 3, h, n[0])
        _cascade_step(s, EST_XY, 3, h, n[1])
        _cascade_step(s, EST_XY + 5, 3, h, n[2])
        _cascade_step(s, EST_ALT_WANDER, 2, h, n[3])
        _cascade_step(s, EST_ALT_NOISE, 2, h, n[4])
    up_err = s[EST_BIAS] + s[EST_ALT + 4] + s[EST_ALT_WANDER + 3] + s[EST_ALT_NOISE + 3]
    up_rate = bias_rate + _cascade_rate(s, EST_ALT, 3) + _cascade_rate(s, EST_ALT_WANDER, 2)
    return ((position[0] + s[EST_XY + 4], position[1] + s[EST_XY + 9], position[2] - up_err),
            (velocity[0] + _cascade_rate(s, EST_XY, 3), velocity[1] + _cascade_rate(s, EST_XY + 5, 3),
             velocity[2] - up_rate))


def _term(kind, p1, p2, p3, p4, t):  # noqa: ANN001 - compiled
    """One model's value at ``t`` (as :class:`~sitl_plant.disturbance.Constant`, ``Sine``, ``StepGust``)."""
    if kind == TERM_CONSTANT:
        return p1
    if kind == TERM_SINE:
        return p1 * math.sin(2.0 * math.pi * p2 * t + p3) + p4
    tau = t - p2
    if tau < 0.0 or tau >= p3:
        return 0.0
    edge = p3 - tau if p3 - tau < tau else tau  # Python's min(tau, p3 - tau)
    if p4 > 0.0 and edge < p4:
        return 0.5 * p1 * (1.0 - math.cos(math.pi * edge / p4))
    return p1


def _accel(terms, t, out):  # noqa: ANN001 - compiled
    """The six accelerations at ``t`` into ``out`` (6,): :meth:`Wind.accel` (a sum as Python's ``sum``)."""
    for a in range(6):
        out[a] = 0.0
    i = 0
    n = terms.shape[0]
    while i < n:
        axis = int(terms[i, 0])
        count = int(terms[i, 1])
        if count == 1:
            out[axis] = _term(terms[i, 2], terms[i, 3], terms[i, 4], terms[i, 5], terms[i, 6], t)
        else:
            acc = 0.0
            for j in range(i, i + count):
                acc += _term(terms[j, 2], terms[j, 3], terms[j, 4], terms[j, 5], terms[j, 6], t)
            out[axis] = acc
        i += count


def _wind_samples(terms, k0, h, out):  # noqa: ANN001 - compiled
    """Fill ``out`` (n, 3, 6) with the samples of the steps whose wind clock count starts at
    ``k0`` (negative: before the wind starts, calm), ``h`` the step [s]."""
    for j in range(out.shape[0]):
        k = k0 + j
        if k < 0:
            for s in range(3):
                for a in range(6):
                    out[j, s, a] = 0.0
            continue
        tw = k * h
        _accel(terms, tw, out[j, 0])
        _accel(terms, tw + 0.5 * h, out[j, 1])
        _accel(terms, tw + h, out[j, 2])


def physics_params(p: QuadParams, efficiency: Sequence[float] = (1.0, 1.0, 1.0, 1.0)) -> np.ndarray:
    """The ``prm`` array (see the module doc) of airframe ``p`` with per-rotor ``efficiency`` (4, in [0, 1])."""
    return np.array([p.mass_kg, p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.arm_length_m, p.kf_n_s2, p.km_n_m_s2,
                     p.jr_kg_m2, p.omega_max_rad_s, p.omega_min_rad_s, p.motor_tau_s, p.drag_x_n_s_m,
                     p.drag_y_n_s_m, p.drag_z_n_s_m, p.gravity_m_s2, *efficiency], dtype=float)


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel of the plant before flying, so no step
    ever waits for one."""
    if offboard_rate_steps is None:
        return
    x = np.zeros(18)
    x[2] = 10.0
    x[6] = 1.0
    prm = np.array([0.65, 7.5e-3, 7.5e-3, 1.3e-2, 0.23, 3.13e-5, 7.5e-7, 6e-5, 400.0, 0.0, 0.02, 0.01, 0.01, 0.01, 9.81,
                    1.0, 1.0, 1.0, 1.0])
    offboard_rate_steps(x, 1, 1e-3, np.zeros(3), 0.3, prm, np.zeros(19), np.zeros(CTL_SIZE), np.zeros((1, 3, 6)))
    pg = np.ones(POS_GAINS_SIZE)
    nav = np.zeros(NAV_SIZE)
    nav[7] = 1.0  # heading north
    position_steps(x, 1, 1e-3, nav, prm, np.zeros(19), pg, np.zeros(CTL_SIZE), np.zeros(PCTL_SIZE),
                   np.zeros((1, 3, 6)))
    for applied in (False, True):
        rk4_step(x, np.zeros(4), applied, prm, 1e-3, np.zeros((3, 6)), np.empty(18))
    est = np.ones(EST_SIZE)
    estimate_attitude(est, 4e-3, np.zeros(11), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for landed in (False, True):
        estimate_position(est, 8e-3, np.zeros(5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), landed)
    wind_samples(np.array([[0.0, 1.0, 1.0, 0.5, 0.5, 0.0, 0.0]]), 0, 1e-3, np.empty((1, 3, 6)))


if njit is not None:
    _body_derivative = njit(cache=True)(_body_derivative)
    _derivative = njit(cache=True)(_derivative)
    _derivative_applied = njit(cache=True)(_derivative_applied)
    _stage = njit(cache=True)(_stage)
    _rk4 = njit(cache=True)(_rk4)
    _mix = njit(cache=True)(_mix)
    _desaturation_gain = njit(cache=True)(_desaturation_gain)
    _desaturate = njit(cache=True)(_desaturate)
    _allocate = njit(cache=True)(_allocate)
    _rate_step = njit(cache=True)(_rate_step)
    _accept_step = njit(cache=True)(_accept_step)
    _pmin = njit(cache=True)(_pmin)
    _pmax = njit(cache=True)(_pmax)
    _split = njit(cache=True)(_split)
    _mul_exact = njit(cache=True)(_mul_exact)
    _hypot = njit(cache=True)(_hypot)
    _position_control = njit(cache=True)(_position_control)
    _quaternion_from_thrust_and_yaw = njit(cache=True)(_quaternion_from_thrust_and_yaw)
    _attitude_control = njit(cache=True)(_attitude_control)
    offboard_rate_steps = njit(cache=True)(_offboard_rate_steps)
    position_steps = njit(cache=True)(_position_steps)
    rk4_step = njit(cache=True)(_rk4_step)
    _cascade_step = njit(cache=True)(_cascade_step)
    _cascade_rate = njit(cache=True)(_cascade_rate)
    _gauss_markov_step = njit(cache=True)(_gauss_markov_step)
    _wrap_angle = njit(cache=True)(_wrap_angle)
    _euler_to_quaternion = njit(cache=True)(_euler_to_quaternion)
    estimate_attitude = njit(cache=True)(_estimate_attitude)
    estimate_position = njit(cache=True)(_estimate_position)
    _term = njit(cache=True)(_term)
    _accel = njit(cache=True)(_accel)
    wind_samples = njit(cache=True)(_wind_samples)
    AVAILABLE = True
else:
    offboard_rate_steps = None
    wind_samples = None
    position_steps = None
    rk4_step = None
    estimate_attitude = None
    estimate_position = None
    AVAILABLE = False
