"""The emulated autopilot's parameters, as the MAVLink parameter protocol sees them.

PX4 names (and PX4 defaults) wherever PX4 has the parameter; ``SIM_*`` for the
physics of the simulated vehicle, as PX4's SIH simulator names its own. Integer
parameters are MAV_PARAM_TYPE_INT32, sent byte-wise in PARAM_VALUE's float field
(PX4 advertises PARAM_ENCODE_BYTEWISE); the others are REAL32.

Ranges are PX4's where PX4 has the parameter (its ``*_params.yaml``; no maximum
there is none here either). Values are validated on set: a value outside its range, or one that would make
the vehicle unphysical (checked by :class:`~sitl_plant.airframe.QuadParams`), is
refused and the old value kept. Parameters can also come from a file of
``NAME VALUE`` lines (``#`` comments allowed) or ``NAME=VALUE`` command-line sets.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from mavwire.px4 import DEFAULTS as PX4
from sitl_plant.airframe import ParameterError, QuadParams

INT32 = 6
REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    name: str
    kind: int
    default: float
    lo: float
    hi: float
    doc: str


def _f(name: str, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(name, REAL32, float(default), lo, hi, doc)


def _i(name: str, default: int, lo: int, hi: int, doc: str) -> ParamSpec:
    return ParamSpec(name, INT32, float(default), lo, hi, doc)


_Q = QuadParams()
# SIM_* name -> QuadParams field.
SIM_FIELDS: dict[str, str] = {
    "SIM_MASS": "mass_kg",
    "SIM_IXX": "ixx_kg_m2",
    "SIM_IYY": "iyy_kg_m2",
    "SIM_IZZ": "izz_kg_m2",
    "SIM_L_ARM": "arm_length_m",
    "SIM_KF": "kf_n_s2",
    "SIM_KM": "km_n_m_s2",
    "SIM_JR": "jr_kg_m2",
    "SIM_W_MAX": "omega_max_rad_s",
    "SIM_W_MIN": "omega_min_rad_s",
    "SIM_T_TAU": "motor_tau_s",
    "SIM_KDX": "drag_x_n_s_m",
    "SIM_KDY": "drag_y_n_s_m",
    "SIM_KDZ": "drag_z_n_s_m",
}

SPECS: tuple[ParamSpec, ...] = (
    # Commander and failsafe.
    _f("COM_OF_LOSS_T", PX4["COM_OF_LOSS_T"], 0.0, 60.0, "Offboard loss timeout [s]"),
    _i("COM_OBL_RC_ACT", 0, 0, 7, "Offboard loss action: 0 position, 1 altitude, 2 stabilised (each descends in place "
       "without manual control), 3 return, 4 land, 5 hold, 6 terminate, 7 disarm"),
    _i("NAV_RCL_ACT", 2, 0, 6, "Manual control loss action: 1 hold, 2 return, 3 land, 6 terminate (never triggers: "
       "there is no manual control to lose)"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "Disarm this long after landing [s]; <= 0 never"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "Disarm this long after arming without take-off [s]; <= 0 never"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "Takeoff altitude above home [m]"),
    _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "Delay of a deferrable failsafe's action [s]; PX4 never defers the "
       "offboard-loss fallback, the only failsafe here, so it has no effect"),
    # Multicopter attitude and rate control.
    _f("MC_ROLL_P", PX4["MC_ROLL_P"], 0.0, 12.0, "Roll attitude gain [1/s]"),
    _f("MC_PITCH_P", PX4["MC_PITCH_P"], 0.0, 12.0, "Pitch attitude gain [1/s]"),
    _f("MC_YAW_P", PX4["MC_YAW_P"], 0.0, 5.0, "Yaw attitude gain [1/s]"),
    _f("MC_ROLLRATE_P", PX4["MC_ROLLRATE_P"], 0.01, 0.5, "Roll rate P [normalised torque per rad/s]"),
    _f("MC_ROLLRATE_I", PX4["MC_ROLLRATE_I"], 0.0, math.inf, "Roll rate I"),
    _f("MC_ROLLRATE_D", PX4["MC_ROLLRATE_D"], 0.0, 0.01, "Roll rate D"),
    _f("MC_ROLLRATE_FF", PX4["MC_ROLLRATE_FF"], 0.0, math.inf, "Roll rate feed-forward"),
    _f("MC_ROLLRATE_K", PX4["MC_ROLLRATE_K"], 0.01, 5.0, "Roll rate controller gain"),
    _f("MC_PITCHRATE_P", PX4["MC_PITCHRATE_P"], 0.01, 0.6, "Pitch rate P"),
    _f("MC_PITCHRATE_I", PX4["MC_PITCHRATE_I"], 0.0, math.inf, "Pitch rate I"),
    _f("MC_PITCHRATE_D", PX4["MC_PITCHRATE_D"], 0.0, math.inf, "Pitch rate D"),
    _f("MC_PITCHRATE_FF", PX4["MC_PITCHRATE_FF"], 0.0, math.inf, "Pitch rate feed-forward"),
    _f("MC_PITCHRATE_K", PX4["MC_PITCHRATE_K"], 0.01, 5.0, "Pitch rate controller gain"),
    _f("MC_YAWRATE_P", PX4["MC_YAWRATE_P"], 0.0, 0.6, "Yaw rate P"),
    _f("MC_YAWRATE_I", PX4["MC_YAWRATE_I"], 0.0, math.inf, "Yaw rate I"),
    _f("MC_YAWRATE_D", PX4["MC_YAWRATE_D"], 0.0, math.inf, "Yaw rate D"),
    _f("MC_YAWRATE_FF", PX4["MC_YAWRATE_FF"], 0.0, math.inf, "Yaw rate feed-forward"),
    _f("MC_YAWRATE_K", PX4["MC_YAWRATE_K"], 0.01, 5.0, "Yaw rate controller gain"),
    _f("MC_RR_INT_LIM", PX4["MC_RR_INT_LIM"], 0.0, math.inf, "Roll rate integrator limit"),
    _f("MC_PR_INT_LIM", PX4["MC_PR_INT_LIM"], 0.0, math.inf, "Pitch rate integrator limit"),
    _f("MC_YR_INT_LIM", PX4["MC_YR_INT_LIM"], 0.0, math.inf, "Yaw rate integrator limit"),
    _f("MC_ROLLRATE_MAX", PX4["MC_ROLLRATE_MAX"], 0.0, 1800.0, "Max roll rate [deg/s]"),
    _f("MC_PITCHRATE_MAX", PX4["MC_PITCHRATE_MAX"], 0.0, 1800.0, "Max pitch rate [deg/s]"),
    _f("MC_YAWRATE_MAX", PX4["MC_YAWRATE_MAX"], 0.0, 1800.0, "Max yaw rate [deg/s]"),
    _f("MC_YAW_TQ_CUTOFF", PX4["MC_YAW_TQ_CUTOFF"], 0.0, 10.0, "Yaw torque low-pass cut-off [Hz]; 0 disables"),
    # Multicopter position control (hold, land, return).
    _f("MPC_THR_HOVER", 0.0, 0.1, 0.8, "Hover thrust [0..1]; default: the simulated vehicle's"),
    _f("MPC_THR_MIN", 0.12, 0.05, 0.5, "Minimum collective thrust in position control"),
    _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "Maximum collective thrust in position control"),
    _f("MPC_LAND_SPEED", 0.7, 0.3, 2.0, "Landing descent rate [m/s]"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "Max climb rate [m/s]"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "Max descent rate [m/s]"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "Max horizontal speed [m/s]"),
    _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "Horizontal speed in Return [m/s]"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "Max tilt in position control [deg]"),
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "Horizontal position gain [1/s]"),
    _f("MPC_Z_P", 1.0, 0.1, 1.5, "Vertical position gain [1/s]"),
    _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "Horizontal velocity P [1/s]"),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "Horizontal velocity I [1/s^2]"),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "Horizontal velocity D"),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "Vertical velocity P [1/s]"),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "Vertical velocity I [1/s^2]"),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "Vertical velocity D"),
    # Identity and sensor calibration (MAVSDK reads these to decide health).
    _i("MAV_SYS_ID", 1, 1, 250, "System id (read at boot; use --sysid)"),
    _i("MAV_TYPE", 2, 0, 30, "MAV_TYPE reported in HEARTBEAT"),
    _i("SYS_HITL", 0, -1, 2, "Hardware in the loop (0: off)"),
    _i("CAL_GYRO0_ID", 1310988, 0, 2**31 - 1, "Gyro calibration id (non-zero: calibrated)"),
    _i("CAL_ACC0_ID", 1310988, 0, 2**31 - 1, "Accelerometer calibration id"),
    _i("CAL_MAG0_ID", 197388, 0, 2**31 - 1, "Magnetometer calibration id"),
    # Physics of the simulated vehicle.
    _f("SIM_MASS", _Q.mass_kg, 0.01, 100.0, "Vehicle mass [kg]"),
    _f("SIM_IXX", _Q.ixx_kg_m2, 1e-6, 10.0, "Roll inertia [kg m^2]"),
    _f("SIM_IYY", _Q.iyy_kg_m2, 1e-6, 10.0, "Pitch inertia [kg m^2]"),
    _f("SIM_IZZ", _Q.izz_kg_m2, 1e-6, 10.0, "Yaw inertia [kg m^2]"),
    _f("SIM_L_ARM", _Q.arm_length_m, 0.01, 5.0, "Arm length, centre to rotor [m]"),
    _f("SIM_KF", _Q.kf_n_s2, 1e-9, 1.0, "Rotor thrust coefficient [N s^2]"),
    _f("SIM_KM", _Q.km_n_m_s2, 1e-12, 1.0, "Rotor drag-torque coefficient [N m s^2]"),
    _f("SIM_JR", _Q.jr_kg_m2, 0.0, 1.0, "Rotor inertia [kg m^2]"),
    _f("SIM_W_MAX", _Q.omega_max_rad_s, 1.0, 10000.0, "Max rotor speed [rad/s]"),
    _f("SIM_W_MIN", _Q.omega_min_rad_s, 0.0, 10000.0, "Min rotor speed while armed [rad/s]"),
    _f("SIM_T_TAU", _Q.motor_tau_s, 1e-3, 1.0, "Rotor first-order time constant [s], at least the 1 ms physics step"),
    _f("SIM_KDX", _Q.drag_x_n_s_m, 0.0, 100.0, "Translational drag, x [N s/m]"),
    _f("SIM_KDY", _Q.drag_y_n_s_m, 0.0, 100.0, "Translational drag, y [N s/m]"),
    _f("SIM_KDZ", _Q.drag_z_n_s_m, 0.0, 100.0, "Translational drag, z [N s/m]"),
    # Wind: a sine and a turbulence, each on a set of axes (bit 0 x, 1 y, 2 z, 3 roll, 4 pitch, 5 yaw).
    _f("SIM_WIND_AMP", 0.0, 0.0, 50.0, "Sine wind amplitude [m/s^2 or rad/s^2]; the paper's is 0.5"),
    _f("SIM_WIND_FREQ", 0.5, 0.0, 100.0, "Sine wind frequency [Hz]; the paper's is 0.5"),
    _i("SIM_WIND_AXES", 12, 0, 63, "Axes of the sine wind (bitmask; 12 = altitude and roll)"),
    _f("SIM_TURB_SIG", 0.0, 0.0, 50.0, "Turbulence standard deviation [m/s^2 or rad/s^2]"),
    _f("SIM_TURB_TAU", 0.5, 0.001, 100.0, "Turbulence correlation time [s]"),
    _i("SIM_TURB_AXES", 0, 0, 63, "Axes of the turbulence (bitmask)"),
    # Faults at run time (sitl_plant.faults; on top of --fault; seeded by --seed).
    _f("SIM_FLT_LOSS", 0.0, 0.0, 1.0, "Loss of outgoing datagrams on every link [0..1]"),
    _f("SIM_FLT_DELAY", 0.0, 0.0, 10000.0, "Delay of outgoing datagrams on every link [ms of simulated time]"),
    _f("SIM_FLT_JITTER", 0.0, 0.0, 10000.0, "Extra delay of outgoing datagrams, uniform in 0..this "
       "[ms of simulated time]"),
    _f("SIM_FLT_REORDER", 0.0, 0.0, 1.0, "Share of outgoing datagrams held until the next one has gone "
       "(the two swap) [0..1]"),
    _f("SIM_FLT_DUP", 0.0, 0.0, 1.0, "Share of outgoing datagrams sent twice [0..1]"),
    _i("SIM_FLT_ROTOR", 0, 0, 4, "Rotor losing efficiency, 1..4 (0: none)"),
    _f("SIM_FLT_ROT_EFF", 1.0, 0.0, 1.0, "Thrust and torque efficiency of SIM_FLT_ROTOR [0..1]"),
    _f("SIM_FLT_POS_B", 0.0, -1000.0, 1000.0, "North bias added to the reported position estimate [m] "
       "(px4 profile)"),
)
LINK_FAULT_PARAMS = ("SIM_FLT_LOSS", "SIM_FLT_DUP", "SIM_FLT_REORDER", "SIM_FLT_DELAY", "SIM_FLT_JITTER")
"""The run-time link faults (outgoing, every link), in the order of LinkFault's fields."""
FAULT_PARAMS = frozenset({*LINK_FAULT_PARAMS, "SIM_FLT_ROTOR", "SIM_FLT_ROT_EFF", "SIM_FLT_POS_B"})
BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}
WIND_PARAMS = {"SIM_WIND_AMP", "SIM_WIND_FREQ", "SIM_WIND_AXES", "SIM_TURB_SIG", "SIM_TURB_TAU", "SIM_TURB_AXES"}


