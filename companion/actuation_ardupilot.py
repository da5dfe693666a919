"""ArduCopter's attitude-command path in GUIDED_NOGPS, forward and inverse (pure math).

What ArduCopter does with a SET_ATTITUDE_TARGET (Copter's GCS handler and
``ModeGuided::angle_control_run``, ``AC_AttitudeControl``,
``AC_AttitudeControl_Multi``, ``AC_PID``; read in ArduPilot's source):

* type_mask 128 (attitude ignored, the three body rates and thrust used): the
  attitude quaternion is zero, so the mode calls
  ``input_rate_bf_roll_pitch_yaw`` with the sent body rates. type_mask 7
  (attitude and thrust, rates ignored) calls ``input_quaternion`` with zero
  rates instead: the attitude is shaped by a square-root controller with the
  time constant ATC_INPUT_TC before anything reaches the rate loop, a second
  closed loop between the paper's torque law and the vehicle. The companion
  therefore sends **body rates and thrust (type_mask 128)** to ArduPilot too,
  the path with the fewest stages, and inverts those stages.
* ``input_rate_bf_roll_pitch_yaw`` (ATC_RATE_FF_ENAB = 1, the default): the
  target rate ``w_tgt`` moves towards the sent rate by at most
  ATC_ACC_{R,P,Y}_MAX * dt per loop (the acceleration limit; 0 switches it
  off), and is integrated into a target attitude ``q_tgt``.
* ``attitude_controller_run_quat``: the attitude error ``e`` (``q_tgt``
  relative to the body, a rotation vector in body axes) goes through the
  angle P (ATC_ANG_{RLL,PIT,YAW}_P) as a square-root controller whose
  acceleration limit is half the axis' ATC_ACC_*_MAX, held to 40..720 deg/s^2
  (roll, pitch) or 10..120 deg/s^2 (yaw); the result is limited by
  ATC_RATE_{R,P,Y}_MAX (0: no limit) and the target rate, rotated into the
  body frame, is added: the rate loop's target ``w_body``.
* The rate PID (``AC_PID::update_all``, ATC_RAT_{RLL,PIT,YAW}_*): the target
  is low-passed (FLTT), the error low-passed (FLTE, 0: off), the derivative
  of the error low-passed (FLTD); the integrator (I, IMAX) integrates the
  filtered error; output P e + D de/dt + I + FF * target, normalised torque
  (the mixer's roll/pitch/yaw input).
* Thrust: GUID_OPTIONS bit 3 makes ``thrust`` throttle in MOT_THST_HOVER's
  units; ``set_throttle_out(thrust, apply_angle_boost=true)`` multiplies it by
  ``clamp(10 cos(tilt), 0, 1) / clamp(cos(tilt), 0.1, 1)`` when
  ATC_ANGLE_BOOST = 1 (tilt: the body's, ``cos = cos(roll) cos(pitch)``).
* On the ground (landed, no thrust) the controller is relaxed: the target is
  the current attitude and rate, the integrators are zero, the filters restart.

Modelled too: the feed-forward fading out between 30 and 60 deg of tilt
error (the yaw target rate then follows the gyro), and the yaw error held to
what saturates the yaw rate loop (at most 45 deg). The attitude error is the
full rotation vector, equal to ArduPilot's thrust-then-heading split to first
order. Not modelled (their effect is a disturbance the sliding-mode law
absorbs): the motors' limit flags that freeze the integrator, the PD sum
limit and slew limiter (ATC_RAT_*_PDMX / SMAX, 0 by default), notch filters,
ArduPilot's 400 Hz loop running more than once per companion period.

:func:`step` is the forward model, one loop of ``dt_s``; :func:`to_setpoint`
its inverse: the sent rates that make :func:`step` output the wanted torque
over the next control period, and the thrust that, after the angle boost, is
the wanted one (the paper's U1 already compensates the tilt, so it must not be
boosted again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from companion.actuation import ActuationError, Setpoint, ThrustModel

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
"""(w, x, y, z), body FRD to NED."""

FEEDFORWARD_SCALE_MIN = 0.05
"""Beyond 57 deg of tilt error the sent rates barely act; the inverse asks as if they did at this scale."""
SLOW_ERROR_FILTER_ALPHA = 0.5
"""Below this one-step gain of the error filter (FLTE) an axis is inverted for the settled
torque instead of the next step's (see :func:`to_setpoint`)."""
THRUST_ERROR_ANGLE_RAD = math.radians(30.0)
"""Beyond this tilt error the feed-forward fades out (gone at twice it)."""
YAW_MAX_ERROR_RAD = math.radians(45.0)
ANGLE_ACCEL_RP_MIN_RAD_S2 = math.radians(40.0)
ANGLE_ACCEL_RP_MAX_RAD_S2 = math.radians(720.0)
ANGLE_ACCEL_Y_MIN_RAD_S2 = math.radians(10.0)
ANGLE_ACCEL_Y_MAX_RAD_S2 = math.radians(120.0)


