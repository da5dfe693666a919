"""The flight controller compiled (numba): one call per control step for all four channels.

:func:`companion.control.flight.step` stays the reference and the fallback: the functions
here mirror it operation for operation (its channel laws of ``itsmc3``, ``smc`` and ``pid``,
the rotor-speed estimate and the channel plants), so that both give the same floating-point
results, bit for bit (tests/unit/test_control_kernel.py). The ideal path's batch kernel
(``mission.batch``) flies the same channel laws. They are compiled when numba is importable
and ``COMPANION_PURE_PYTHON`` is not set; otherwise the same functions run as plain Python.

Array layouts (float64):

* ``model`` (:data:`MODEL_SIZE`): :class:`~companion.control.flight.VehicleModel`'s fields
  in declaration order (mass, Ixx, Iyy, Izz, arm, kf, km, Jr, drag z, g, thrust min, thrust
  max, torque max roll, pitch, yaw, tilt max), then the exponents 2/3 and 1/2 of the
  twisting law, passed in so that the compiler cannot turn ``pow(xi, 0.5)`` into ``sqrt``
  (which rounds differently from the C library's ``pow``, which Python calls);
* ``gains`` (4, :data:`GAINS_SIZE`): per channel (z, roll, pitch, yaw) the fields of the
  controller's gains dataclass in declaration order, booleans as 0/1, zero-padded;
* ``state`` (:data:`STATE_SIZE`): per channel :data:`CHANNEL_STATE` values (3-ITSMC: the
  surface integral, omega, phi_prev, whether phi_prev is set, the previous reference x,
  x_dot, x_ddot, whether it is set; PID: the integral, the previous rate, whether it is
  set, the held derivative, the time since the rate last changed; SMC: none), then the
  previous command U1..U4 and whether it is set;
* ``meas``: :class:`~companion.control.flight.VehicleState`'s 8 fields in order, a plain tuple;
* ``ref``: per channel the reference (x, x_dot, x_ddot), a plain tuple of four tuples;
* ``cmd`` (4, :data:`CMD_SIZE`): per channel :class:`~companion.control.common.ChannelCommand`'s
  fields in order (u, u_unsat, e, s, s_dot, xi, omega).

:func:`px4_setpoint` is ``companion.actuation.to_setpoint`` (PX4's rate loop inverted: the
command to a rate and thrust setpoint) on the same terms.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.actuation import YAW_TORQUE_TAU_S
from companion.control.pid import DERIV_HOLD_MAX_S
from mavwire.px4 import RATE_I_ATTENUATION_RAD_S

njit: Callable[..., Any] | None
try:  # numba is a dependency; the plain path stays the reference and the fallback.
    if os.environ.get("COMPANION_PURE_PYTHON"):
        raise ImportError("disabled by COMPANION_PURE_PYTHON")
    from numba import njit
except ImportError:  # pragma: no cover - the pure-Python fallback
    njit = None

LAW_ITSMC3, LAW_ITSMC3_PAPER, LAW_SMC, LAW_PID = 0, 1, 2, 3
LAW = {"itsmc3": LAW_ITSMC3, "itsmc3-paper": LAW_ITSMC3_PAPER, "smc": LAW_SMC, "smc-bl": LAW_SMC, "pid": LAW_PID}
"""Kernel law per controller name (smc-bl is smc with its boundary gain)."""
MODEL_SIZE = 18
GAINS_SIZE = 9
"""The widest gain set: Itsmc3Gains' nine fields."""
CHANNEL_STATE = 8
U_PREV = 4 * CHANNEL_STATE
"""Index of the previous command in ``state``; ``state[U_PREV + 4]`` says whether it is set."""
STATE_SIZE = U_PREV + 5
CMD_SIZE = 7


def sig(x, a):  # noqa: ANN001, ANN201 - compiled
    """``|x|^a sign(x)`` (common.sig)."""
    if x > 0.0:
        return x**a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


