"""PX4's default multicopter attitude and rate controller parameters (constants only).

The one source for them: the plant's parameter table (``sitl_plant.parameters``)
starts from these values, and the companion assumes them where an autopilot
does not answer for a parameter (``companion.autopilots``) and as the defaults
of its model of PX4's rate loop (``companion.actuation.RateLoopModel``). They are
the values a real PX4 (SITL with SIH, ``reference-autopilots/px4-sih/params.json``)
reports.

PX4's rate controller (``RateControl``) integrates the rate error ``e`` [rad/s]
scaled by ``max(0, 1 - (e / RATE_I_ATTENUATION_RAD_S)^2)``, so that large errors
(a flip, a hard stop) do not wind the integrator up; the plant's rate loop
(``sitl_plant.flightcontrol``, ``sitl_plant.kernel``) and the companion's inverse
of it (``companion.actuation``) use that constant from here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

Vec3 = tuple[float, float, float]

RATE_AXES = ("ROLLRATE", "PITCHRATE", "YAWRATE")
"""The middle of the rate parameters' names, roll, pitch, yaw: ``MC_<axis>_P``."""
RATE_INT_LIM_PARAMS = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
"""The rate integrators' limits, roll, pitch, yaw."""
ATTITUDE_P_PARAMS = ("MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P")
"""The attitude controller's gains, roll, pitch, yaw."""

RATE_I_ATTENUATION_RAD_S = math.radians(400.0)
"""Rate error [rad/s] at which PX4's rate integrator stops growing (attenuation 1 - (e / this)^2)."""

DEFAULTS: Mapping[str, float] = MappingProxyType({
    # Attitude P [1/s]: body-rate setpoint per rad of attitude error.
    "MC_ROLL_P": 4.0, "MC_PITCH_P": 4.0, "MC_YAW_P": 2.8,
    # Rate PID [normalised torque per rad/s, per rad, per rad/s^2]; FF [per rad/s]; K (overall gain).
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_ROLLRATE_FF": 0.0,
    "MC_ROLLRATE_K": 1.0,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003, "MC_PITCHRATE_FF": 0.0,
    "MC_PITCHRATE_K": 1.0,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0, "MC_YAWRATE_FF": 0.0,
    "MC_YAWRATE_K": 1.0,
    # Rate integrator limits [normalised torque].
    "MC_RR_INT_LIM": 0.3, "MC_PR_INT_LIM": 0.3, "MC_YR_INT_LIM": 0.3,
    # Largest rate setpoints [deg/s].
    "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
    # Yaw torque low-pass cut-off [Hz] (0: off).
    "MC_YAW_TQ_CUTOFF": 2.0,
    # Offboard loss timeout [s]: no setpoint for this long leaves OFFBOARD.
    "COM_OF_LOSS_T": 1.0,
})
"""PX4's defaults by parameter name (units in the comments); read-only."""


def rate_defaults(suffix: str) -> Vec3:
    """The roll, pitch and yaw defaults of ``MC_<axis>_<suffix>``: ``P``, ``I``, ``D``, ``FF``,
    ``K`` or ``MAX`` [deg/s]; KeyError naming the parameter for any other suffix."""
    names = [f"MC_{axis}_{suffix}" for axis in RATE_AXES]
    missing = [n for n in names if n not in DEFAULTS]
    if missing:
        raise KeyError(f"no PX4 default for {', '.join(missing)}")
    return (DEFAULTS[names[0]], DEFAULTS[names[1]], DEFAULTS[names[2]])


RATE_P: Vec3 = rate_defaults("P")
RATE_I: Vec3 = rate_defaults("I")
RATE_D: Vec3 = rate_defaults("D")
RATE_FF: Vec3 = rate_defaults("FF")
RATE_K: Vec3 = rate_defaults("K")
RATE_MAX_DEG_S: Vec3 = rate_defaults("MAX")
RATE_INT_LIM: Vec3 = (DEFAULTS[RATE_INT_LIM_PARAMS[0]], DEFAULTS[RATE_INT_LIM_PARAMS[1]],
                      DEFAULTS[RATE_INT_LIM_PARAMS[2]])
ATTITUDE_P_PER_S: Vec3 = (DEFAULTS[ATTITUDE_P_PARAMS[0]], DEFAULTS[ATTITUDE_P_PARAMS[1]],
                          DEFAULTS[ATTITUDE_P_PARAMS[2]])