@dataclass(frozen=True)
class ArduPilotAttitudeModel:
    """ArduCopter's attitude controller as the companion believes it (FRD roll, pitch, yaw)."""

    rate_p: Vec3 = (0.135, 0.135, 0.18)
    rate_i: Vec3 = (0.135, 0.135, 0.018)
    rate_d: Vec3 = (0.0036, 0.0036, 0.0)
    rate_ff: Vec3 = (0.0, 0.0, 0.0)
    rate_imax: Vec3 = (0.5, 0.5, 0.5)
    filt_t_hz: Vec3 = (20.0, 20.0, 20.0)
    """ATC_RAT_*_FLTT: target low-pass [Hz], 0 = off."""
    filt_e_hz: Vec3 = (0.0, 0.0, 2.5)
    """ATC_RAT_*_FLTE: error low-pass [Hz], 0 = off."""
    filt_d_hz: Vec3 = (20.0, 20.0, 20.0)
    """ATC_RAT_*_FLTD: derivative low-pass [Hz], 0 = off."""
    angle_p: Vec3 = (4.5, 4.5, 4.5)
    """ATC_ANG_{RLL,PIT,YAW}_P [1/s]."""
    accel_max_rad_s2: Vec3 = (math.radians(1100.0), math.radians(1100.0), math.radians(270.0))
    """ATC_ACC_{R,P,Y}_MAX [rad/s^2]; 0 = no shaping."""
    angle_rate_max_rad_s: Vec3 = (0.0, 0.0, 0.0)
    """ATC_RATE_{R,P,Y}_MAX [rad/s] on the angle P's output; 0 = no limit."""
    command_rate_max_rad_s: Vec3 = (math.radians(360.0), math.radians(360.0), math.radians(202.5))
    """The largest body rates the companion sends [rad/s] (ATC_RATE_*_MAX if set, else ACRO_RP_RATE / ACRO_Y_RATE)."""
    ff_enabled: bool = True
    """ATC_RATE_FF_ENAB."""
    angle_boost: bool = True
    """ATC_ANGLE_BOOST."""
    torque_scale_n_m: Vec3 = (1.152, 1.152, 0.120)
    """Physical torque [N m] of normalised torque 1."""

    def __post_init__(self) -> None:
        for name in ("rate_p", "angle_p", "command_rate_max_rad_s", "torque_scale_n_m"):
            if any(not math.isfinite(v) or v <= 0.0 for v in getattr(self, name)):
                raise ActuationError(f"ArduPilotAttitudeModel.{name} must be three finite numbers > 0, "
                                     f"got {getattr(self, name)!r}")
        for name in ("rate_i", "rate_d", "rate_ff", "rate_imax", "filt_t_hz", "filt_e_hz", "filt_d_hz",
                     "accel_max_rad_s2", "angle_rate_max_rad_s"):
            if any(not math.isfinite(v) or v < 0.0 for v in getattr(self, name)):
                raise ActuationError(f"ArduPilotAttitudeModel.{name} must be three finite numbers >= 0, "
                                     f"got {getattr(self, name)!r}")

    @property
    def rate_max_rad_s(self) -> Vec3:
        """The safety limit of sent rates (same name as :class:`companion.actuation.RateLoopModel`'s)."""
        return self.command_rate_max_rad_s


