"""The estimate the emulated autopilot reports, made from the truth plus an error model.

Pure math: no I/O, no clock; randomness only from the ``numpy.random.Generator``
passed in. Everything here is in MAVLink's frames (world NED, body FRD).

PX4 (EKF2 on SIH) does not report the truth. Its error, measured from
``reference-autopilots/px4-sih/*-estimate-vs-truth.csv`` (PX4's estimate beside
SIH's truth at the estimator's 8 ms cadence; in flight is truth above 0.3 m):

==============================  ==========  =========  ==============
altitude error (up), in flight  mean [m]    std [m]    1/e time [s]
==============================  ==========  =========  ==============
paper-z-step                    0.053       0.333      3.04
paper-roll-step                 0.223       0.312      3.65
px4-own-hold-and-attitude-step  0.237       0.161      3.19
==============================  ==========  =========  ==============

Averaged over the three files: mean 0.171 m, std 0.269 m, 1/e time 3.29 s. On the
ground the estimate reads 0.2-0.45 m high. The roll error has std 0.009-0.026 rad
(0.0195 averaged), 1/e time 3.2-4.2 s (3.85 averaged), mean within 0.012 rad of zero.

At high frequency the error is smooth, and the vehicle, which follows the estimate,
inherits that smoothness (structure function: std of e(t + lag) - e(t); averaged
over the files, the altitude ones in flight):

===========================================  =====================================
altitude error, lag 8 / 80 / 1000 ms         0.94e-3 / 9.1e-3 / 0.096 m
vz error, step-to-step change (8 ms)         0.0070 m/s
vz error RMS, 1-3 / 3-10 / 10-30 / 30-62 Hz  0.014 / 0.0095 / 0.0051 / 0.0026 m/s
roll error, lag 8 / 40 / 80 / 200 / 1000 ms  0.62 / 1.61 / 2.36 / 3.81 / 10.0 mrad
===========================================  =====================================

So the velocity error is differentiable at the slow scale and rough only at a few
mm/s, and the roll error's structure function grows about as sqrt(lag) with a
small slope (a process rough at 8 ms but of small increments) under a slower part.
The model (:data:`PX4_SIH`; its altitude parameters near the averages, its roll
error a little below the average, which the manoeuvring roll-step and Hold flights
raise; all the statistics above within x1.3 of the recording's, checked by
tests/unit/test_estimator.py):

* altitude error = bias + drift + wander + position noise. The bias relaxes (first order,
  ``bias_tau_s``) towards ``ground_offset_m`` (drawn once per run from a uniform
  range) while landed and towards ``flight_bias_m`` in the air. The drift is a
  third-order Gauss-Markov process (three identical first-order stages in cascade)
  whose autocorrelation ``(1 + x + x^2/3) exp(-x)``, ``x = a|t|``, falls to 1/e at
  ``alt_drift_corr_s``: its derivative is differentiable, so the drift's velocity
  is smooth. The wander is a small, fast second-order process (``(1 + x)
  exp(-x)``) whose derivative is rough: it gives the velocity error its
  high-frequency part at the recorded size. The reported velocity error is the
  exact derivative of the bias, drift and wander: velocity and position stay
  consistent, as an estimator's do, but for the position noise, a small fast
  second-order process of the position alone. EKF2's altitude has one too: its
  8 ms second difference (0.14-0.20 mm) is 3x what its vertical velocity implies,
  and its 2.8-3.0 mm RMS in 1-5 Hz is about 1 mm from the velocity.
* horizontal position: the third-order drift alone (no bias, no wander), per axis.
* roll and pitch: a second-order Gauss-Markov process (the slow part) plus a
  first-order one (the small rough part), plus a little white noise; yaw: first
  order plus the white noise. Body rates carry a small white noise (the filtered
  gyro).

The code below is the reference. With numba (``sitl_plant.kernel.AVAILABLE``) an
:class:`Estimator` runs the same steps, operation for operation, in
:func:`sitl_plant.kernel.estimate_attitude` and :func:`~sitl_plant.kernel.estimate_position`
on one array of the processes' states, and draws the same normals from the same
generator in the same order: the estimates are the same to the bit
(tests/unit/test_estimator_kernel.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sitl_plant import kernel

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# 1/e time, in units of 1/a, of a cascade of identical first-order stages (the
# autocorrelation of two stages is (1 + x) exp(-x), of three (1 + x + x^2/3) exp(-x),
# x = a|t|): the root of that function = exp(-1).
_CASCADE_1E = {2: 2.146193220620582, 3: 2.9046299750299145}
# Stationary covariance of the stages (x1, .., xn) in units of the first stage's variance
# s^2, as a Cholesky factor: x = s L n for standard normals n. The last stage has
# variance s^2/2 (two stages) or 3 s^2/8 (three).
_CASCADE_CHOL = {
    2: ((1.0,), (0.5, 0.5)),
    3: ((1.0,), (0.5, 0.5), (0.25, 0.5, 0.25)),
}
_CASCADE_LAST_VAR = {2: 0.5, 3: 0.375}


@dataclass(frozen=True)
class ErrorModel:
    """Parameters of the estimate's error (SI units; std are standard deviations)."""

    ground_offset_m: tuple[float, float] = (0.2, 0.45)
    """Range of the altitude offset on the ground (estimate above truth) [m], drawn per run."""
    flight_bias_m: float = 0.17
    """Altitude bias in the air (estimate above truth) [m]."""
    bias_tau_s: float = 3.0
    """Time constant of the bias moving between its ground and flight values [s]."""
    alt_drift_std_m: float = 0.25
    """Standard deviation of the altitude drift (third-order Gauss-Markov) [m]."""
    alt_drift_corr_s: float = 3.6
    """Lag at which the altitude drift's autocorrelation falls to 1/e [s]."""
    alt_wander_std_m: float = 0.0045
    """Standard deviation of the altitude's fast wander (second-order Gauss-Markov) [m]:
    small, but its derivative is what roughens the velocity error."""
    alt_wander_corr_s: float = 0.5
    """Lag at which the altitude wander's autocorrelation falls to 1/e [s]."""
    alt_position_noise_std_m: float = 0.003
    """Standard deviation of an altitude error of the position alone (second-order
    Gauss-Markov; the velocity does not carry it, as EKF2's does not) [m]."""
    alt_position_noise_corr_s: float = 0.2
    """Lag at which that error's autocorrelation falls to 1/e [s]."""
    xy_drift_std_m: float = 0.05
    """Standard deviation of the horizontal drift (third-order Gauss-Markov), per axis [m]."""
    xy_drift_corr_s: float = 3.0
    tilt_std_rad: float = 0.016
    """Standard deviation of the slow roll and pitch errors (second-order Gauss-Markov) [rad]."""
    tilt_corr_s: float = 4.0
    tilt_wander_std_rad: float = 0.007
    """Standard deviation of the roll and pitch errors' first-order Gauss-Markov part [rad]."""
    tilt_wander_corr_s: float = 2.0
    """Time constant of that part [s]."""
    yaw_std_rad: float = 0.01
    yaw_corr_s: float = 10.0
    attitude_white_rad: float = 5e-5
    """White noise on each reported Euler angle [rad]."""
    rate_white_rad_s: float = 2e-3
    """White noise on each reported body rate [rad/s]."""

    def __post_init__(self) -> None:
        lo, hi = self.ground_offset_m
        if not lo <= hi:
            raise ValueError(f"ground_offset_m must be (low, high) with low <= high, got {self.ground_offset_m}")
        for name in ("bias_tau_s", "alt_drift_corr_s", "alt_wander_corr_s", "alt_position_noise_corr_s",
                     "xy_drift_corr_s", "tilt_corr_s",
                     "tilt_wander_corr_s", "yaw_corr_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("alt_drift_std_m", "alt_wander_std_m", "alt_position_noise_std_m", "xy_drift_std_m", "tilt_std_rad",
                     "tilt_wander_std_rad", "yaw_std_rad", "attitude_white_rad", "rate_white_rad_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


PX4_SIH = ErrorModel()
"""The error of PX4's EKF2 on SIH, as recorded (module docstring)."""


@dataclass(frozen=True, slots=True)
class AttitudeEstimate:
    """One attitude sample (vehicle_attitude + angular velocity): NED/FRD, rad, rad/s."""

    t_ms: int
    euler_rad: Vec3
    q: Quat
    rates_rad_s: Vec3


@dataclass(frozen=True, slots=True)
class PositionEstimate:
    """One local-position sample (vehicle_local_position): NED, m, m/s."""

    t_ms: int
    position_m: Vec3
    velocity_m_s: Vec3


class _Cascade:
    """A Gauss-Markov process of order 2 or 3: ``order`` identical first-order stages in
    cascade, the first driven by white noise; the value is the last stage.

    Of order 2 the value has a derivative that is itself rough (the slope of the
    non-differentiable first stage's follower); of order 3 the derivative is
    differentiable too, so its step-to-step change shrinks with the step."""

    __slots__ = ("a", "s1", "x")

    def __init__(self, std: float, corr_s: float, order: int) -> None:
        if order not in _CASCADE_1E:
            raise ValueError(f"cascade order must be one of {sorted(_CASCADE_1E)}, got {order}")
        self.a = _CASCADE_1E[order] / corr_s
        self.s1 = std / math.sqrt(_CASCADE_LAST_VAR[order])  # first stage's std
        self.x = [0.0] * order

    def start(self, n: Sequence[float]) -> None:
        """Draw the stationary state from ``order`` standard normals."""
        self.x = [self.s1 * sum(c * ni for c, ni in zip(row, n)) for row in _CASCADE_CHOL[len(self.x)]]

    def step(self, h_s: float, n: float) -> None:
        """Advance by ``h_s``: the first stage draws its new value and is held over the
        step; the later stages follow it exactly, so each stays continuous and the rate
        after the step is the exact derivative of the value."""
        phi = math.exp(-self.a * h_s)
        x = self.x
        x1 = phi * x[0] + self.s1 * math.sqrt(1.0 - phi * phi) * n
        ah = self.a * h_s
        # x_k(h) - x1 = phi * sum_{j=2..k} (x_j(0) - x1) (a h)^(k-j) / (k-j)!
        new = [x1]
        for k in range(1, len(x)):
            acc, term = 0.0, 1.0
            for j in range(k, 0, -1):
                acc += (x[j] - x1) * term
                term *= ah / (k - j + 1)
            new.append(x1 + phi * acc)
        self.x = new

    @property
    def value(self) -> float:
        return self.x[-1]

    @property
    def rate(self) -> float:
        """Derivative of the value [unit/s]."""
        return self.a * (self.x[-2] - self.x[-1])


class _GaussMarkov:
    """A first-order Gauss-Markov process: stationary std ``std``, time constant ``corr_s``."""

    __slots__ = ("tau", "std", "x")

    def __init__(self, std: float, corr_s: float) -> None:
        self.tau = corr_s
        self.std = std
        self.x = 0.0

    def step(self, h_s: float, n: float) -> None:
        phi = math.exp(-h_s / self.tau)
        self.x = phi * self.x + self.std * math.sqrt(1.0 - phi * phi) * n


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles [rad] -> body-to-world quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2.0), math.sin(roll / 2.0)
    cp, sp = math.cos(pitch / 2.0), math.sin(pitch / 2.0)
    cy, sy = math.cos(yaw / 2.0), math.sin(yaw / 2.0)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Estimator:
    """Truth in, estimate out: call :meth:`attitude` per IMU sample and :meth:`position`
    per estimator update, with non-decreasing times.

    ``compiled`` runs the compiled kernel (default: when it is available) or, False, the
    reference code; both give the same estimates from the same generator."""

    def __init__(self, rng: np.random.Generator, model: ErrorModel = PX4_SIH, compiled: bool | None = None) -> None:
        if compiled and not kernel.AVAILABLE:
            raise ValueError("the compiled estimator needs numba (and SITL_PLANT_PURE_PYTHON unset)")
        self.model = model
        self._rng = rng
        lo, hi = model.ground_offset_m
        self.ground_offset_m = float(rng.uniform(lo, hi)) if hi > lo else lo
        self._bias_m = self.ground_offset_m
        self._alt = _Cascade(model.alt_drift_std_m, model.alt_drift_corr_s, 3)
        self._alt_wander = _Cascade(model.alt_wander_std_m, model.alt_wander_corr_s, 2)
        self._xy = (_Cascade(model.xy_drift_std_m, model.xy_drift_corr_s, 3),
                    _Cascade(model.xy_drift_std_m, model.xy_drift_corr_s, 3))
        self._alt_noise = _Cascade(model.alt_position_noise_std_m, model.alt_position_noise_corr_s, 2)
        n = rng.standard_normal(13).tolist()  # Python floats, and so every state after them
        self._alt.start(n[0:3])
        self._alt_wander.start(n[3:5])
        self._xy[0].start(n[5:8])
        self._xy[1].start(n[8:11])
        self._alt_noise.start(n[11:13])
        self._tilt = (_Cascade(model.tilt_std_rad, model.tilt_corr_s, 2),
                      _Cascade(model.tilt_std_rad, model.tilt_corr_s, 2))
        self._tilt_wander = (_GaussMarkov(model.tilt_wander_std_rad, model.tilt_wander_corr_s),
                             _GaussMarkov(model.tilt_wander_std_rad, model.tilt_wander_corr_s))
        self._yaw = _GaussMarkov(model.yaw_std_rad, model.yaw_corr_s)
        n = rng.standard_normal(7).tolist()
        self._tilt[0].start(n[0:2])
        self._tilt[1].start(n[2:4])
        for gm, ni in zip((*self._tilt_wander, self._yaw), n[4:7]):
            gm.x = gm.std * ni
        self._t_att_ms: int | None = None
        self._t_pos_ms: int | None = None
        self._state: np.ndarray | None = None
        """The compiled path's processes (layout: ``kernel.EST_*``); then the objects above are
        brought up to date only when read (:meth:`_sync`)."""
        if kernel.AVAILABLE if compiled is None else compiled:
            self._state = self._to_array()
            self._n_att = np.empty(11)
            self._n_pos = np.empty(5)

    def _blocks(self) -> tuple[tuple[int, _Cascade | _GaussMarkov], ...]:
        """Each error process and where its block starts in the compiled path's array."""
        return ((kernel.EST_TILT, self._tilt[0]), (kernel.EST_TILT + 4, self._tilt[1]),
                (kernel.EST_TILT_WANDER, self._tilt_wander[0]), (kernel.EST_TILT_WANDER + 3, self._tilt_wander[1]),
                (kernel.EST_YAW, self._yaw), (kernel.EST_ALT, self._alt), (kernel.EST_XY, self._xy[0]),
                (kernel.EST_XY + 5, self._xy[1]), (kernel.EST_ALT_WANDER, self._alt_wander),
                (kernel.EST_ALT_NOISE, self._alt_noise))

    def _to_array(self) -> np.ndarray:
        s = np.zeros(kernel.EST_SIZE)
        for i, p in self._blocks():
            block = [p.a, p.s1, *p.x] if isinstance(p, _Cascade) else [p.tau, p.std, p.x]
            s[i:i + len(block)] = block
        m = self.model
        s[kernel.EST_ATTITUDE_WHITE] = m.attitude_white_rad
        s[kernel.EST_RATE_WHITE] = m.rate_white_rad_s
        s[kernel.EST_BIAS] = self._bias_m
        s[kernel.EST_GROUND_OFFSET] = self.ground_offset_m
        s[kernel.EST_FLIGHT_BIAS] = m.flight_bias_m
        s[kernel.EST_BIAS_TAU] = m.bias_tau_s
        return s

    def _sync(self) -> None:
        """Compiled path: copy the array's states into the process objects and the bias."""
        s = self._state
        if s is None:
            return
        for i, p in self._blocks():
            if isinstance(p, _Cascade):
                p.x = s[i + 2:i + 2 + len(p.x)].tolist()
            else:
                p.x = float(s[i + 2])
        self._bias_m = float(s[kernel.EST_BIAS])

    # --- the error itself ----------------------------------------------------------
    @property
    def bias_m(self) -> float:
        """The altitude bias (estimate above truth) [m], as of the last position sample."""
        self._sync()
        return self._bias_m

    @property
    def altitude_error_m(self) -> float:
        """Estimate minus truth of the altitude (up) [m], as of the last position sample."""
        self._sync()
        return self._bias_m + self._alt.value + self._alt_wander.value + self._alt_noise.value

    def attitude_error_rad(self) -> Vec3:
        """Roll, pitch, yaw errors without their white noise [rad], as of the last attitude sample."""
        self._sync()
        return (self._tilt[0].value + self._tilt_wander[0].x, self._tilt[1].value + self._tilt_wander[1].x,
                self._yaw.x)

    @staticmethod
    def _dt(last_ms: int | None, t_ms: int, what: str) -> float:
        if last_ms is None:
            return 0.0
        if t_ms < last_ms:
            raise ValueError(f"{what} sample at t={t_ms} ms is older than the last one ({last_ms} ms)")
        return (t_ms - last_ms) * 1e-3

    # --- samples ----------------------------------------------------------------------
    def attitude(self, t_ms: int, euler_rad: Vec3, rates_rad_s: Vec3) -> AttitudeEstimate:
        """The attitude estimate at ``t_ms`` from the true Euler angles and body rates (NED/FRD)."""
        h = self._dt(self._t_att_ms, t_ms, "attitude")
        self._t_att_ms = t_ms
        if self._state is not None:
            self._rng.standard_normal(out=self._n_att)
            e, q, r = kernel.estimate_attitude(self._state, h, self._n_att, euler_rad, rates_rad_s)
            return AttitudeEstimate(t_ms, e, q, r)
        m = self.model
        n = self._rng.standard_normal(11).tolist()  # Python floats: numpy scalars make every operation slow
        if h > 0.0:
            procs: tuple[_Cascade | _GaussMarkov, ...] = (*self._tilt, *self._tilt_wander, self._yaw)
            for proc, ni in zip(procs, n[:5]):
                proc.step(h, ni)
        e_roll, e_pitch, e_yaw = self.attitude_error_rad()
        w = m.attitude_white_rad
        roll = euler_rad[0] + e_roll + w * n[5]
        pitch = euler_rad[1] + e_pitch + w * n[6]
        yaw = _wrap(euler_rad[2] + e_yaw + w * n[7])
        r = m.rate_white_rad_s
        rates = (rates_rad_s[0] + r * n[8], rates_rad_s[1] + r * n[9], rates_rad_s[2] + r * n[10])
        return AttitudeEstimate(t_ms, (roll, pitch, yaw), euler_to_quaternion(roll, pitch, yaw), rates)

    def position(self, t_ms: int, position_m: Vec3, velocity_m_s: Vec3, landed: bool) -> PositionEstimate:
        """The local position estimate at ``t_ms`` from the true NED position and velocity.

        ``landed`` selects the altitude bias the estimate settles to (ground offset or
        flight bias)."""
        h = self._dt(self._t_pos_ms, t_ms, "position")
        self._t_pos_ms = t_ms
        if self._state is not None:
            if h > 0.0:
                self._rng.standard_normal(out=self._n_pos)
            pos, vel = kernel.estimate_position(self._state, h, self._n_pos, position_m, velocity_m_s, landed)
            return PositionEstimate(t_ms, pos, vel)
        m = self.model
        target = self.ground_offset_m if landed else m.flight_bias_m
        bias_rate = 0.0
        if h > 0.0:
            n = self._rng.standard_normal(5).tolist()
            phi = math.exp(-h / m.bias_tau_s)
            self._bias_m = target + (self._bias_m - target) * phi
            bias_rate = (target - self._bias_m) / m.bias_tau_s
            self._alt.step(h, n[0])
            self._xy[0].step(h, n[1])
            self._xy[1].step(h, n[2])
            self._alt_wander.step(h, n[3])
            self._alt_noise.step(h, n[4])
        up_err = self.altitude_error_m
        up_rate = bias_rate + self._alt.rate + self._alt_wander.rate
        ex, ey = self._xy
        pos = (position_m[0] + ex.value, position_m[1] + ey.value, position_m[2] - up_err)
        vel = (velocity_m_s[0] + ex.rate, velocity_m_s[1] + ey.rate, velocity_m_s[2] - up_rate)
        return PositionEstimate(t_ms, pos, vel)
