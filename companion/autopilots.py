"""What the companion knows about each autopilot family (pure: no I/O, no clock).

PX4
    custom_mode = main << 16 | sub << 24; the companion flies in OFFBOARD (main 6)
    and lands in AUTO_LAND (main 4, sub 6). DO_SET_MODE takes param1 = base mode
    with CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed, as MAVSDK sends it),
    param2 = main, param3 = sub. Hover thrust MPC_THR_HOVER; rate loop
    MC_{ROLL,PITCH,YAW}RATE_{P,I,D,FF,K}, MC_{RR,PR,YR}_INT_LIM, MC_*RATE_MAX
    [deg/s]; offboard loss timeout COM_OF_LOSS_T [s]. INT32 parameters are sent
    bytewise in PARAM_VALUE's float.

ArduPilot Copter
    custom_mode is the mode number; the companion flies in GUIDED_NOGPS (20) with
    GUID_OPTIONS bit 3 (8) set, so that SET_ATTITUDE_TARGET's ``thrust`` is
    normalised thrust in MOT_THST_HOVER's units instead of a climb rate, and lands
    in LAND (9). DO_SET_MODE: param1 = 1 (CUSTOM_MODE_ENABLED), param2 = mode.
    Rate loop ATC_RAT_{RLL,PIT,YAW}_{P,I,D,FF,IMAX,FLTT,FLTE,FLTD}, angle P
    ATC_ANG_{RLL,PIT,YAW}_P, input shaping ATC_ACC_{R,P,Y}_MAX [deg/s^2],
    ATC_RATE_{R,P,Y}_MAX [deg/s], ATC_RATE_FF_ENAB, ATC_ANGLE_BOOST (the
    attitude-command model of companion.actuation_ardupilot; ArduCopter 4.8
    names, its defaults when absent; the acceleration limits also under their
    older names ATC_ACCEL_*_MAX in cdeg/s^2). Parameters are sent as C casts to float.
    Setpoints are held for GUID_TIMEOUT (3 s).

Both: collective thrust is linear in the normalised command with the hover
value as given by the hover parameter (see companion.actuation).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

from companion.actuation import RateLoopModel
from companion.actuation_ardupilot import ArduPilotAttitudeModel
from mavwire import px4

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
_INT_PARAM_TYPES = {1, 2, 3, 4, 5, 6}  # MAV_PARAM_TYPE_UINT8 .. INT32

Vec3 = tuple[float, float, float]


class Mode(NamedTuple):
    name: str
    custom_mode: int


_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
             8: "RATTITUDE", 9: "SIMPLE"}
_PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
             9: "PRECLAND", 10: "VTOL_TAKEOFF"}
_COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
                 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL",
                 28: "TURTLE"}


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Autopilot:
    """One autopilot family: its modes, parameters and conventions."""

    name: str
    """``px4`` or ``ardupilot``."""
    control_mode: Mode
    land_mode: Mode
    hover_param: str
    required_params: tuple[str, ...]
    optional_params: Mapping[str, float]
    """Parameters read if present, else the value given (the family's default)."""
    mode_attempts: int
    """How many times DO_SET_MODE is tried until HEARTBEAT shows the mode."""
    arm_until_accepted: bool
    """Arming is refused while the autopilot settles: retry until ACCEPTED."""
    reports_rate_setpoint: bool = False
    """ATTITUDE_TARGET reports the body rates and thrust of the rate setpoint as received
    (PX4-like: sitl-plant and the test autopilot; PX4 itself sends ATTITUDE_TARGET only when
    its attitude setpoint updates, so in rate offboard the check rarely has reports).
    ArduPilot reports its shaped attitude-controller target instead: not compared."""

    def mode_name(self, custom_mode: int) -> str:
        """A readable name of a HEARTBEAT custom_mode."""
        if self.name == "px4":
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            if main == 4:
                return f"AUTO_{_PX4_AUTO.get(sub, sub)}"
            return _PX4_MAIN.get(main, f"main mode {main}")
        return _COPTER_MODES.get(custom_mode, f"mode {custom_mode}")

    def is_mode(self, custom_mode: int, mode: Mode) -> bool:
        """Whether HEARTBEAT custom_mode shows ``mode`` (PX4: main mode, and sub mode in AUTO)."""
        if self.name == "px4":
            main = (custom_mode >> 16) & 0xFF
            if main != (mode.custom_mode >> 16) & 0xFF:
                return False
            return main != 4 or (custom_mode >> 24) & 0xFF == (mode.custom_mode >> 24) & 0xFF
        return custom_mode == mode.custom_mode

    def set_mode_params(self, mode: Mode, armed: bool) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 for ``mode``."""
        if self.name == "px4":
            base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            return float(base), float((mode.custom_mode >> 16) & 0xFF), float((mode.custom_mode >> 24) & 0xFF)
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.custom_mode), 0.0

    def decode_param(self, value: float, param_type: int) -> float:
        """PARAM_VALUE's float -> the parameter's value (PX4 sends integers bytewise)."""
        if self.name == "px4" and param_type in _INT_PARAM_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return float(value)

    def encode_param(self, value: float, param_type: int) -> float:
        """A parameter's value -> PARAM_SET's float (the inverse of :meth:`decode_param`)."""
        if self.name == "px4" and param_type in _INT_PARAM_TYPES:
            return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
        return float(value)

    def rate_loop(self, params: Mapping[str, float], torque_scale_n_m: Vec3) -> RateLoopModel:
        """The autopilot's rate controller as :class:`RateLoopModel`, from its parameters."""
        def v(*names: str) -> Vec3:
            return (params[names[0]], params[names[1]], params[names[2]])

        if self.name == "px4":
            axes = ("MC_ROLLRATE_", "MC_PITCHRATE_", "MC_YAWRATE_")
            return RateLoopModel(
                p=v(*(a + "P" for a in axes)), i=v(*(a + "I" for a in axes)), d=v(*(a + "D" for a in axes)),
                ff=v(*(a + "FF" for a in axes)), k=v(*(a + "K" for a in axes)),
                int_lim=v("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM"),
                rate_max_rad_s=tuple(math.radians(x) for x in v(*(a + "MAX" for a in axes))),  # type: ignore[arg-type]
                torque_scale_n_m=torque_scale_n_m,
                yaw_torque_cutoff_hz=params["MC_YAW_TQ_CUTOFF"],
            )
        axes = ("ATC_RAT_RLL_", "ATC_RAT_PIT_", "ATC_RAT_YAW_")
        return RateLoopModel(
            p=v(*(a + "P" for a in axes)), i=v(*(a + "I" for a in axes)), d=v(*(a + "D" for a in axes)),
            ff=v(*(a + "FF" for a in axes)), int_lim=v(*(a + "IMAX" for a in axes)),
            torque_scale_n_m=torque_scale_n_m, yaw_torque_cutoff_hz=0.0,
        )

    def actuation(self, params: Mapping[str, float],
                  torque_scale_n_m: Vec3) -> RateLoopModel | ArduPilotAttitudeModel:
        """The model of the path a SET_ATTITUDE_TARGET (type_mask 128) takes in this autopilot:
        PX4's rate controller (:meth:`rate_loop`), or ArduCopter's attitude controller with
        input shaping, angle P, rate PID and angle boost
        (``companion.actuation_ardupilot``), every value from ``params``."""
        if self.name == "px4":
            return self.rate_loop(params, torque_scale_n_m)
        axes = ("RLL", "PIT", "YAW")

        def v(fmt: str, scale: float = 1.0) -> Vec3:
            return (params[fmt.format(axes[0])] * scale, params[fmt.format(axes[1])] * scale,
                    params[fmt.format(axes[2])] * scale)

        deg = math.pi / 180.0
        accel = tuple(_accel_max_deg_s2(params, axis) * deg for axis in "RPY")
        angle_rate = (params["ATC_RATE_R_MAX"] * deg, params["ATC_RATE_P_MAX"] * deg, params["ATC_RATE_Y_MAX"] * deg)
        acro = (params["ACRO_RP_RATE"] * deg, params["ACRO_RP_RATE"] * deg, params["ACRO_Y_RATE"] * deg)
        command_max = tuple(a if a > 0.0 else b for a, b in zip(angle_rate, acro))
        return ArduPilotAttitudeModel(
            rate_p=v("ATC_RAT_{}_P"), rate_i=v("ATC_RAT_{}_I"), rate_d=v("ATC_RAT_{}_D"), rate_ff=v("ATC_RAT_{}_FF"),
            rate_imax=v("ATC_RAT_{}_IMAX"), filt_t_hz=v("ATC_RAT_{}_FLTT"), filt_e_hz=v("ATC_RAT_{}_FLTE"),
            filt_d_hz=v("ATC_RAT_{}_FLTD"), angle_p=v("ATC_ANG_{}_P"),
            accel_max_rad_s2=accel, angle_rate_max_rad_s=angle_rate,  # type: ignore[arg-type]
            command_rate_max_rad_s=command_max,  # type: ignore[arg-type]
            ff_enabled=params["ATC_RATE_FF_ENAB"] != 0.0, angle_boost=params["ATC_ANGLE_BOOST"] != 0.0,
            torque_scale_n_m=torque_scale_n_m,
        )

    def setpoint_timeout_s(self, params: Mapping[str, float]) -> float:
        """How long the autopilot keeps a setpoint alive [s] (PX4 COM_OF_LOSS_T; ArduPilot GUID_TIMEOUT 3 s)."""
        return params.get("COM_OF_LOSS_T", 3.0)


def _px4_rate_defaults() -> dict[str, float]:
    """PX4's defaults of the rate loop and the offboard loss timeout, by parameter name."""
    names = [f"MC_{axis}_{suffix}" for axis in px4.RATE_AXES for suffix in ("P", "I", "D", "FF", "K", "MAX")]
    return {name: px4.DEFAULTS[name] for name in (*names, *px4.RATE_INT_LIM_PARAMS, "MC_YAW_TQ_CUTOFF", "COM_OF_LOSS_T")}


_ACCEL_MAX_DEFAULT_DEG_S2 = {"R": 1100.0, "P": 1100.0, "Y": 270.0}


def _accel_max_deg_s2(params: Mapping[str, float], axis: str) -> float:
    """ArduCopter's attitude acceleration limit [deg/s^2]: ATC_ACC_{axis}_MAX (ArduCopter 4.8,
    deg/s^2), else ATC_ACCEL_{axis}_MAX (earlier versions, cdeg/s^2), else the default."""
    new = params.get(f"ATC_ACC_{axis}_MAX", math.nan)
    if math.isfinite(new):
        return new
    old = params.get(f"ATC_ACCEL_{axis}_MAX", math.nan)
    return old * 0.01 if math.isfinite(old) else _ACCEL_MAX_DEFAULT_DEG_S2[axis]


def _ardupilot_rate_defaults() -> dict[str, float]:
    """ArduCopter's defaults (4.8) of everything the attitude-command model reads."""
    out: dict[str, float] = {}
    for axis, (p, i, d, flte) in {"RLL": (0.135, 0.135, 0.0036, 0.0), "PIT": (0.135, 0.135, 0.0036, 0.0),
                                  "YAW": (0.18, 0.018, 0.0, 2.5)}.items():
        out.update({f"ATC_RAT_{axis}_P": p, f"ATC_RAT_{axis}_I": i, f"ATC_RAT_{axis}_D": d,
                    f"ATC_RAT_{axis}_FF": 0.0, f"ATC_RAT_{axis}_IMAX": 0.5, f"ATC_RAT_{axis}_FLTT": 20.0,
                    f"ATC_RAT_{axis}_FLTE": flte, f"ATC_RAT_{axis}_FLTD": 20.0, f"ATC_ANG_{axis}_P": 4.5})
    # The acceleration limits changed name and unit: probed under both (NaN: no warning when absent).
    out.update({f"ATC_ACC_{a}_MAX": math.nan for a in "RPY"})
    out.update({f"ATC_ACCEL_{a}_MAX": math.nan for a in "RPY"})
    out.update({"ATC_RATE_R_MAX": 0.0, "ATC_RATE_P_MAX": 0.0, "ATC_RATE_Y_MAX": 0.0,  # deg/s, 0: off
                "ACRO_RP_RATE": 360.0, "ACRO_Y_RATE": 202.5, "ATC_RATE_FF_ENAB": 1.0, "ATC_ANGLE_BOOST": 1.0})
    return out


PX4 = Autopilot(
    name="px4",
    control_mode=Mode("OFFBOARD", _px4_mode(6)),
    land_mode=Mode("AUTO_LAND", _px4_mode(4, 6)),
    hover_param="MPC_THR_HOVER",
    required_params=("MPC_THR_HOVER",),
    optional_params=_px4_rate_defaults(),
    mode_attempts=2,
    arm_until_accepted=False,
    reports_rate_setpoint=True,
)

ARDUPILOT = Autopilot(
    name="ardupilot",
    control_mode=Mode("GUIDED_NOGPS", 20),
    land_mode=Mode("LAND", 9),
    hover_param="MOT_THST_HOVER",
    required_params=("MOT_THST_HOVER", "GUID_OPTIONS"),
    optional_params=_ardupilot_rate_defaults(),
    mode_attempts=8,
    arm_until_accepted=True,
)

GUID_OPTIONS_THRUST_AS_THRUST = 8
"""ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is thrust, not climb rate."""

AUTOPILOTS = {"px4": PX4, "ardupilot": ARDUPILOT}
_BY_MAV_AUTOPILOT = {MAV_AUTOPILOT_PX4: PX4, MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}


def detect(mav_autopilot: int) -> Autopilot | None:
    """The family a HEARTBEAT's autopilot field names, or None if the companion does not know it."""
    return _BY_MAV_AUTOPILOT.get(mav_autopilot)