def sgn(x):  # noqa: ANN001, ANN201
    """sign(x) with sign(0) = 0 (common.sign)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def clip(u, lo, hi):  # noqa: ANN001, ANN201
    return lo if u < lo else (hi if u > hi else u)


def cond(value, inc, u_unsat, lo, hi, gain_sign):  # noqa: ANN001, ANN201
    """common.integrate_conditionally."""
    push = inc * gain_sign
    if (u_unsat > hi and push > 0.0) or (u_unsat < lo and push < 0.0):
        return value
    return value + inc


def terminal_power(e, alpha, eps, out):  # noqa: ANN001, ANN201
    """itsmc3.terminal_power into ``out`` (value, derivative)."""
    ae = abs(e)
    if ae >= eps:
        p = ae**alpha
        out[0] = p if e > 0.0 else -p
        out[1] = alpha * p / ae
        return
    ea = eps ** (alpha - 1.0)
    a = 0.5 * (3.0 - alpha) * ea
    b = 0.5 * (alpha - 1.0) * ea / (eps * eps)
    out[0] = e * (a + b * e * e)
    out[1] = a + 3.0 * b * e * e


def command(cmd, u, u_unsat, e, s, s_dot, xi, omega):  # noqa: ANN001, ANN201
    """A ChannelCommand's fields into the row ``cmd``."""
    cmd[0] = u
    cmd[1] = u_unsat
    cmd[2] = e
    cmd[3] = s
    cmd[4] = s_dot
    cmd[5] = xi
    cmd[6] = omega


def itsmc3(corrected, g, st, x, xd, f0, b0, lo, hi, rx, rxd, rxdd, dt, tp, powers, cmd):  # noqa: ANN001, ANN201
    """One 3-ITSMC channel step (itsmc3.step_corrected or step_paper); ``st`` (the channel's
    state, see the module docstring) is advanced in place, ``cmd`` filled. Returns u."""
    c1, c2, alpha, k1, k2, k3, eps = g[0], g[1], g[2], g[3], g[4], g[5], g[6]
    e = x - rx
    e_dot = xd - rxd
    if corrected:
        terminal_power(e, alpha, eps, tp)
        phi = tp[0]
        dphi = tp[1]
        if g[7] != 0.0:
            if st[3] == 0.0:
                st[0] = -c1 * e / c2
            elif st[7] != 0.0:
                jump = (rx - st[4]) - 0.5 * (rxd + st[5]) * dt - (rxdd - st[6]) * dt * dt / 12.0
                if not abs(jump) > 1e-9 + 1e-6 * abs(rx):
                    jump = 0.0
                if jump != 0.0:
                    st[0] = st[0] + c1 * jump / c2
                    st[2] = phi
        accel_ff = rxdd - f0 - (c2 / c1) * dphi * e_dot
    else:
        phi = sig(e, alpha)
        ratio = c2 / c1
        accel_ff = rxdd - f0 + alpha * ratio * ratio * sig(e, 2.0 * alpha - 1.0)
    phi_prev = phi if st[3] == 0.0 else st[2]
    d_integral = 0.5 * (phi_prev + phi) * dt
    integral = st[0] + d_integral
    s = c1 * e + c2 * integral
    s_dot = c1 * e_dot + c2 * phi
    xi = s_dot + k3 * sig(s, powers[0])
    layer = g[8]
    if abs(xi) < layer:
        root = xi / math.sqrt(layer)
        switch = xi / layer
    else:
        root = sig(xi, powers[1])
        switch = 1.0 if xi > 0.0 else (-1.0 if xi < 0.0 else 0.0)
    omega = st[1]
    v = -k1 * root + omega
    u_unsat = (accel_ff + v) / b0
    u = clip(u_unsat, lo, hi)
    d_omega = -k2 * switch * dt
    st[1] = cond(omega, d_omega, u_unsat, lo, hi, 1.0)
    st[0] = cond(st[0], d_integral, u_unsat, lo, hi, -1.0)
    st[2] = phi
    st[3] = 1.0
    if corrected:
        st[4] = rx
        st[5] = rxd
        st[6] = rxdd
        st[7] = 1.0
    command(cmd, u, u_unsat, e, s, s_dot, xi, omega)
    return u


def smc(g, x, xd, f0, b0, lo, hi, rx, rxd, rxdd, cmd):  # noqa: ANN001, ANN201
    """One SMC channel step (smc.step; stateless), ``cmd`` filled. Returns u."""
    lam, k, boundary = g[0], g[1], g[2]
    e = x - rx
    e_dot = xd - rxd
    s = e_dot + lam * e
    switch = sgn(s) if boundary == 0.0 else clip(s / boundary, -1.0, 1.0)
    u_unsat = (rxdd - f0 - lam * e_dot - k * switch) / b0
    u = clip(u_unsat, lo, hi)
    command(cmd, u, u_unsat, e, s, 0.0, 0.0, 0.0)
    return u