class ArduPilotState(NamedTuple):
    """ArduPilot's attitude-controller state as reconstructed from what was sent.

    ``target_quat`` None: relaxed (on the ground, or never flown); the next step
    starts from the measured attitude and rate.
    """

    target_quat: Quat | None = None
    shaped_rate: Vec3 = (0.0, 0.0, 0.0)
    """w_tgt: the acceleration-limited target rate [rad/s], FRD."""
    pid_target: Vec3 = (0.0, 0.0, 0.0)
    pid_error: Vec3 = (0.0, 0.0, 0.0)
    pid_derivative: Vec3 = (0.0, 0.0, 0.0)
    integral: Vec3 = (0.0, 0.0, 0.0)


class ArduPilotOutput(NamedTuple):
    torque_norm: Vec3
    """Normalised torque the rate loop outputs (FRD)."""
    thrust_norm: float
    """Throttle after the angle boost, 0..1."""
    body_rate_target: Vec3
    """w_body, the rate loop's (unfiltered) target [rad/s]."""


# -- quaternions (w, x, y, z) -------------------------------------------------------------

def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """ZYX Euler angles (FRD body to NED) -> quaternion."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_from_rotvec(v: Vec3) -> Quat:
    """The rotation by |v| [rad] about v."""
    a = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if a < 1e-12:
        return (1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2])
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), v[0] * s, v[1] * s, v[2] * s)


def quat_to_rotvec(q: Quat) -> Vec3:
    """The rotation vector [rad] of ``q`` (shortest way)."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    a = 2.0 * math.atan2(n, w) / n
    return (x * a, y * a, z * a)


def quat_normalized(q: Quat) -> Quat:
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """``v`` rotated by ``q`` (q v q*)."""
    r = quat_mul(quat_mul(q, (0.0, v[0], v[1], v[2])), quat_conj(q))
    return (r[1], r[2], r[3])


# -- the stages ---------------------------------------------------------------------------

def lowpass_alpha(dt_s: float, cutoff_hz: float) -> float:
    """ArduPilot's first-order low-pass gain for one step (1 when the filter is off)."""
    if cutoff_hz <= 0.0 or dt_s <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


def sqrt_controller(error: float, p: float, second_order_limit: float, dt_s: float) -> float:
    """ArduPilot's square-root controller: linear (``p * error``) near zero, constant
    deceleration ``second_order_limit`` beyond ``second_order_limit / p^2``; never more
    than ``|error| / dt`` (no overshoot within one step)."""
    if second_order_limit <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_order_limit * abs(error)), error) if error else 0.0
    else:
        linear = second_order_limit / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_order_limit * (error - 0.5 * linear))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_order_limit * (-error - 0.5 * linear))
        else:
            rate = error * p
    if dt_s > 0.0:
        lim = abs(error) / dt_s
        rate = max(-lim, min(lim, rate))
    return rate


def angle_boost(roll_rad: float, pitch_rad: float) -> float:
    """ArduCopter's throttle multiplier for the body's tilt (ATC_ANGLE_BOOST = 1)."""
    c = math.cos(roll_rad) * math.cos(pitch_rad)
    return max(0.0, min(1.0, 10.0 * c)) / max(0.1, min(1.0, c))


def inv_sqrt_controller(output: float, p: float, d_max: float) -> float:
    """The error at which :func:`sqrt_controller` outputs ``output`` (ArduPilot's inverse)."""
    if d_max > 0.0 and p == 0.0:
        return output * output / (2.0 * d_max)
    if d_max <= 0.0:
        return output / p if p != 0.0 else 0.0
    if abs(output) < d_max / p:
        return output / p
    dist = 0.5 * d_max / (p * p) + output * output / (2.0 * d_max)
    return dist if output > 0.0 else -dist


def _yaw_accel(model: ArduPilotAttitudeModel) -> float:
    return max(ANGLE_ACCEL_Y_MIN_RAD_S2, min(ANGLE_ACCEL_Y_MAX_RAD_S2, 0.5 * model.accel_max_rad_s2[2]))