class ParamTable:
    """Live parameter values by name, in a fixed order (the protocol's index)."""

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._values = {s.name: s.default for s in SPECS}
        self._values["MPC_THR_HOVER"] = hover_thrust(self.vehicle())
        self._hover_set = False
        self.names = [s.name for s in SPECS]
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, value: float) -> float:
        """Set ``name`` to ``value`` (validated) and return the value now in force.

        Raises :class:`ParameterError` naming the parameter for an unknown name or
        a refused value. Integer parameters are rounded.
        """
        spec = BY_NAME.get(name)
        if spec is None:
            raise ParameterError(f"unknown parameter {name!r}")
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise ParameterError(f"{name}: value must be a finite number, got {value!r}")
        v = float(round(value)) if spec.kind == INT32 else float(value)
        if not spec.lo <= v <= spec.hi:
            raise ParameterError(f"{name}: {v:g} is outside [{spec.lo:g}, {spec.hi:g}]")
        old = self._values[name]
        self._values[name] = v
        if name in SIM_FIELDS:
            try:
                vehicle = self.vehicle()
            except ParameterError as exc:
                self._values[name] = old
                raise ParameterError(f"{name}: {exc}") from None
            if not self._hover_set:
                self._values["MPC_THR_HOVER"] = min(0.8, max(0.1, hover_thrust(vehicle)))
        if name == "MPC_THR_HOVER":
            self._hover_set = True
        return v

    def vehicle(self) -> QuadParams:
        """The physical parameters the SIM_* values describe."""
        return QuadParams(**{field: self._values[name] for name, field in SIM_FIELDS.items()})

    def items(self) -> Iterable[tuple[str, float]]:
        return ((n, self._values[n]) for n in self.names)