def pid(g, st, x, xd, f0, b0, lo, hi, rx, rxd, rxdd, dt, cmd):  # noqa: ANN001, ANN201
    """One PID channel step (pid.step); ``st`` advanced in place, ``cmd`` filled. Returns u."""
    kp_outer, kp, ki, kd, rate_max, i_max = g[0], g[1], g[2], g[3], g[4], g[5]
    e = x - rx
    rate_sp = clip(rxd - kp_outer * e, -rate_max, rate_max)
    rate_err = rate_sp - xd
    deriv = st[3]
    since = st[4] + dt
    if st[2] == 0.0:
        st[1] = xd
        st[2] = 1.0
        since = 0.0
    elif xd != st[1] and since > 0.0:
        deriv = -kd * (xd - st[1]) / since
        st[1] = xd
        since = 0.0
    elif since > DERIV_HOLD_MAX_S:
        deriv = 0.0
    integral0 = st[0]
    a_sp = kp * rate_err + integral0 + deriv + rxdd
    u_unsat = (a_sp - f0) / b0
    u = clip(u_unsat, lo, hi)
    integral = cond(integral0, ki * rate_err * dt, u_unsat, lo, hi, 1.0)
    st[0] = clip(integral, -i_max, i_max)
    st[3] = deriv
    st[4] = since
    command(cmd, u, u_unsat, e, 0.0, 0.0, 0.0, integral0)
    return u


def pymax(a, b):  # noqa: ANN001, ANN201
    """Python's ``max(a, b)`` (the first of equals: its sign of zero)."""
    return b if b > a else a


def pymin(a, b):  # noqa: ANN001, ANN201
    """Python's ``min(a, b)``."""
    return b if b < a else a


def rotor_net_speed(u0, u1, u2, u3, model):  # noqa: ANN001, ANN201
    """flight.rotor_net_speed: omega_r [rad/s] from the wrench U1..U4."""
    a = u0 / model[5]
    d = u3 / model[6]
    lk = model[4] * model[5]
    b = u1 / lk
    c = u2 / lk
    s13 = 0.5 * (a + d)
    s24 = 0.5 * (a - d)
    v0 = 0.5 * (s13 - c)
    v1 = 0.5 * (s24 - b)
    v2 = 0.5 * (s13 + c)
    v3 = 0.5 * (s24 + b)
    o0 = math.sqrt(v0) if v0 > 0.0 else 0.0
    o1 = math.sqrt(v1) if v1 > 0.0 else 0.0
    o2 = math.sqrt(v2) if v2 > 0.0 else 0.0
    o3 = math.sqrt(v3) if v3 > 0.0 else 0.0
    return o0 - o1 + o2 - o3


def channel_plants(model, full, omega_r, z, vz, roll, pitch, yaw, p, q, r, out):  # noqa: ANN001, ANN201
    """flight.channel_plants into ``out`` (4, 6): per channel x, x_dot, f0, b0, u_min, u_max."""
    tilt_cos = math.cos(roll) * math.cos(pitch)
    tilt_min = math.cos(model[15])
    if tilt_min > tilt_cos:
        tilt_cos = tilt_min
    mass, ixx, iyy, izz = model[0], model[1], model[2], model[3]
    if full:
        hr = model[7] * omega_r
        f_z = -model[9] - model[8] / mass * vz
        f_roll = ((iyy - izz) * q * r + hr * q) / ixx
        f_pitch = ((izz - ixx) * p * r - hr * p) / iyy
        f_yaw = (ixx - iyy) * p * q / izz
    else:
        f_z, f_roll, f_pitch, f_yaw = -model[9], 0.0, 0.0, 0.0
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4], out[0, 5] = z, vz, f_z, tilt_cos / mass, model[10], model[11]
    out[1, 0], out[1, 1], out[1, 2], out[1, 3], out[1, 4], out[1, 5] = roll, p, f_roll, 1.0 / ixx, -model[12], model[12]
    out[2, 0], out[2, 1], out[2, 2], out[2, 3], out[2, 4], out[2, 5] = pitch, q, f_pitch, 1.0 / iyy, -model[13], model[13]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3], out[3, 4], out[3, 5] = yaw, r, f_yaw, 1.0 / izz, -model[14], model[14]


def channel_step(law, g, st, pl, rx, rxd, rxdd, dt, tp, powers, cmd):  # noqa: ANN001, ANN201
    """One channel of ``law`` on its plant row ``pl`` (x, x_dot, f0, b0, u_min, u_max). Returns u."""
    if law == LAW_ITSMC3 or law == LAW_ITSMC3_PAPER:
        return itsmc3(law == LAW_ITSMC3, g, st, pl[0], pl[1], pl[2], pl[3], pl[4], pl[5], rx, rxd, rxdd, dt, tp, powers,
                      cmd)
    if law == LAW_SMC:
        return smc(g, pl[0], pl[1], pl[2], pl[3], pl[4], pl[5], rx, rxd, rxdd, cmd)
    return pid(g, st, pl[0], pl[1], pl[2], pl[3], pl[4], pl[5], rx, rxd, rxdd, dt, cmd)