def _attitude_error(model: ArduPilotAttitudeModel, q_body: Quat, q_tgt: Quat) -> tuple[Vec3, Quat, Quat]:
    """(error rotation vector in body axes, q_err = q_body^-1 q_tgt, q_tgt): beyond the yaw
    error that would saturate the yaw rate loop (at most 45 deg) the target is pulled back
    to it, as ``thrust_heading_rotation_angles`` does."""
    q_err = quat_mul(quat_conj(q_body), q_tgt)
    e = quat_to_rotvec(q_err)
    if model.rate_p[2] > 0.0 and model.angle_p[2] > 0.0:
        e_max = min(inv_sqrt_controller(1.0 / model.rate_p[2], model.angle_p[2], _yaw_accel(model)),
                    YAW_MAX_ERROR_RAD)
        if abs(e[2]) > e_max:
            e = (e[0], e[1], math.copysign(e_max, e[2]))
            q_err = quat_from_rotvec(e)
            q_tgt = quat_mul(q_body, q_err)
    return e, q_err, q_tgt


def _feedforward_scale(q_body: Quat, q_tgt: Quat) -> float:
    """1 while the tilt error is below 30 deg, fading to 0 at 60 deg (``attitude_controller_run_quat``)."""
    zb = quat_rotate(q_body, (0.0, 0.0, 1.0))
    zt = quat_rotate(q_tgt, (0.0, 0.0, 1.0))
    err = math.acos(max(-1.0, min(1.0, zb[0] * zt[0] + zb[1] * zt[1] + zb[2] * zt[2])))
    if err <= THRUST_ERROR_ANGLE_RAD:
        return 1.0
    return max(0.0, 1.0 - (err - THRUST_ERROR_ANGLE_RAD) / THRUST_ERROR_ANGLE_RAD)


def _body_target(w_ang: Vec3, ff: Vec3, scale: float, gyro_z: float) -> Vec3:
    """w_body from the angle P's demand and the rotated feed-forward, faded by ``scale``."""
    if scale >= 1.0:
        return (w_ang[0] + ff[0], w_ang[1] + ff[1], w_ang[2] + ff[2])
    if scale <= 0.0:
        return (w_ang[0], w_ang[1], gyro_z)
    z = gyro_z * (1.0 - scale) + (w_ang[2] + ff[2]) * scale
    return (w_ang[0] + ff[0] * scale, w_ang[1] + ff[1] * scale, z)


def _angle_rates(model: ArduPilotAttitudeModel, error: Vec3, dt_s: float) -> Vec3:
    """The angle P's body-rate demand from the attitude error [rad], limited (ang_vel_limit)."""
    out = []
    for i in range(3):
        a = model.accel_max_rad_s2[i]
        if a > 0.0:
            lo, hi = ((ANGLE_ACCEL_RP_MIN_RAD_S2, ANGLE_ACCEL_RP_MAX_RAD_S2) if i < 2
                      else (ANGLE_ACCEL_Y_MIN_RAD_S2, ANGLE_ACCEL_Y_MAX_RAD_S2))
            out.append(sqrt_controller(error[i], model.angle_p[i], max(lo, min(hi, 0.5 * a)), dt_s))
        else:
            out.append(model.angle_p[i] * error[i])
    rmax, pmax, ymax = model.angle_rate_max_rad_s
    if rmax > 0.0 and pmax > 0.0:
        n = math.hypot(out[0] / rmax, out[1] / pmax)
        if n > 1.0:
            out[0] /= n
            out[1] /= n
    else:
        if rmax > 0.0:
            out[0] = max(-rmax, min(rmax, out[0]))
        if pmax > 0.0:
            out[1] = max(-pmax, min(pmax, out[1]))
    if ymax > 0.0:
        out[2] = max(-ymax, min(ymax, out[2]))
    return (out[0], out[1], out[2])


def _pid(model: ArduPilotAttitudeModel, i: int, state: ArduPilotState, target: float, measured: float,
         dt_s: float, reset: bool) -> tuple[float, float, float, float, float]:
    """One AC_PID::update_all on axis ``i``: (torque, target_f, error_f, derivative_f, integral)."""
    if reset:
        tf, ef, df = target, target - measured, 0.0
    else:
        tf = state.pid_target[i] + lowpass_alpha(dt_s, model.filt_t_hz[i]) * (target - state.pid_target[i])
        ef = state.pid_error[i] + lowpass_alpha(dt_s, model.filt_e_hz[i]) * ((tf - measured) - state.pid_error[i])
        df = state.pid_derivative[i]
        if dt_s > 0.0:
            df += lowpass_alpha(dt_s, model.filt_d_hz[i]) * ((ef - state.pid_error[i]) / dt_s - df)
    lim = model.rate_imax[i]
    integ = max(-lim, min(lim, state.integral[i] + ef * model.rate_i[i] * dt_s))
    torque = model.rate_p[i] * ef + model.rate_d[i] * df + integ + model.rate_ff[i] * tf
    return torque, tf, ef, df, integ


