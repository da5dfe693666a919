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
(0.0195 averaged), 1/e time 3.2-4.2 s (3.85 averaged), mean within 0.012 rad of zero;
step-to-step noise is below 1 mm / 0.5 mrad. The model (:data:`PX4_SIH`; its
altitude parameters are the averages rounded, its roll error a little below the
average, which the manoeuvring roll-step and Hold flights raise):

* altitude error = bias + drift. The bias relaxes (first order, ``bias_tau_s``)
  towards ``ground_offset_m`` (drawn once per run from a uniform range) while
  landed and towards ``flight_bias_m`` in the air. The drift is a critically
  damped second-order Gauss-Markov process (two identical first-order stages in
  cascade) whose autocorrelation ``(1 + a|t|) exp(-a|t|)`` falls to 1/e at
  ``drift_corr_s``. A second-order process has a derivative, so the reported
  velocity error is the derivative of the position error (bias rate plus drift
  rate): velocity and position stay consistent, as an estimator's do.
* horizontal position: the same second-order drift (no bias), per axis.
* attitude: first-order Gauss-Markov errors on roll, pitch and yaw plus a small
  white noise; body rates carry a small white noise (the filtered gyro).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# 1/e time of (1 + x) exp(-x) in units of 1/a: the root of (1 + x) exp(-x) = exp(-1).
_CASCADE_1E = 2.1461932206205825


@dataclass(frozen=True)
class ErrorModel:
    """Parameters of the estimate's error (SI units; std are standard deviations)."""

    ground_offset_m: tuple[float, float] = (0.2, 0.45)
    """Range of the altitude offset on the ground (estimate above truth) [m], drawn per run."""
    flight_bias_m: float = 0.17
    """Altitude bias in the air (estimate above truth) [m]."""
    bias_tau_s: float = 3.0
    """Time constant of the bias moving between its ground and flight values [s]."""
    alt_drift_std_m: float = 0.27
    """Standard deviation of the altitude drift [m]."""
    alt_drift_corr_s: float = 3.3
    """Lag at which the altitude drift's autocorrelation falls to 1/e [s]."""
    xy_drift_std_m: float = 0.05
    xy_drift_corr_s: float = 3.0
    tilt_std_rad: float = 0.015
    """Standard deviation of the slow roll and pitch errors [rad]."""
    tilt_corr_s: float = 3.5
    yaw_std_rad: float = 0.01
    yaw_corr_s: float = 10.0
    attitude_white_rad: float = 3e-4
    rate_white_rad_s: float = 2e-3

    def __post_init__(self) -> None:
        lo, hi = self.ground_offset_m
        if not lo <= hi:
            raise ValueError(f"ground_offset_m must be (low, high) with low <= high, got {self.ground_offset_m}")
        for name in ("bias_tau_s", "alt_drift_corr_s", "xy_drift_corr_s", "tilt_corr_s", "yaw_corr_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("alt_drift_std_m", "xy_drift_std_m", "tilt_std_rad", "yaw_std_rad", "attitude_white_rad",
                     "rate_white_rad_s"):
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
    """A critically damped second-order Gauss-Markov process: value and derivative."""

    __slots__ = ("a", "s1", "x1", "x2")

    def __init__(self, std: float, corr_s: float) -> None:
        self.a = _CASCADE_1E / corr_s
        self.s1 = math.sqrt(2.0) * std  # the cascade halves the first stage's variance
        self.x1 = 0.0
        self.x2 = 0.0

    def start(self, n1: float, n2: float) -> None:
        """Draw the stationary state (two standard normals)."""
        self.x1 = self.s1 * n1
        # x2 given x1: mean x1/2, variance s1^2/4 (stationary cross-covariance s1^2/2).
        self.x2 = 0.5 * self.x1 + 0.5 * self.s1 * n2

    def step(self, h_s: float, n: float) -> None:
        """Advance by ``h_s``: the first stage draws its new value, the second follows it
        over the step, so the rate after the step is the slope over it."""
        phi = math.exp(-self.a * h_s)
        self.x1 = x1 = phi * self.x1 + self.s1 * math.sqrt(1.0 - phi * phi) * n
        self.x2 = x1 + (self.x2 - x1) * phi

    @property
    def rate(self) -> float:
        return self.a * (self.x1 - self.x2)