def hover_thrust(p: QuadParams) -> float:
    """Collective thrust fraction [0..1] that carries the vehicle's weight."""
    return p.mass_kg * p.gravity_m_s2 / p.max_thrust_n


_LINE = re.compile(r"^\s*([A-Z][A-Z0-9_]*)\s*[=\s]\s*(\S+)\s*$")


def parse_assignment(text: str, where: str) -> tuple[str, float]:
    """``NAME=VALUE`` or ``NAME VALUE`` -> (name, value); errors name ``where``."""
    m = _LINE.match(text)
    if not m:
        raise ParameterError(f"{where}: expected NAME=VALUE, got {text.strip()!r}")
    try:
        return m.group(1), float(m.group(2))
    except ValueError:
        raise ParameterError(f"{where}: {m.group(1)}: value {m.group(2)!r} is not a number") from None


def load_param_file(path: str | Path) -> dict[str, float]:
    """Read ``NAME VALUE`` lines (blank lines and ``#`` comments ignored)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read parameter file: {exc.strerror or exc}") from None
    out: dict[str, float] = {}
    for n, line in enumerate(lines, 1):
        line = line.split("#", 1)[0]
        if line.strip():
            name, value = parse_assignment(line, f"{path}:{n}")
            if name not in BY_NAME:
                raise ParameterError(f"{path}:{n}: unknown parameter {name!r}")
            out[name] = value
    return out