def step(model: ArduPilotAttitudeModel, state: ArduPilotState, sent_rates_frd_rad_s: Vec3, sent_thrust: float,
         euler_frd_rad: Vec3, rates_frd_rad_s: Vec3, dt_s: float,
         landed: bool = False) -> tuple[ArduPilotOutput, ArduPilotState]:
    """One loop of ArduCopter's attitude controller (forward model, see the module doc).

    ``sent_*`` is the SET_ATTITUDE_TARGET in force (type_mask 128, thrust 0..1),
    ``euler_frd_rad`` and ``rates_frd_rad_s`` the vehicle's attitude and body rates,
    ``dt_s`` the loop period [s]. ``landed``: the controller is relaxed.
    """
    boost = angle_boost(euler_frd_rad[0], euler_frd_rad[1]) if model.angle_boost else 1.0
    thrust = max(0.0, min(1.0, sent_thrust * boost))
    q_body = quat_from_euler(*euler_frd_rad)
    if landed:
        return ArduPilotOutput((0.0, 0.0, 0.0), thrust, rates_frd_rad_s), ArduPilotState()
    reset = state.target_quat is None
    q_tgt = q_body if state.target_quat is None else state.target_quat
    w_prev = rates_frd_rad_s if reset else state.shaped_rate
    if model.ff_enabled:
        shaped = []
        for i in range(3):
            a = model.accel_max_rad_s2[i]
            w = sent_rates_frd_rad_s[i]
            if a > 0.0:
                w = max(w_prev[i] - a * dt_s, min(w_prev[i] + a * dt_s, w))
            shaped.append(w)
        w_tgt: Vec3 = (shaped[0], shaped[1], shaped[2])
    else:
        wx, wy, wz = sent_rates_frd_rad_s
        q_tgt = quat_normalized(quat_mul(q_tgt, quat_from_rotvec((wx * dt_s, wy * dt_s, wz * dt_s))))
        w_tgt = (0.0, 0.0, 0.0)
    e, q_err, q_tgt = _attitude_error(model, q_body, q_tgt)
    w_ang = _angle_rates(model, e, dt_s)
    ff = quat_rotate(q_err, w_tgt)
    w_body = _body_target(w_ang, ff, _feedforward_scale(q_body, q_tgt), rates_frd_rad_s[2])
    if model.ff_enabled:
        q_tgt = quat_normalized(quat_mul(q_tgt, quat_from_rotvec((w_tgt[0] * dt_s, w_tgt[1] * dt_s, w_tgt[2] * dt_s))))
    axes = [_pid(model, i, state, w_body[i], rates_frd_rad_s[i], dt_s, reset) for i in range(3)]
    new = ArduPilotState(q_tgt, w_tgt, tuple(a[1] for a in axes), tuple(a[2] for a in axes),  # type: ignore[arg-type]
                         tuple(a[3] for a in axes), tuple(a[4] for a in axes))  # type: ignore[arg-type]
    torque: Vec3 = (axes[0][0], axes[1][0], axes[2][0])
    return ArduPilotOutput(torque, thrust, w_body), new