def flight_step(law, gains, model, state, new_state, meas, ref, dt, cmd, plants, tp):  # noqa: ANN001, ANN201
    """flight.step: ``new_state`` from ``state`` (left as it was) and ``cmd`` for the measured
    state ``meas`` and references ``ref``, ``dt`` [s] after the previous step (0 on the first).
    ``plants`` (4, 6) and ``tp`` (2) are scratch."""
    for i in range(STATE_SIZE):
        new_state[i] = state[i]
    omega_r = 0.0
    if state[U_PREV + 4] != 0.0 and model[7] > 0.0:
        omega_r = rotor_net_speed(state[U_PREV], state[U_PREV + 1], state[U_PREV + 2], state[U_PREV + 3], model)
    full = law == LAW_ITSMC3 or law == LAW_SMC
    channel_plants(model, full, omega_r, meas[0], meas[1], meas[2], meas[3], meas[4], meas[5], meas[6], meas[7],
                   plants)
    powers = model[16:18]
    for c in range(4):
        st = new_state[c * CHANNEL_STATE:(c + 1) * CHANNEL_STATE]
        rc = ref[c]
        new_state[U_PREV + c] = channel_step(law, gains[c], st, plants[c], rc[0], rc[1], rc[2], dt, tp,
                                             powers, cmd[c])
    new_state[U_PREV + 4] = 1.0


def px4_setpoint(u0, u1, u2, u3, w0, w1, w2, i0, i1, i2, lp, inertia, thrust, loop, dt, landed, out):  # noqa: ANN001, ANN201
    """companion.actuation.to_setpoint (PX4's rate loop inverted) into ``out`` (8): thrust 0..1, the
    rate setpoint FRD [rad/s], the reconstructed integrator and yaw torque low-pass after the step.
    ``u0..u3``: U1 [N] and the FRD torques [N m]; ``w0..w2`` the measured FRD rates [rad/s];
    ``i0..i2``, ``lp``: the reconstructed state before it; ``inertia`` (3) [kg m^2]; ``thrust`` (3):
    max thrust [N], min and max thrust_norm; ``loop`` (9, 3): P, I, D, FF, K, integrator limit, max
    rate [rad/s], torque scale [N m] per axis, then the yaw torque cut-off [Hz], PX4's integrator
    attenuation rate [rad/s] and the exponent 2 of its attenuation (see ``model`` in the module
    docstring for why it is passed in)."""
    t = u0 / thrust[0]
    t = pymin(thrust[2], pymax(thrust[1], t))
    out[0] = t
    cutoff = loop[8, 0]
    decay = math.exp(-2.0 * math.pi * cutoff * dt) if cutoff > 0.0 else 0.0
    for i in range(3):
        ui = u1 if i == 0 else (u2 if i == 1 else u3)
        wi = w0 if i == 0 else (w1 if i == 1 else w2)
        integ = i0 if i == 0 else (i1 if i == 1 else i2)
        p, ki, d, ff, k, int_lim, lim = loop[0, i], loop[1, i], loop[2, i], loop[3, i], loop[4, i], loop[5, i], loop[6, i]
        tau_n = ui / loop[7, i]
        if i == 2 and decay > 0.0:
            target = lp + (1.0 - math.exp(-dt / YAW_TORQUE_TAU_S)) * (tau_n - lp)
            tau_n = lp + (target - lp) / (1.0 - decay)
        accel = ui / inertia[i]
        w_pred = wi + 0.5 * dt * accel
        kp = k * (p + ff)
        rhs = tau_n - k * (integ - d * accel - p * w_pred)
        w_sp = rhs / kp
        w_sp = pymax(-lim, pymin(lim, w_sp))
        out[1 + i] = w_sp
        if i == 2 and decay > 0.0:
            delivered = k * (p * (w_sp - w_pred) + integ - d * accel + ff * w_sp)
            lp = 0.0 if landed else delivered + (lp - delivered) * decay
        if landed:
            out[4 + i] = 0.0
        else:
            e = w_sp - wi
            factor = pymax(0.0, 1.0 - (e / loop[8, 1]) ** loop[8, 2])
            acc = integ + factor * ki * e * dt
            out[4 + i] = pymax(-int_lim, pymin(int_lim, acc))
    out[7] = lp


