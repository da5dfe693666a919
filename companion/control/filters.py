"""Filters between the autopilot's reported attitude and the attitude law (pure math).

ATTITUDE reports the estimator's angle but the gyro's rate: the angle carries the
estimate's own wander ``n`` (rough at the 4-8 ms scale), the rate a little white
noise and none of that wander. Fed straight to the law, the gyro terms hold the
vehicle at its true attitude (so the estimate's error stays as large as its
wander above about 8.5 rad/s) while both noises pass into the torque tick by tick
(docs/controller-derivation.md, "Filtering the attitude on the estimate", which also
says why the companion does not fly it by default: following the estimate's wander is
what costs the torque activity, so the filter trades one px4-profile target for the other).

:func:`step` is, per axis, a low-pass on the gyro rate followed by a second-order
complementary observer that fuses the reported angle with the integrated filtered
rate::

    r_f' = w_g (r_m - r_f)                     gyro low-pass, cutoff w_g
    a'   = r_f + b + k1 (y_m - a)              angle: integrated rate, corrected
    b'   = k2 (y_m - a)                        the rate the estimate moves at beyond the gyro

with ``k1 = 2 zeta w_o``, ``k2 = w_o^2``. The law is given the angle ``a`` and the
rate ``r_f + b``. From the reported angle to ``a`` the observer is
``(k1 s + k2) / (s^2 + k1 s + k2)`` and from the gyro ``s^2 / (s^2 + k1 s + k2)``
(times the low-pass): below ``w_o`` the law sees the estimate, and so makes the
vehicle follow the estimate's wander; above it the gyro. The rate handed on,
``r_f + b``, has no direct term of the reported angle (``b`` integrates it), so the
estimate's per-tick roughness reaches the torque only integrated.

Each step solves the equations exactly over the step's dt (from the stamps): the
low-pass for the reported rate held over the step, then the observer for the reported
angle and the new filtered rate held over it. Irregular ticks (4, 8, 16 ms) are
therefore handled without a kick (with a still gyro one 8 ms step is two 4 ms steps to
rounding); yaw's innovation is wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeFilter:
    """Constants of :func:`step` (rad/s; see module doc).

    ``gyro_cutoff_rad_s`` > 0 is ``w_g``, the gyro low-pass's corner; ``observer_rad_s``
    > 0 is ``w_o``, the frequency below which the law follows the reported angle;
    ``damping`` > 0 is ``zeta``.
    """

    gyro_cutoff_rad_s: float
    observer_rad_s: float
    damping: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gyro_cutoff_rad_s", "observer_rad_s", "damping"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"AttitudeFilter.{name} must be a finite number > 0, got {v!r}")


class FilterState(NamedTuple):
    """Per FRD axis: the filtered rate ``r_f`` [rad/s], the angle ``a`` [rad], the extra rate ``b`` [rad/s]."""

    rate_rad_s: Vec3
    angle_rad: Vec3
    extra_rate_rad_s: Vec3


def initial_state(euler_rad: Vec3, rates_rad_s: Vec3) -> FilterState:
    """A filter at rest on the first reported sample (no transient at the start)."""
    return FilterState(rates_rad_s, euler_rad, (0.0, 0.0, 0.0))


def _wrap(x: float) -> float:
    return x - 2.0 * math.pi * math.floor((x + math.pi) / (2.0 * math.pi))


def _axis(f: AttitudeFilter, rf: float, a: float, b: float, y: float, r: float, h: float,
          wrap: bool) -> tuple[float, float, float]:
    # Gyro low-pass, exact for a rate held over the step.
    rf = r + (rf - r) * math.exp(-f.gyro_cutoff_rad_s * h)
    # Observer error dynamics e = y - a with y, rf held over the step:
    # e'' + k1 e' + k2 e = 0 after subtracting the forced part, e' = -(rf + b) - k1 e, b' = k2 e.
    # Solved exactly for the critically damped / under- / over-damped cases.
    w = f.observer_rad_s
    z = f.damping
    e0 = _wrap(y - a) if wrap else y - a
    v0 = -(rf + b) - 2.0 * z * w * e0          # e'(0)
    if abs(z - 1.0) < 1e-9:
        ex = math.exp(-w * h)
        e1 = (e0 + (v0 + w * e0) * h) * ex
        v1 = (v0 - w * (v0 + w * e0) * h) * ex
    elif z < 1.0:
        wd = w * math.sqrt(1.0 - z * z)
        ex = math.exp(-z * w * h)
        c, s = math.cos(wd * h), math.sin(wd * h)
        c2 = (v0 + z * w * e0) / wd
        e1 = ex * (e0 * c + c2 * s)
        v1 = ex * ((c2 * wd - z * w * e0) * c - (e0 * wd + z * w * c2) * s)
    else:
        q = w * math.sqrt(z * z - 1.0)
        l1, l2 = -z * w + q, -z * w - q
        c1 = (v0 - l2 * e0) / (l1 - l2)
        c2 = e0 - c1
        e1 = c1 * math.exp(l1 * h) + c2 * math.exp(l2 * h)
        v1 = c1 * l1 * math.exp(l1 * h) + c2 * l2 * math.exp(l2 * h)
    # b = -(e' + k1 e) - rf
    b = -(v1 + 2.0 * z * w * e1) - rf
    a = y - e1
    return rf, a, b


def step(f: AttitudeFilter, st: FilterState, euler_rad: Vec3, rates_rad_s: Vec3, dt_s: float) -> FilterState:
    """Advance the filter by ``dt_s`` [s] >= 0 to the reported sample (``euler_rad`` roll,
    pitch, yaw [rad]; ``rates_rad_s`` FRD body rates [rad/s]). The law's angle is
    ``new.angle_rad``, its rate :func:`rate`. ``dt_s`` 0 leaves the state as it was."""
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ValueError(f"dt_s must be a finite number >= 0 [s], got {dt_s!r}")
    if dt_s == 0.0:
        return st
    out = [_axis(f, st.rate_rad_s[i], st.angle_rad[i], st.extra_rate_rad_s[i], euler_rad[i], rates_rad_s[i],
                 dt_s, i == 2) for i in range(3)]
    a2 = _wrap(out[2][1])
    return FilterState((out[0][0], out[1][0], out[2][0]), (out[0][1], out[1][1], a2),
                       (out[0][2], out[1][2], out[2][2]))


def rate(st: FilterState) -> Vec3:
    """The rate handed to the law [rad/s]: the filtered gyro plus the estimate's own rate ``b``."""
    r, b = st.rate_rad_s, st.extra_rate_rad_s
    return (r[0] + b[0], r[1] + b[1], r[2] + b[2])

