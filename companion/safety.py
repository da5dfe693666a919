"""Last checks on what the companion sends (pure math).

* Thrust limits: normalised thrust within [0, 1]; body rates within the
  autopilot's maximum rates.
* Tilt limit: beyond the model's ``tilt_max_rad`` the roll and pitch rate
  setpoints are replaced by a levelling command, ``-LEVEL_GAIN_PER_S`` times the
  FRD roll and pitch angles (PX4's default attitude P, MC_ROLL_P = 4 /s), limited
  to the maximum rates; thrust and yaw rate are kept.
* Never NaN or inf: a setpoint with a non-finite field is not sent; the caller
  sends :func:`hover` instead (hover thrust, zero rates).
"""

from __future__ import annotations

import math

from companion.actuation import Setpoint
from mavwire import px4

Vec3 = tuple[float, float, float]

LEVEL_GAIN_PER_S = px4.DEFAULTS["MC_ROLL_P"]
IDLE = Setpoint(0.0, (0.0, 0.0, 0.0))
"""Zero thrust, zero rates: what is streamed on the ground and while the autopilot lands."""


def hover(hover_thrust_norm: float) -> Setpoint:
    """The safe command in flight: hover thrust (0..1), zero body rates."""
    return Setpoint(hover_thrust_norm, (0.0, 0.0, 0.0))


def is_finite_setpoint(sp: Setpoint) -> bool:
    r = sp.rates_frd_rad_s
    return math.isfinite(sp.thrust_norm) and math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])


def within_limits(sp: Setpoint, rate_max_rad_s: Vec3) -> bool:
    """Whether thrust is within 0..1 and every rate within its maximum (finite values)."""
    r = sp.rates_frd_rad_s
    return (0.0 <= sp.thrust_norm <= 1.0 and abs(r[0]) <= rate_max_rad_s[0]
            and abs(r[1]) <= rate_max_rad_s[1] and abs(r[2]) <= rate_max_rad_s[2])


def tilt_rad(roll_rad: float, pitch_rad: float) -> float:
    """Angle between body z and world z [rad] for ZYX Euler roll and pitch."""
    c = math.cos(roll_rad) * math.cos(pitch_rad)
    return math.acos(max(-1.0, min(1.0, c)))


def level(sp: Setpoint, roll_frd_rad: float, pitch_frd_rad: float, rate_max_rad_s: Vec3) -> Setpoint:
    """``sp`` with roll and pitch rates replaced by the levelling command (FRD angles in rad)."""
    p = max(-rate_max_rad_s[0], min(rate_max_rad_s[0], -LEVEL_GAIN_PER_S * roll_frd_rad))
    q = max(-rate_max_rad_s[1], min(rate_max_rad_s[1], -LEVEL_GAIN_PER_S * pitch_frd_rad))
    return Setpoint(sp.thrust_norm, (p, q, sp.rates_frd_rad_s[2]))