if njit is not None:
    sig = njit(cache=True, error_model="numpy")(sig)
    sgn = njit(cache=True, error_model="numpy")(sgn)
    clip = njit(cache=True, error_model="numpy")(clip)
    cond = njit(cache=True, error_model="numpy")(cond)
    terminal_power = njit(cache=True, error_model="numpy")(terminal_power)
    command = njit(cache=True, error_model="numpy")(command)
    itsmc3 = njit(cache=True, error_model="numpy")(itsmc3)
    smc = njit(cache=True, error_model="numpy")(smc)
    pid = njit(cache=True, error_model="numpy")(pid)
    rotor_net_speed = njit(cache=True, error_model="numpy")(rotor_net_speed)
    channel_plants = njit(cache=True, error_model="numpy")(channel_plants)
    channel_step = njit(cache=True, error_model="numpy")(channel_step)
    pymax = njit(cache=True, error_model="numpy")(pymax)
    pymin = njit(cache=True, error_model="numpy")(pymin)
    # The two entry points have their signatures declared: what a caller passes is converted to
    # them (an integer reference, a plain tuple), never compiled anew in the middle of a flight.
    from numba import types

    _f, _vec, _mat = types.float64, types.float64[::1], types.float64[:, ::1]
    flight_step = njit(types.void(types.int64, _mat, _vec, _vec, _vec, types.UniTuple(_f, 8),
                                  types.UniTuple(types.UniTuple(_f, 3), 4), _f, _mat, _mat, _vec),
                       cache=True, error_model="numpy")(flight_step)
    px4_setpoint = njit(types.void(_f, _f, _f, _f, _f, _f, _f, _f, _f, _f, _f, _vec, _vec, _mat, _f, types.boolean,
                                   _vec), cache=True, error_model="numpy")(px4_setpoint)


def model_row(model: Any) -> np.ndarray:
    """``model`` (a :class:`~companion.control.flight.VehicleModel`) as the kernel's array."""
    return np.array([model.mass_kg, model.ixx_kg_m2, model.iyy_kg_m2, model.izz_kg_m2, model.arm_length_m,
                     model.kf_n_s2, model.km_n_m_s2, model.jr_kg_m2, model.drag_z_n_s_m, model.gravity_m_s2,
                     model.thrust_min_n, model.thrust_max_n, model.torque_max_roll_n_m, model.torque_max_pitch_n_m,
                     model.torque_max_yaw_n_m, model.tilt_max_rad, 2.0 / 3.0, 0.5])


def gains_rows(channels: tuple[Any, Any, Any, Any]) -> np.ndarray:
    """The four channels' gains dataclasses as the kernel's (4, GAINS_SIZE) array."""
    out = np.zeros((4, GAINS_SIZE))
    for c, g in enumerate(channels):
        row = [float(getattr(g, f.name)) for f in dataclasses.fields(g)]
        out[c, :len(row)] = row
    return out


def rate_loop_rows(loop: Any) -> np.ndarray:
    """``loop`` (a :class:`~companion.actuation.RateLoopModel`) as :func:`px4_setpoint`'s (9, 3) array."""
    out = np.zeros((9, 3))
    for r, name in enumerate(("p", "i", "d", "ff", "k", "int_lim", "rate_max_rad_s", "torque_scale_n_m")):
        out[r] = getattr(loop, name)
    out[8, 0] = loop.yaw_torque_cutoff_hz
    out[8, 1] = RATE_I_ATTENUATION_RAD_S
    out[8, 2] = 2.0  # an exponent the compiler cannot see: pow(), as Python's ** 2 calls, not x * x
    return out


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernel before flying, so that no step waits for it."""
    if njit is None:
        return
    model = np.ones(MODEL_SIZE)
    model[15] = 0.5
    flight_step(LAW_ITSMC3, np.ones((4, GAINS_SIZE)), model, np.zeros(STATE_SIZE), np.zeros(STATE_SIZE), (0.0,) * 8,
                ((0.0, 0.0, 0.0),) * 4, 0.004, np.zeros((4, CMD_SIZE)), np.zeros((4, 6)), np.zeros(2))
    loop = np.ones((9, 3))
    loop[8, 2] = 2.0
    for landed in (False, True):
        px4_setpoint(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.ones(3), np.array([2.0, 0.0, 1.0]), loop,
                     0.004, landed, np.zeros(8))