class _GaussMarkov:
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
    per estimator update, with non-decreasing times."""

    def __init__(self, rng: np.random.Generator, model: ErrorModel = PX4_SIH) -> None:
        self.model = model
        self._rng = rng
        lo, hi = model.ground_offset_m
        self.ground_offset_m = float(rng.uniform(lo, hi)) if hi > lo else lo
        self.bias_m = self.ground_offset_m
        self._alt = _Cascade(model.alt_drift_std_m, model.alt_drift_corr_s)
        self._xy = (_Cascade(model.xy_drift_std_m, model.xy_drift_corr_s),
                    _Cascade(model.xy_drift_std_m, model.xy_drift_corr_s))
        n = rng.standard_normal(6)
        self._alt.start(n[0], n[1])
        self._xy[0].start(n[2], n[3])
        self._xy[1].start(n[4], n[5])
        self._att = (_GaussMarkov(model.tilt_std_rad, model.tilt_corr_s),
                     _GaussMarkov(model.tilt_std_rad, model.tilt_corr_s),
                     _GaussMarkov(model.yaw_std_rad, model.yaw_corr_s))
        n = rng.standard_normal(3)
        for gm, ni in zip(self._att, n):
            gm.x = gm.std * ni
        self._t_att_ms: int | None = None
        self._t_pos_ms: int | None = None

    # --- the error itself ----------------------------------------------------------
    @property
    def altitude_error_m(self) -> float:
        """Estimate minus truth of the altitude (up) [m], as of the last position sample."""
        return self.bias_m + self._alt.x2

    def attitude_error_rad(self) -> Vec3:
        """Slow part of the roll, pitch, yaw errors [rad], as of the last attitude sample."""
        return self._att[0].x, self._att[1].x, self._att[2].x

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
        m = self.model
        n = self._rng.standard_normal(9)
        if h > 0.0:
            for gm, ni in zip(self._att, n[:3]):
                gm.step(h, ni)
        w = m.attitude_white_rad
        roll = euler_rad[0] + self._att[0].x + w * n[3]
        pitch = euler_rad[1] + self._att[1].x + w * n[4]
        yaw = _wrap(euler_rad[2] + self._att[2].x + w * n[5])
        r = m.rate_white_rad_s
        rates = (rates_rad_s[0] + r * n[6], rates_rad_s[1] + r * n[7], rates_rad_s[2] + r * n[8])
        return AttitudeEstimate(t_ms, (roll, pitch, yaw), euler_to_quaternion(roll, pitch, yaw), rates)

    def position(self, t_ms: int, position_m: Vec3, velocity_m_s: Vec3, landed: bool) -> PositionEstimate:
        """The local position estimate at ``t_ms`` from the true NED position and velocity.

        ``landed`` selects the altitude bias the estimate settles to (ground offset or
        flight bias)."""
        h = self._dt(self._t_pos_ms, t_ms, "position")
        self._t_pos_ms = t_ms
        m = self.model
        target = self.ground_offset_m if landed else m.flight_bias_m
        bias_rate = 0.0
        if h > 0.0:
            n = self._rng.standard_normal(3)
            phi = math.exp(-h / m.bias_tau_s)
            self.bias_m = target + (self.bias_m - target) * phi
            bias_rate = (target - self.bias_m) / m.bias_tau_s
            self._alt.step(h, n[0])
            self._xy[0].step(h, n[1])
            self._xy[1].step(h, n[2])
        up_err = self.bias_m + self._alt.x2
        up_rate = bias_rate + self._alt.rate
        ex, ey = self._xy
        pos = (position_m[0] + ex.x2, position_m[1] + ey.x2, position_m[2] - up_err)
        vel = (velocity_m_s[0] + ex.rate, velocity_m_s[1] + ey.rate, velocity_m_s[2] - up_rate)
        return PositionEstimate(t_ms, pos, vel)