def to_setpoint(u: tuple[float, float, float, float], rates_frd_rad_s: Vec3, euler_frd_rad: Vec3,
                inertia_kg_m2: Vec3, thrust: ThrustModel, model: ArduPilotAttitudeModel, state: ArduPilotState,
                dt_s: float, landed: bool) -> tuple[Setpoint, ArduPilotState]:
    """The type_mask-128 setpoint that makes ArduCopter deliver ``u`` = (U1 [N], roll, pitch,
    yaw torque FRD [N m]) over the next ``dt_s`` [s], and the reconstructed state after it.

    Inverse of :func:`step` with the body rate predicted half a period ahead (as
    for PX4): the PID's target filter value that gives the wanted torque (the
    chain is linear in it), the unfiltered target that reaches it through FLTT,
    minus the angle P's correction, rotated back to the target frame: the rate to
    send. The acceleration limit may hold the target back; then the torque falls
    short and the next tick asks again. An axis with a slow error filter (yaw,
    FLTE 2.5 Hz) is inverted for its settled torque instead. Thrust is divided by the angle boost so
    that the boosted throttle is ``U1 / max_thrust_n``.
    """
    t = u[0] / thrust.max_thrust_n
    if model.angle_boost:
        boost = angle_boost(euler_frd_rad[0], euler_frd_rad[1])
        if boost > 0.0:
            t /= boost
    t = min(thrust.thrust_max_norm, max(thrust.thrust_min_norm, t))
    w_pred = tuple(rates_frd_rad_s[i] + 0.5 * dt_s * u[i + 1] / inertia_kg_m2[i] for i in range(3))
    if landed:
        return Setpoint(t, (0.0, 0.0, 0.0)), ArduPilotState()
    q_body = quat_from_euler(*euler_frd_rad)
    reset = state.target_quat is None
    q_tgt = q_body if state.target_quat is None else state.target_quat
    e, q_err, q_tgt = _attitude_error(model, q_body, q_tgt)
    w_ang = _angle_rates(model, e, dt_s)
    scale = max(FEEDFORWARD_SCALE_MIN, _feedforward_scale(q_body, q_tgt))
    needed = []
    for i in range(3):
        tau_n = u[i + 1] / model.torque_scale_n_m[i]
        if reset or lowpass_alpha(dt_s, model.filt_e_hz[i]) >= SLOW_ERROR_FILTER_ALPHA:
            t0 = _pid(model, i, state, 0.0, w_pred[i], dt_s, reset)[0]
            t1 = _pid(model, i, state, 1.0, w_pred[i], dt_s, reset)[0]
            target = (tau_n - t0) / (t1 - t0)  # the PID is affine in its target (integrator limit aside)
        else:
            # A slow error filter (yaw's FLTE 2.5 Hz) passes a few per cent of a change per tick:
            # inverting it in one step would swing the target far and ring. Ask for the target whose
            # torque, once the filters have settled, is the wanted one.
            target = (tau_n - state.integral[i] + model.rate_p[i] * w_pred[i]) / (model.rate_p[i] + model.rate_ff[i])
        if i == 2 and scale < 1.0:  # w_body.z = gyro (1 - s) + (w_ang.z + ff.z) s
            target = (target - w_pred[2] * (1.0 - scale)) / scale
            needed.append(target - w_ang[i])
        else:
            needed.append((target - w_ang[i]) / (scale if i < 2 else 1.0))
    # w_body = w_ang + R(q_err) w_tgt  ->  w_tgt = R(q_err)^-1 (w_body - w_ang); where the
    # acceleration limit will hold an axis back, the others are solved with that axis' real value
    # (R couples them slightly), by two Newton steps (R is within a few degrees of identity).
    w_tgt = quat_rotate(quat_conj(q_err), (needed[0], needed[1], needed[2]))
    if model.ff_enabled:
        w_prev = rates_frd_rad_s if reset else state.shaped_rate
        window = [(w_prev[i] - model.accel_max_rad_s2[i] * dt_s, w_prev[i] + model.accel_max_rad_s2[i] * dt_s)
                  if model.accel_max_rad_s2[i] > 0.0 else (-math.inf, math.inf) for i in range(3)]
        free = [window[i][0] <= w_tgt[i] <= window[i][1] for i in range(3)]
        if not all(free):
            req = list(w_tgt)
            for _ in range(2):
                held = tuple(max(window[i][0], min(window[i][1], req[i])) for i in range(3))
                ff = quat_rotate(q_err, held)  # type: ignore[arg-type]
                for i in range(3):
                    if free[i]:
                        req[i] += needed[i] - ff[i]
            w_tgt = (req[0], req[1], req[2])
    if not model.ff_enabled:
        # The sent rate moves the target attitude by w dt; the angle P turns that into w_body.
        w_tgt = tuple(needed[i] / (model.angle_p[i] * dt_s) for i in range(3))  # type: ignore[assignment]
    lim = model.command_rate_max_rad_s
    sent = tuple(max(-lim[i], min(lim[i], w_tgt[i])) for i in range(3))
    _, new = step(model, state, sent, t, euler_frd_rad, w_pred, dt_s)  # type: ignore[arg-type]
    return Setpoint(t, sent), new  # type: ignore[arg-type]
