"""Online identification of what the controller needs from the vehicle (pure math).

The controller's plant is ``x_ddot = f0 + b0 u`` per channel. Two things about an
undescribed vehicle matter most and can be learned in flight from what the
companion sends and what the autopilot reports:

Thrust per unit command (``thrust_accel_m_s2``, theta)
    Vertical acceleration per unit of normalised thrust at zero tilt:
    ``vz_dot + g = theta * thrust_norm * cos(roll) cos(pitch)``. The autopilot's
    hover value says ``theta = g / hover``; the vehicle may disagree (a stale
    MPC_THR_HOVER, MOT_THST_HOVER before its learner ran, another battery).
    Identified from velocity increments, not differentiated velocity: over a
    window of ``window_ticks`` ticks, ``y = sum(dvz) + g T`` against
    ``phi = sum(thrust cos dt)`` of the commands that acted, one scalar recursive
    least squares update per window with forgetting ``thrust_forgetting``
    (memory ``window / (1 - forgetting)`` ticks). The companion then scales
    thrust as ``max_thrust_n = mass_kg * theta``, so U1 means what the controller
    thinks it means.

Control effectiveness per axis (``effectiveness``, k, 1 = the model is right)
    Angular acceleration per commanded one: ``dp/dt = k u / I_model + d`` per FRD
    axis, with ``u`` the torque commanded for the interval and ``d`` an unknown
    slowly varying disturbance (gyroscopic terms, wind, trims). Summed over
    windows of ``effectiveness_window_ticks`` ticks, both sides are
    high-passed at ``effectiveness_highpass_hz`` (a disturbance the controller
    cancels would otherwise show in ``u`` as its mirror image and bias ``k``
    towards 0), then a two-parameter recursive least squares with forgetting
    ``effectiveness_forgetting`` per tick (so per window to its power). Opt-in: where the autopilot answers
    high frequencies late the high-passed ``k`` is below the static one
    (docs/identification.md).
    ``k`` lumps every error between the commanded torque and the vehicle's answer
    (inertia, torque scale, rate-loop model); the controller then believes
    ``I = I_model / k`` (``b0 = k / I_model``).

Convergence and bounds
    An estimate counts once it has ``min_updates`` updates and its standard
    deviation (residual variance times the RLS covariance) is below
    ``max_rel_std`` of its value; it is always held to ``[bound_low, bound_high]``
    times the prior. The flight computer adopts a converged estimate only when it
    differs from what it flies with by more than ``deadband`` (a described vehicle
    keeps its model exactly), by at most ``max_step`` per adoption.

No I/O, no clock: :func:`update` takes one tick and returns the new state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

Vec3 = tuple[float, float, float]


class IdentificationError(ValueError):
    """An identification setting is out of range; the message names it."""


@dataclass(frozen=True)
class IdentificationConfig:
    """What to identify and how (the mission file's ``[identification]``)."""

    enabled: bool = True
    thrust: bool = True
    """Identify thrust per unit command."""
    effectiveness: bool = False
    """Identify control effectiveness per axis and fly with it (opt-in: see the module doc)."""
    window_ticks: int = 25
    """Ticks per thrust update (0.1 s at 250 Hz)."""
    thrust_forgetting: float = 0.98
    """Per thrust update (memory 50 windows, 5 s at 250 Hz)."""
    effectiveness_forgetting: float = 0.998
    """Per tick (memory 500 ticks, 2 s at 250 Hz)."""
    effectiveness_window_ticks: int = 5
    """Ticks summed per effectiveness update (20 ms at 250 Hz)."""
    thrust_min_updates: int = 2
    """Thrust windows before the estimate may count (0.2 s): vertical velocity is clean enough,
    and an early adoption disturbs the climb least."""
    min_updates: int = 20
    """Effectiveness windows before an estimate may count."""
    effectiveness_max_rel_std: float = 0.05
    """An effectiveness estimate counts once its relative standard deviation is below this
    (15 % let wrong estimates through in closed loop: a nominal vehicle lost its roll)."""
    max_rel_std: float = 0.05
    """A thrust estimate counts once its relative standard deviation is below this."""
    bound_low: float = 0.25
    bound_high: float = 4.0
    deadband: float = 0.1
    max_step: float = 0.25
    effectiveness_highpass_hz: float = 2.0
    """Both sides of the effectiveness regression are high-passed at this frequency [Hz]."""
    max_tilt_rad: float = 0.6
    """Thrust is identified only below this tilt (cos tilt >= 0.83)."""

    def __post_init__(self) -> None:
        for name in ("window_ticks", "effectiveness_window_ticks"):
            if getattr(self, name) < 1:
                raise IdentificationError(f"identification.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("thrust_forgetting", "effectiveness_forgetting"):
            v = getattr(self, name)
            if not 0.5 < v <= 1.0:
                raise IdentificationError(f"identification.{name} must be in (0.5, 1], got {v!r}")
        if not 0.0 < self.bound_low < 1.0 < self.bound_high:
            raise IdentificationError("identification needs 0 < bound_low < 1 < bound_high")
        for name in ("max_rel_std", "effectiveness_max_rel_std", "deadband", "max_step", "max_tilt_rad",
                     "effectiveness_highpass_hz"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0.0:
                raise IdentificationError(f"identification.{name} must be > 0, got {v!r}")
        for name in ("min_updates", "thrust_min_updates"):
            if getattr(self, name) < 1:
                raise IdentificationError(f"identification.{name} must be >= 1, got {getattr(self, name)!r}")


class Rls1(NamedTuple):
    """Scalar recursive least squares ``y = theta phi``."""

    theta: float
    p: float
    """Covariance (per unit residual variance)."""
    n: int = 0
    sigma2: float = 0.0
    """Running residual variance."""


class Rls2(NamedTuple):
    """Two-parameter recursive least squares ``y = a phi + b``."""

    a: float
    b: float
    p: tuple[float, float, float]
    """Covariance (p_aa, p_ab, p_bb), per unit residual variance."""
    n: int = 0
    sigma2: float = 0.0


def rls1_update(s: Rls1, phi: float, y: float, forgetting: float) -> Rls1:
    """One scalar RLS step with exponential forgetting."""
    err = y - s.theta * phi
    denom = forgetting + phi * s.p * phi
    gain = s.p * phi / denom
    theta = s.theta + gain * err
    p = (s.p - gain * phi * s.p) / forgetting
    post = y - theta * phi
    return Rls1(theta, p, s.n + 1, _residual_variance(s.sigma2, s.n, post, forgetting))


def rls2_update(s: Rls2, phi: float, y: float, forgetting: float) -> Rls2:
    """One two-parameter RLS step (regressor (phi, 1)) with exponential forgetting."""
    paa, pab, pbb = s.p
    err = y - (s.a * phi + s.b)
    pa = paa * phi + pab  # P x
    pb = pab * phi + pbb
    denom = forgetting + phi * pa + pb
    ka, kb = pa / denom, pb / denom
    a, b = s.a + ka * err, s.b + kb * err
    paa = (paa - ka * pa) / forgetting
    pab = (pab - ka * pb) / forgetting
    pbb = (pbb - kb * pb) / forgetting
    post = y - (a * phi + b)
    return Rls2(a, b, (paa, pab, pbb), s.n + 1, _residual_variance(s.sigma2, s.n, post, forgetting))


def _residual_variance(sigma2: float, n: int, residual: float, forgetting: float) -> float:
    """Running variance of the a-posteriori residual: the plain mean at first, then
    exponentially weighted with the estimator's own memory."""
    w = max(1.0 / (n + 1), 1.0 - forgetting)
    return (1.0 - w) * sigma2 + w * residual * residual


def rel_std1(s: Rls1) -> float:
    """Relative standard deviation of ``theta`` (inf without data)."""
    if s.n < 2 or s.theta == 0.0:
        return math.inf
    return math.sqrt(max(0.0, s.sigma2 * s.p)) / abs(s.theta)


def rel_std2(s: Rls2) -> float:
    """Relative standard deviation of ``a`` (inf without data)."""
    if s.n < 3 or s.a == 0.0:
        return math.inf
    return math.sqrt(max(0.0, s.sigma2 * s.p[0])) / abs(s.a)


class IdState(NamedTuple):
    """Identification state: priors, estimators, the window being summed, the last tick."""

    thrust_prior: float
    """g / hover [m/s^2 per unit command]."""
    thrust: Rls1
    effectiveness: tuple[Rls2, Rls2, Rls2]
    window_y: float = 0.0
    window_phi: float = 0.0
    window_n: int = 0
    last: tuple[float, float, Vec3, Vec3, float] | None = None
    """(vz_up [m/s], thrust_norm * cos tilt, rates FRD [rad/s], commanded accel FRD [rad/s^2], dt) of the last tick."""
    hp: tuple[Vec3, Vec3, Vec3, Vec3] | None = None
    """High-passed (measured, commanded) angular acceleration and their last raw values, FRD."""
    eff_window: tuple[Vec3, Vec3, float, int] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0)
    """Effectiveness window being summed: rate change, commanded acceleration x dt, T, ticks."""


def initial_state(hover_thrust_norm: float, gravity_m_s2: float = 9.81) -> IdState:
    """Priors: the autopilot's hover thrust, the model's effectiveness (k = 1)."""
    if not 0.0 < hover_thrust_norm < 1.0:
        raise IdentificationError(f"hover thrust must be in (0, 1), got {hover_thrust_norm!r}")
    prior = gravity_m_s2 / hover_thrust_norm
    # Wide prior covariances: the first windows (a few 0.1 s) of data dominate the prior.
    thrust = Rls1(prior, 1e4)
    eff = Rls2(1.0, 0.0, (10.0, 0.0, 100.0))
    return IdState(prior, thrust, (eff, eff, eff))


class Estimates(NamedTuple):
    thrust_accel_m_s2: float | None
    """Converged thrust per unit command [m/s^2], None until converged."""
    effectiveness: tuple[float | None, float | None, float | None]
    """Converged k per FRD axis, None until converged."""


def update(cfg: IdentificationConfig, s: IdState, vz_up_m_s: float, rates_frd_rad_s: Vec3, cos_tilt: float,
           thrust_norm: float, accel_cmd_frd_rad_s2: Vec3, dt_s: float, airborne: bool,
           gravity_m_s2: float = 9.81) -> IdState:
    """One tick: the measured up velocity [m/s] and body rates [rad/s], the tilt's cosine, and
    what was commanded for the interval that starts now (thrust 0..1 as the vehicle gets it,
    angular acceleration ``u / I_model`` FRD [rad/s^2]); ``dt_s`` since the previous tick;
    ``airborne`` False (on the ground) pauses identification."""
    last = s.last
    here = (vz_up_m_s, thrust_norm * cos_tilt, rates_frd_rad_s, accel_cmd_frd_rad_s2, dt_s)
    if not cfg.enabled or last is None or not airborne or dt_s <= 0.0:
        return s._replace(last=here if airborne else None, window_y=0.0, window_phi=0.0, window_n=0, hp=None,
                          eff_window=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0))
    vz0, tc0, w0, a0, _ = last
    thrust, wy, wphi, wn = s.thrust, s.window_y, s.window_phi, s.window_n
    if cfg.thrust and cos_tilt >= math.cos(cfg.max_tilt_rad):
        wy += vz_up_m_s - vz0 + gravity_m_s2 * dt_s
        wphi += tc0 * dt_s
        wn += 1
        if wn >= cfg.window_ticks:
            if wphi > 0.0:
                thrust = rls1_update(thrust, wphi, wy, cfg.thrust_forgetting)
                lo, hi = cfg.bound_low * s.thrust_prior, cfg.bound_high * s.thrust_prior
                thrust = thrust._replace(theta=max(lo, min(hi, thrust.theta)))
            wy, wphi, wn = 0.0, 0.0, 0
    eff, hp, ew = s.effectiveness, s.hp, s.eff_window
    if cfg.effectiveness:
        # Sums over a few ticks: the rate change over the window against the commands that acted,
        # so gyro noise enters once per window, not once per tick.
        dp = tuple(ew[0][i] + rates_frd_rad_s[i] - w0[i] for i in range(3))
        sphi = tuple(ew[1][i] + a0[i] * dt_s for i in range(3))
        ew = (dp, sphi, ew[2] + dt_s, ew[3] + 1)  # type: ignore[assignment]
        if ew[3] >= cfg.effectiveness_window_ticks:
            t_w = ew[2]
            y = tuple(dp[i] / t_w for i in range(3))
            phi = tuple(sphi[i] / t_w for i in range(3))
            ew = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0)
            if hp is None:
                hp = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), y, phi)  # type: ignore[assignment]
            else:
                # The same high-pass on both sides keeps y = k phi and drops what varies slowly: the
                # disturbance the controller cancels (its mirror image would bias k towards 0).
                rc = 1.0 / (2.0 * math.pi * cfg.effectiveness_highpass_hz)
                g = rc / (rc + t_w)
                hy = tuple(g * (hp[0][i] + y[i] - hp[2][i]) for i in range(3))
                hphi = tuple(g * (hp[1][i] + phi[i] - hp[3][i]) for i in range(3))
                hp = (hy, hphi, y, phi)  # type: ignore[assignment]
                forgetting = cfg.effectiveness_forgetting ** cfg.effectiveness_window_ticks
                new = []
                for i in range(3):
                    e = rls2_update(eff[i], hphi[i], hy[i], forgetting)
                    new.append(e._replace(a=max(cfg.bound_low, min(cfg.bound_high, e.a))))
                eff = (new[0], new[1], new[2])
    return IdState(s.thrust_prior, thrust, eff, wy, wphi, wn, here, hp, ew)


def estimates(cfg: IdentificationConfig, s: IdState) -> Estimates:
    """The converged estimates (None where not converged yet)."""
    th = s.thrust.theta if (s.thrust.n >= cfg.thrust_min_updates and rel_std1(s.thrust) <= cfg.max_rel_std) else None
    ks = tuple(e.a if (e.n >= cfg.min_updates and rel_std2(e) <= cfg.effectiveness_max_rel_std) else None
               for e in s.effectiveness)
    return Estimates(th, ks)  # type: ignore[arg-type]


def adopt(cfg: IdentificationConfig, current: float, estimate: float | None) -> float:
    """The value to fly with: ``current`` unless ``estimate`` differs by more than the
    deadband, then a step of at most ``max_step`` (relative) towards it."""
    if estimate is None or abs(estimate / current - 1.0) <= cfg.deadband:
        return current
    ratio = max(1.0 / (1.0 + cfg.max_step), min(1.0 + cfg.max_step, estimate / current))
    return current * ratio
