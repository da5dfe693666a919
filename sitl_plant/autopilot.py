"""The emulated PX4 autopilot: commander, setpoints and controllers (pure math).

No I/O and no clock: the runtime hands in decoded commands and setpoints and
calls :meth:`Autopilot.advance` with simulated time. Behaviour follows PX4
(Commander, mavlink_receiver, mc_att_control, mc_rate_control, mc_pos_control,
the land detector), reduced to what a vehicle without RC, GPS or a mission needs:

* navigation states: Hold (AUTO_LOITER, the boot mode), Land, Return, Takeoff,
  Offboard; the manual modes (MANUAL, STABILIZED, ALTCTL, POSCTL, ACRO) exist but
  cannot be chosen while armed without manual control, and Mission cannot run
  without a mission flight (uploads are stored by the runtime, not flown);
* the user's intended mode (the last one commanded) and the navigation state in
  force are kept apart, as PX4's commander does: a failsafe changes only the
  latter, and the intended mode is back in force when the failsafe ends;
* arming only when landed, in a mode that can run; refusals answer
  TEMPORARILY_REJECTED with PX4's "Arming denied: ..." STATUSTEXT (the failed
  check goes to the log). ``system_status`` is UNINIT while disarmed with a
  failing arming check, as PX4 reports it;
* the offboard signal: a valid SET_ATTITUDE_TARGET within COM_OF_LOSS_T. Losing
  it in OFFBOARD is PX4's mode fallback with COM_OBL_RC_ACT: 0 Position (the
  default), 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 terminate, 7
  disarm. Without manual control (there is none here) the manual modes cannot
  run their flight task, so PX4's flight-mode manager falls back to its Descend
  task: the vehicle descends in place at MPC_LAND_SPEED, shown in the manual
  mode. The failsafe ends when the signal returns (back to OFFBOARD), when a
  mode is commanded, or at the disarm, after which the intended mode (OFFBOARD)
  shows again. NAV_RCL_ACT is not consulted: manual control was never there, so
  PX4's RC-loss failsafe stays off (``_manual_control_lost_at_arming``); PX4
  releases after mid-2025 apply NAV_RCL_ACT here instead (docs/protocol.md);
* Return flies home at the current altitude at MPC_XY_CRUISE and lands; Land
  descends at MPC_LAND_SPEED; both then disarm COM_DISARM_LAND after touchdown.
  Arming without taking off disarms after COM_DISARM_PRFLT. Takeoff (also
  chosen while disarmed, as PX4 allows) climbs MIS_TAKEOFF_ALT above home once
  armed, then holds.

Frames: the vehicle model is in the paper's frame (z up); everything the
autopilot computes is NED / FRD, converted once at its input by
:mod:`sitl_plant.frames`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mavwire.codec import mavlink
from sitl_plant import allocation, frames, kernel
from sitl_plant import flightcontrol as fc
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
WARNING = mavlink.MAV_SEVERITY_WARNING
NOTICE = mavlink.MAV_SEVERITY_NOTICE
INFO = mavlink.MAV_SEVERITY_INFO
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDING = mavlink.MAV_LANDED_STATE_LANDING
FORCE_MAGIC = 21196
"""ARM_DISARM param2 that forces arming or disarming past the checks (PX4's and the MAVLink spec's)."""
MAIN_MODE_SHIFT, SUB_MODE_SHIFT = 16, 24
"""PX4's custom_mode layout: the main mode in bits 16..23, the sub mode in bits 24..31."""
PX4_MAIN_MODE_AUTO = 4
PX4_AUTO_MISSION = 4
"""PX4's Auto main mode, and its Mission sub mode (what DO_SET_MODE with sub mode 0 asks for)."""
_MODE_FLAGS = {"custom": mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
               "manual": mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
               "stabilize": mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED, "guided": mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
               "auto": mavlink.MAV_MODE_FLAG_AUTO_ENABLED, "armed": mavlink.MAV_MODE_FLAG_SAFETY_ARMED}
IGNORE_RATES = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
"""SET_ATTITUDE_TARGET type_mask bits 1, 2, 4: the roll, pitch, yaw rate is ignored."""
IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
TAKEOFF_TRIGGER_M = 0.2
"""Flying on the estimate, a landed vehicle leaves idle only for a setpoint this far above it (as PX4's
takeoff handling triggers a takeoff) [m]."""
TAKEOFF_DONE_M = 0.2
"""Takeoff hands over to Hold within this height of its target [m]."""
RTL_HOME_REACHED_M = 1.0
"""Return starts its descent within this horizontal distance of home [m]."""
ARMING_DENIED_TEXT = "Arming denied: Resolve system health failures first"
"""PX4's STATUSTEXT for a refused arm (the reason itself travels as a MAVLink event)."""

# Navigation states: name -> (PX4 main mode, sub mode, label used in texts).
MODES: dict[str, tuple[int, int, str]] = {
    "MANUAL": (1, 0, "Manual"),
    "ALTCTL": (2, 0, "Altitude"),
    "POSCTL": (3, 0, "Position"),
    "AUTO_TAKEOFF": (4, 2, "Takeoff"),
    "AUTO_LOITER": (4, 3, "Hold"),
    "AUTO_MISSION": (4, 4, "Mission"),
    "AUTO_RTL": (4, 5, "Return"),
    "AUTO_LAND": (4, 6, "Land"),
    "ACRO": (5, 0, "Acro"),
    "OFFBOARD": (6, 0, "Offboard"),
    "STABILIZED": (7, 0, "Stabilized"),
}
_BY_MAIN_SUB = {(main, sub): name for name, (main, sub, _) in MODES.items()}
_NEEDS_MANUAL = {"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"}
_AUTO_SUBS_ACCEPTED = {2, 3, 4, 5, 6, 8, 9} | set(range(11, 19))
# COM_OBL_RC_ACT -> the navigation state of PX4's offboard-loss mode fallback.
OFFBOARD_LOSS_MODES = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "AUTO_RTL", 4: "AUTO_LAND", 5: "AUTO_LOITER"}
_DESCEND_IN_PLACE = {"POSCTL", "ALTCTL", "STABILIZED"}
"""Manual modes a failsafe can put the vehicle in: without sticks PX4 runs its Descend task in them."""


def _f32(x: float) -> float:
    """``x`` rounded to the nearest float32 (MAVLink's float)."""
    return _F32.unpack(_F32.pack(x))[0]


_F32 = struct.Struct("<f")


class AttitudeTarget(NamedTuple):
    """A decoded SET_ATTITUDE_TARGET (NED/FRD, PX4 type_mask semantics)."""

    type_mask: int
    q: tuple[float, float, float, float]
    rates: tuple[float, float, float]
    thrust: float


class CommandResult(NamedTuple):
    result: int
    texts: tuple[tuple[int, str], ...] = ()


@dataclass
class Setpoint:
    """The OFFBOARD setpoint in force."""

    use_attitude: bool = False
    use_rates: bool = False
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rates: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    thrust: float = 0.0
    type_mask: int = 0

    def __post_init__(self) -> None:
        self.rates_array = np.array(self.rates)


@dataclass
class Counters:
    bad_setpoints: int = 0
    setpoints: int = 0


@dataclass
class _Hold:
    """Where a position-controlled mode holds (NED), and its descent/target."""

    pos: tuple[float, float, float]
    yaw: float


class Autopilot:
    """The emulated autopilot driving one :class:`~sitl_plant.vehicle.Vehicle`."""

    def __init__(self, params: ParamTable, vehicle: Vehicle) -> None:
        self.params = params
        self.vehicle = vehicle
        self.armed = False
        self.nav_state = "AUTO_LOITER"
        self.user_intended_mode = "AUTO_LOITER"
        """The mode last commanded (PX4's user intended mode); ``nav_state`` differs from it in a failsafe."""
        self.failsafe = False
        self.sp = Setpoint()
        self.counters = Counters()
        self.last_setpoint_s: float | None = None
        self.arm_time_s: float | None = None
        self.landed = True
        self.landed_state = ON_GROUND
        self._ground_since_s: float | None = -math.inf  # on the ground since forever
        self._landed_at_s: float | None = None
        self._took_off = False
        self._estimate: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        """The newest navigation estimate handed in (NED position [m], velocity [m/s]); None: the truth."""
        self.home_ned = self._pos_ned()
        self._hold = _Hold(self.home_ned, 0.0)
        self._rtl_descending = False
        self._rate_state = fc.RateState()
        self._pos_state = fc.PosState()
        self._sat_pos = (False, False, False)
        self._sat_neg = (False, False, False)
        self._ctl = np.zeros(kernel.CTL_SIZE)
        self._ctl_live = False
        """Whether ``_ctl`` (the compiled path's copy) is newer than the Python controller state."""
        self._pctl = np.zeros(kernel.PCTL_SIZE)
        self._pctl_live = False
        """Whether ``_pctl`` (the compiled position modes' copy) is newer than ``_pos_state``."""
        self._nav = np.zeros(kernel.NAV_SIZE)
        self._yaw_torque_lp = 0.0
        self._texts: list[tuple[int, str]] = []
        self.denial_reason = ""
        """The arming check that failed last (PX4 sends it as an event; the runtime logs it)."""
        self.failure_reason = ""
        """What the last failsafe did (for the log)."""
        self.thrust_in_force = 0.0
        self.rates_sp_in_force = (0.0, 0.0, 0.0)
        self.q_sp_in_force = (1.0, 0.0, 0.0, 0.0)
        self.params_changed()

    def params_changed(self) -> None:
        """Re-read the controller gains and limits (call after any parameter change)."""
        self._rg = self._rate_gains()
        self._pg = self._pos_gains()
        p = self.params
        self._att_p = (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"])
        self._limits = self._rate_limits()
        dt = self.vehicle.dt_s
        cutoff = p["MC_YAW_TQ_CUTOFF"]
        self._yaw_alpha = dt / (dt + 1.0 / (2.0 * math.pi * cutoff)) if cutoff > 0.0 else 0.0
        rg = self._rg
        self._kernel_gains = np.array(rg.p + rg.i + rg.d + rg.ff + rg.k + rg.int_lim + (self._yaw_alpha,))
        vp = self.vehicle.params
        self._kernel_prm = kernel.physics_params(vp, self.vehicle.rotor_efficiency)
        pg = self._pg
        self._kernel_pos_gains = np.array([
            pg.xy_p, pg.z_p, pg.xy_vel_p, pg.xy_vel_i, pg.xy_vel_d, pg.z_vel_p, pg.z_vel_i, pg.z_vel_d,
            pg.xy_vel_max, pg.z_vel_max_up, pg.z_vel_max_dn, pg.hover_thrust, pg.thrust_min, pg.thrust_max,
            vp.gravity_m_s2 * math.tan(pg.tilt_max_rad), *self._att_p, *self._limits])

    # --- state read-outs ------------------------------------------------------
    def navigation_estimate(self, position_ned_m: tuple[float, float, float],
                            velocity_ned_m_s: tuple[float, float, float]) -> None:
        """The estimator's newest local position (NED [m]) and velocity (NED [m/s]).

        From the first call on, home, the position controller of the autopilot's own
        modes (Hold, Takeoff, Land, Return, the descent in place) and Takeoff's end fly
        on it, as PX4 flies on EKF2's estimate; without it they fly on the truth."""
        first = self._estimate is None
        self._estimate = (position_ned_m, velocity_ned_m_s)
        if first and not self.armed:
            self.home_ned = position_ned_m
            self._hold = _Hold(position_ned_m, self._hold.yaw)

    def _pos_ned(self) -> tuple[float, float, float]:
        if self._estimate is not None:
            return self._estimate[0]
        return frames.flip_vector(self.vehicle.position_m)

    def _vel_ned(self) -> tuple[float, float, float]:
        if self._estimate is not None:
            return self._estimate[1]
        return frames.flip_vector(self.vehicle.velocity_m_s)

    @property
    def custom_mode(self) -> int:
        main, sub, _ = MODES[self.nav_state]
        return (main << MAIN_MODE_SHIFT) | (sub << SUB_MODE_SHIFT)

    @property
    def base_mode(self) -> int:
        """HEARTBEAT base_mode as PX4 derives it from the control mode."""
        f = _MODE_FLAGS
        flags = f["custom"]
        s = self.nav_state
        if s in ("MANUAL", "STABILIZED", "ALTCTL", "POSCTL"):
            flags |= f["manual"] | f["stabilize"]
        elif s == "ACRO":
            flags |= f["manual"]
        elif s.startswith("AUTO_"):
            flags |= f["auto"] | f["stabilize"] | f["guided"]
        elif s == "OFFBOARD" and self.sp.use_attitude and not self.sp.use_rates:
            flags |= f["stabilize"]
        if self.armed:
            flags |= f["armed"]
        return flags

    @property
    def system_status(self) -> int:
        """MAV_STATE as PX4 reports it: disarmed UNINIT (0) while an arming check fails, else
        STANDBY (3); armed ACTIVE (4), or CRITICAL (5) in a failsafe."""
        if not self.armed:
            return mavlink.MAV_STATE_UNINIT if self._arming_denial(self.vehicle.t_s) else mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_CRITICAL if self.failsafe else mavlink.MAV_STATE_ACTIVE

    def take_texts(self) -> list[tuple[int, str]]:
        """STATUSTEXTs (severity, text) produced since the last call."""
        out, self._texts = self._texts, []
        return out

    def _say(self, severity: int, text: str) -> None:
        self._texts.append((severity, text))

    # --- offboard signal --------------------------------------------------------
    def offboard_signal(self, now_s: float) -> bool:
        t = self.last_setpoint_s
        return t is not None and now_s - t < self.params["COM_OF_LOSS_T"]

    def attitude_target(self, msg: AttitudeTarget, now_s: float) -> bool:
        """Take a SET_ATTITUDE_TARGET; returns False (and counts it) if it is invalid.

        As PX4's mavlink_receiver: the attitude is used when bit 128 is clear (rates
        given with it are not flown), the body rates only when the attitude is ignored
        and roll and pitch rates are given. Only the fields in use are checked, so a
        NaN in an ignored field does no harm. Rates are compared with their limits in
        float32, the wire's precision: a setpoint at exactly MC_*RATE_MAX passes.
        """
        m = msg.type_mask
        use_att = not (m & IGNORE_ATTITUDE)
        use_rates = not use_att and not (m & IGNORE_RATES[0]) and not (m & IGNORE_RATES[1])
        if not (use_att or use_rates):
            self.counters.bad_setpoints += 1
            return False
        vals = [r for i, r in enumerate(msg.rates) if not m & IGNORE_RATES[i]]
        if not m & IGNORE_THRUST:
            vals.append(msg.thrust)
        if use_att:
            vals += list(msg.q)
        if not all(v is not None and math.isfinite(v) for v in vals):
            self.counters.bad_setpoints += 1
            return False
        q = msg.q
        if use_att:
            n = math.sqrt(sum(c * c for c in q))
            if abs(n - 1.0) > 1e-3:
                self.counters.bad_setpoints += 1
                return False
            q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        limits = self._limits
        rates = []
        for i, r in enumerate(msg.rates):
            ignored = bool(m & IGNORE_RATES[i])
            if not ignored and _f32(abs(r)) > _f32(limits[i]):
                self.counters.bad_setpoints += 1
                return False
            rates.append(math.nan if ignored else r)
        thrust = 0.0 if m & IGNORE_THRUST else msg.thrust
        if not 0.0 <= thrust <= 1.0:
            self.counters.bad_setpoints += 1
            return False
        self.counters.setpoints += 1
        self.last_setpoint_s = now_s
        # Stored in any mode (it refreshes the offboard signal); it acts only in OFFBOARD.
        self.sp = Setpoint(use_att, use_rates, q, (rates[0], rates[1], rates[2]), thrust, m)
        return True

    def _rate_limits(self) -> tuple[float, float, float]:
        p = self.params
        return (math.radians(p["MC_ROLLRATE_MAX"]), math.radians(p["MC_PITCHRATE_MAX"]), math.radians(p["MC_YAWRATE_MAX"]))

    # --- commands ---------------------------------------------------------------
    def arm_disarm(self, arm_param: float, force_param: float, now_s: float) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM (400)."""
        forced = round(force_param) == FORCE_MAGIC if math.isfinite(force_param) else False
        if not math.isfinite(arm_param) or round(arm_param) not in (0, 1):
            return CommandResult(UNSUPPORTED, ((CRITICAL, f"Unsupported ARM_DISARM param: {arm_param:.3f}"),))
        if round(arm_param) == 1:
            if self.armed:
                return CommandResult(ACCEPTED)
            reason = self._arming_denial(now_s)
            if reason:
                self.denial_reason = reason
                return CommandResult(TEMPORARILY_REJECTED, ((CRITICAL, ARMING_DENIED_TEXT),))
            self._arm(now_s)
            texts: tuple[tuple[int, str], ...] = ((INFO, "Armed by external command"),)
            if self.nav_state == "AUTO_TAKEOFF":
                texts += ((INFO, self._takeoff_text()),)
            return CommandResult(ACCEPTED, texts)
        if not self.armed:
            return CommandResult(ACCEPTED)
        if not self.landed and not forced:
            return CommandResult(TEMPORARILY_REJECTED, ((CRITICAL, "Disarming denied: not landed"),))
        self._disarm()
        return CommandResult(ACCEPTED, ((INFO, "Disarmed by external command"),))

    def _arming_denial(self, now_s: float) -> str:
        if not self.landed:
            return "vehicle not landed"
        s = self.nav_state
        if s in _NEEDS_MANUAL:
            return "manual control lost"
        if s == "OFFBOARD" and not self.offboard_signal(now_s):
            return "offboard signal lost"
        if s in ("AUTO_LAND", "AUTO_RTL", "AUTO_MISSION"):
            return f"not allowed in {MODES[s][2]} mode"
        return ""

    def _arm(self, now_s: float) -> None:
        self.armed = True
        self.arm_time_s = now_s
        self._took_off = False
        self.failsafe = False
        self.home_ned = self._pos_ned()
        self._hold = _Hold(self._takeoff_target() if self.nav_state == "AUTO_TAKEOFF" else self.home_ned,
                           self._yaw_ned())
        self._ctl_live = False
        self._pctl_live = False
        self._rate_state = fc.RateState()
        self._pos_state = fc.PosState()
        self.vehicle.wind_start_s = self.vehicle.t_s

    def _disarm(self) -> None:
        self.armed = False
        self.arm_time_s = None
        self.thrust_in_force = 0.0
        self._end_failsafe()

    def _end_failsafe(self) -> None:
        """Leave a failsafe: the user's intended mode is in force again."""
        if self.failsafe:
            self.failsafe = False
            if self.nav_state != self.user_intended_mode:
                self._enter(self.user_intended_mode)

    def set_mode(self, base_mode: float, main: float, sub: float, now_s: float) -> CommandResult:
        """MAV_CMD_DO_SET_MODE (176) with PX4 custom modes."""
        if not all(math.isfinite(v) for v in (base_mode, main, sub)):
            return CommandResult(DENIED)
        if not int(base_mode) & _MODE_FLAGS["custom"]:
            return CommandResult(DENIED, ((WARNING, "Only custom modes are supported"),))
        main_i, sub_i = int(round(main)), int(round(sub))
        if main_i == PX4_MAIN_MODE_AUTO:
            if sub_i == 0:
                sub_i = PX4_AUTO_MISSION
            if sub_i not in _AUTO_SUBS_ACCEPTED:
                return CommandResult(TEMPORARILY_REJECTED, ((CRITICAL, "Unsupported auto mode"),))
        name = _BY_MAIN_SUB.get((main_i, sub_i)) or _BY_MAIN_SUB.get((main_i, 0))
        if name is None:
            return CommandResult(ACCEPTED)  # as PX4: an unknown main mode changes nothing
        return self.request_mode(name, now_s)

    def request_mode(self, name: str, now_s: float) -> CommandResult:
        """Switch to navigation state ``name`` if it can run (always, when disarmed)."""
        label = MODES[name][2]
        if self.armed and not self._can_run(name, now_s):
            return CommandResult(TEMPORARILY_REJECTED, ((CRITICAL, f"Switching to {label} is currently not available"),))
        self._command_mode(name)
        if name == "AUTO_TAKEOFF" and self.armed:
            return CommandResult(ACCEPTED, ((INFO, self._takeoff_text()),))
        return CommandResult(ACCEPTED)  # PX4 sends no text for a mode change

    def _command_mode(self, name: str) -> None:
        """The user chose mode ``name``: it is intended and in force (a failsafe ends)."""
        self.failsafe = False
        self.user_intended_mode = name
        self._enter(name)

    def _can_run(self, name: str, now_s: float) -> bool:
        if name in _NEEDS_MANUAL or name == "AUTO_MISSION":
            return False
        if name == "OFFBOARD":
            return self.offboard_signal(now_s)
        return True

    def _enter(self, name: str) -> None:
        self._pos_state = fc.PosState()
        self._pctl_live = False
        self._rtl_descending = False
        pos = self._takeoff_target() if name == "AUTO_TAKEOFF" else self._pos_ned()
        self._hold = _Hold(pos, self._yaw_ned())
        self.nav_state = name

    def _takeoff_target(self) -> tuple[float, float, float]:
        """Where Takeoff climbs to: MIS_TAKEOFF_ALT above home, over the current position (NED)."""
        pos = self._pos_ned()
        home_d = self.home_ned[2] if self.armed else pos[2]
        return (pos[0], pos[1], home_d - self.params["MIS_TAKEOFF_ALT"])

    def _takeoff_text(self) -> str:
        return f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.1f} m"

    def land(self, now_s: float) -> CommandResult:
        """MAV_CMD_NAV_LAND (21): land at the current position (always allowed)."""
        self._command_mode("AUTO_LAND")
        return CommandResult(ACCEPTED, ((INFO, "Landing at current position"),))

    def takeoff(self, now_s: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF (22): Takeoff mode, armed or not (as PX4): once armed it climbs
        MIS_TAKEOFF_ALT above home, then holds."""
        self._command_mode("AUTO_TAKEOFF")
        return CommandResult(ACCEPTED, ((INFO, self._takeoff_text()),) if self.armed else ())

    # --- the loop ----------------------------------------------------------------
    def _yaw_ned(self) -> float:
        return -self.vehicle.euler_rad[2]

    def advance(self, n_steps: int) -> None:
        """Run ``n_steps`` physics steps of the commander, controllers and vehicle."""
        while n_steps > 0:
            if self._compiled_path_holds(n_steps):
                done = self._advance_compiled(n_steps)
            elif self._position_path_holds():
                done = self._advance_position(n_steps)
            else:
                done = 0
            if done == 0:
                self._step()
                done = 1
            n_steps -= done

    def _compiled_path_holds(self, n: int) -> bool:
        """Whether the next ``n`` steps are airborne OFFBOARD rate control with nothing for the commander to do."""
        if not (kernel.AVAILABLE and self.armed and self.nav_state == "OFFBOARD" and not self.failsafe
                and self.sp.use_rates and not self.landed and not self.vehicle.on_ground):
            return False
        v = self.vehicle
        t_last = (v.steps + n - 1) * v.dt_s
        return self.last_setpoint_s is not None and t_last - self.last_setpoint_s < self.params["COM_OF_LOSS_T"]

    def _load_ctl(self) -> np.ndarray:
        """The compiled rate loop's state, from the Python controller state unless the kernel's is newer."""
        ctl = self._ctl
        if not self._ctl_live:
            rs = self._rate_state
            ctl[kernel.CTL_INTEGRAL:kernel.CTL_INTEGRAL + 3] = rs.integral
            ctl[kernel.CTL_RATE_PREV:kernel.CTL_RATE_PREV + 3] = (rs.rate_prev if rs.rate_prev is not None
                                                                   else (0.0, 0.0, 0.0))
            ctl[kernel.CTL_HAS_RATE_PREV] = 1.0 if rs.rate_prev is not None else 0.0
            ctl[kernel.CTL_YAW_LP] = self._yaw_torque_lp
            ctl[kernel.CTL_SAT_POS:kernel.CTL_SAT_POS + 3] = self._sat_pos
            ctl[kernel.CTL_SAT_NEG:kernel.CTL_SAT_NEG + 3] = self._sat_neg
        return ctl

    def _advance_compiled(self, n: int) -> int:
        """Up to ``n`` steps in :mod:`sitl_plant.kernel`; returns how many it ran (it stops before touchdown)."""
        v = self.vehicle
        ctl = self._load_ctl()
        x = np.array(v.x)
        done = kernel.offboard_rate_steps(x, n, v.dt_s, self.sp.rates_array, self.sp.thrust, self._kernel_prm,
                                          self._kernel_gains, ctl, v.wind_samples(n))
        if done:
            self._ctl_live = True
            a = kernel.CTL_ACCEL
            v.commit_steps(done, x.tolist(), (float(ctl[a]), float(ctl[a + 1]), float(ctl[a + 2])))
            self.thrust_in_force = self.sp.thrust
            r = kernel.CTL_RATE_SP
            self.rates_sp_in_force = (float(ctl[r]), float(ctl[r + 1]), float(ctl[r + 2]))
            self.q_sp_in_force = frames.flip_quaternion(v.quaternion)
            self._took_off = True
            self.landed_state = IN_AIR
        return done

    def _position_path_holds(self) -> bool:
        """Whether the next steps are a position-controlled mode in the air that :func:`kernel.position_steps`
        can fly with its setpoint fixed and nothing for the commander to do (it stops at Takeoff's altitude)."""
        if not (kernel.AVAILABLE and self.armed and not (self.nav_state == "OFFBOARD" and not self.failsafe)
                and not self.landed and not self.vehicle.on_ground):
            return False
        if self.user_intended_mode == "OFFBOARD" and self.failsafe and self.offboard_signal(self.vehicle.t_s):
            return False  # the signal is back: the commander ends the failsafe
        if self._estimate is None:
            # On the truth the setpoint of Return's cruise moves with the vehicle at every step.
            return not (self.nav_state == "AUTO_RTL" and not self._rtl_descending)
        # On the estimate, which holds still over the call, the hand-overs are decided once.
        pos = self._estimate[0]
        if self.nav_state == "AUTO_TAKEOFF":
            return not abs(pos[2] - self._hold.pos[2]) < TAKEOFF_DONE_M
        if self.nav_state == "AUTO_RTL" and not self._rtl_descending:
            return not math.hypot(pos[0] - self.home_ned[0], pos[1] - self.home_ned[1]) < RTL_HOME_REACHED_M
        return True

    def _advance_position(self, n: int) -> int:
        """Up to ``n`` steps of a position-controlled mode in :func:`kernel.position_steps`; returns how many ran."""
        v = self.vehicle
        ctl = self._load_ctl()
        pctl = self._pctl
        if not self._pctl_live:
            ps = self._pos_state
            pctl[0:3] = ps.vel_integral
            pctl[3:6] = ps.vel_prev if ps.vel_prev is not None else (0.0, 0.0, 0.0)
            pctl[6] = 1.0 if ps.vel_prev is not None else 0.0
        nav = self._nav
        pos_sp, vel_ff = self._position_setpoint()
        yaw = self._hold.yaw
        nav[0:3] = pos_sp
        nav[3:6] = vel_ff
        nav[6] = -math.sin(yaw)
        nav[7] = math.cos(yaw)
        on_estimate = self._estimate is not None
        nav[8] = 1.0 if on_estimate else 0.0
        if self._estimate is not None:
            nav[9:12] = self._estimate[0]
            nav[12:15] = self._estimate[1]
        nav[15] = 1.0 if self.nav_state == "AUTO_TAKEOFF" and not on_estimate else 0.0
        nav[16] = TAKEOFF_DONE_M
        x = np.array(v.x)
        done = kernel.position_steps(x, n, v.dt_s, nav, self._kernel_prm, self._kernel_gains, self._kernel_pos_gains,
                                     ctl, pctl, v.wind_samples(n))
        if done:
            self._ctl_live = True
            self._pctl_live = True
            a, r = kernel.CTL_ACCEL, kernel.CTL_RATE_SP
            v.commit_steps(done, x.tolist(), (float(ctl[a]), float(ctl[a + 1]), float(ctl[a + 2])))
            self.thrust_in_force = float(pctl[7])
            self.rates_sp_in_force = (float(ctl[r]), float(ctl[r + 1]), float(ctl[r + 2]))
            self.q_sp_in_force = (float(pctl[8]), float(pctl[9]), float(pctl[10]), float(pctl[11]))
            self._took_off = True
            s = self.nav_state
            if s == "AUTO_LAND" or (s == "AUTO_RTL" and self._rtl_descending):
                self.landed_state = LANDING
            elif s == "AUTO_TAKEOFF":
                self.landed_state = TAKEOFF
            else:
                self.landed_state = IN_AIR
        return done

    def _sync_from_compiled(self) -> None:
        """Hand the controller state the kernel kept back to the Python path."""
        if self._pctl_live:
            p = self._pctl
            self._pos_state = fc.PosState((float(p[0]), float(p[1]), float(p[2])),
                                          (float(p[3]), float(p[4]), float(p[5])))
            self._pctl_live = False
        if self._ctl_live:
            ctl = self._ctl
            i, rp, sp, sn = kernel.CTL_INTEGRAL, kernel.CTL_RATE_PREV, kernel.CTL_SAT_POS, kernel.CTL_SAT_NEG
            self._rate_state = fc.RateState((float(ctl[i]), float(ctl[i + 1]), float(ctl[i + 2])),
                                            (float(ctl[rp]), float(ctl[rp + 1]), float(ctl[rp + 2])))
            self._yaw_torque_lp = float(ctl[kernel.CTL_YAW_LP])
            self._sat_pos = (bool(ctl[sp]), bool(ctl[sp + 1]), bool(ctl[sp + 2]))
            self._sat_neg = (bool(ctl[sn]), bool(ctl[sn + 1]), bool(ctl[sn + 2]))
            self._ctl_live = False

    def _step(self) -> None:
        self._sync_from_compiled()
        v = self.vehicle
        now = v.t_s
        dt = v.dt_s
        self._commander(now)
        omega = self._control(dt) if self.armed else (0.0, 0.0, 0.0, 0.0)
        v.step(omega)

    def _commander(self, now: float) -> None:
        p = self.params
        v = self.vehicle
        # Land detector (from the simulated contact with the ground and the thrust).
        if v.on_ground:
            if self._ground_since_s is None:
                self._ground_since_s = now
        else:
            self._ground_since_s = None
            self._took_off = True
        hover = p["MPC_THR_HOVER"]
        low_thrust = self.thrust_in_force <= hover
        was_landed = self.landed
        self.landed = (not self.armed) or (
            self._ground_since_s is not None and now - self._ground_since_s >= 0.3 and low_thrust
        )
        if self.landed and not was_landed:
            self._landed_at_s = now
            if self.armed and self._took_off:
                self._say(INFO, "Landing detected")
        elif was_landed and not self.landed and self.armed:
            self._say(INFO, "Takeoff detected")
        if self.landed:
            self.landed_state = ON_GROUND
        elif self.nav_state == "AUTO_LAND" or (self.nav_state == "AUTO_RTL" and self._rtl_descending):
            self.landed_state = LANDING
        elif self.nav_state == "AUTO_TAKEOFF":
            self.landed_state = TAKEOFF
        else:
            self.landed_state = IN_AIR
        if not self.armed:
            return
        # Auto-disarm.
        prflt = p["COM_DISARM_PRFLT"]
        if (not self._took_off and prflt > 0.0 and self.arm_time_s is not None
                and now - self.arm_time_s >= prflt and self.landed):
            self._disarm()
            self._say(INFO, "Disarmed by auto preflight disarming")
            return
        after_land = p["COM_DISARM_LAND"]
        if (self._took_off and self.landed and after_land > 0.0 and self._landed_at_s is not None
                and now - self._landed_at_s >= after_land):
            self._disarm()
            self._say(INFO, "Disarmed by landing")
            return
        # Offboard loss: PX4's mode fallback, which clears when the signal returns.
        if self.user_intended_mode == "OFFBOARD":
            signal = self.offboard_signal(now)
            if self.nav_state == "OFFBOARD" and not self.failsafe and not signal:
                self._offboard_failsafe(now)
                if not self.armed:
                    return
            elif self.failsafe and signal:
                self._end_failsafe()
        # Auto modes that hand over.
        if self.nav_state == "AUTO_TAKEOFF":
            if abs(self._pos_ned()[2] - self._hold.pos[2]) < TAKEOFF_DONE_M:
                self._command_mode("AUTO_LOITER")  # the navigator switches to Hold (the intended mode too)
        elif self.nav_state == "AUTO_RTL" and not self._rtl_descending:
            pos = self._pos_ned()
            if math.hypot(pos[0] - self.home_ned[0], pos[1] - self.home_ned[1]) < RTL_HOME_REACHED_M:
                # Home reached: Return lands there (PX4 stays in Return while it does).
                self._rtl_descending = True
                self._hold = _Hold((self.home_ned[0], self.home_ned[1], pos[2]), self._hold.yaw)
                self._pos_state = fc.PosState()

    def _offboard_failsafe(self, now: float) -> None:
        """PX4's offboard-loss mode fallback, chosen by COM_OBL_RC_ACT (see the module docstring)."""
        act = int(self.params["COM_OBL_RC_ACT"])
        self._say(CRITICAL, "Failsafe activated")
        if act in (6, 7):  # terminate (no parachute here: motors off) or disarm
            self.failure_reason = "offboard lost: disarm"
            self.failsafe = True
            self._disarm()
            return
        name = OFFBOARD_LOSS_MODES[act]
        self.failure_reason = f"offboard lost: {MODES[name][2]}"
        self._enter(name)
        self.failsafe = True

    def _position_setpoint(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Position setpoint (NaN: velocity only) and velocity feed-forward, NED."""
        s = self.nav_state
        hx, hy, hz = self._hold.pos
        if s == "AUTO_LAND" or (s == "AUTO_RTL" and self._rtl_descending) or s in _DESCEND_IN_PLACE:
            return (hx, hy, math.nan), (0.0, 0.0, self.params["MPC_LAND_SPEED"])
        if s == "AUTO_RTL":
            pos = self._pos_ned()
            dx, dy = self.home_ned[0] - pos[0], self.home_ned[1] - pos[1]
            d = math.hypot(dx, dy)
            speed = min(self.params["MPC_XY_CRUISE"], self.params["MPC_XY_P"] * d)
            vx, vy = (dx / d * speed, dy / d * speed) if d > 1e-6 else (0.0, 0.0)
            return (math.nan, math.nan, min(hz, self.home_ned[2] - 2.0)), (vx, vy, 0.0)
        return (hx, hy, hz), (0.0, 0.0, 0.0)

    def _control(self, dt: float) -> tuple[float, float, float, float]:
        """Rotor speed commands for this step."""
        v = self.vehicle
        q_ned = frames.flip_quaternion(v.quaternion)
        rate = frames.flip_vector(v.rates_rad_s)
        limits = self._limits
        att_p = self._att_p
        if self.nav_state == "OFFBOARD" and not self.failsafe:
            sp = self.sp
            thrust = sp.thrust
            if sp.use_rates:
                rx, ry, rz = (rate[i] if math.isnan(sp.rates[i]) else sp.rates[i] for i in range(3))
                rate_sp = (rx, ry, rz)
                q_sp = q_ned
            else:
                yaw_ff = 0.0 if math.isnan(sp.rates[2]) else sp.rates[2]  # body yaw rate as feed-forward
                rate_sp = fc.attitude_control(q_ned, sp.q, att_p, (0.0, 0.0, yaw_ff), limits)
                q_sp = sp.q
        else:
            pos_sp, vel_ff = self._position_setpoint()
            pos = self._pos_ned()
            vel = self._vel_ned()
            if self._estimate is not None and self.landed and not pos_sp[2] < pos[2] - TAKEOFF_TRIGGER_M:
                # On the estimate, as PX4's takeoff handling: landed, the vehicle stays at idle until
                # a setpoint lies clearly above it (the estimate's drift on the ground is no climb order).
                direction, thrust, self._pos_state = (0.0, 0.0, -1.0), 0.0, fc.PosState()
            else:
                direction, thrust, self._pos_state = fc.position_control(
                    self._pg, self._pos_state, pos, vel, pos_sp, vel_ff, dt, v.params.gravity_m_s2)
            q_sp = fc.quaternion_from_thrust_and_yaw(direction, self._hold.yaw)
            rate_sp = fc.attitude_control(q_ned, q_sp, att_p, (0.0, 0.0, 0.0), limits)
        torque, self._rate_state = fc.rate_control(
            self._rg, self._rate_state, rate, rate_sp, dt, self._sat_pos, self._sat_neg, self.landed)
        yaw_t = torque[2]
        a = self._yaw_alpha
        if a > 0.0:
            self._yaw_torque_lp += a * (yaw_t - self._yaw_torque_lp)
            yaw_t = self._yaw_torque_lp
        alloc = allocation.allocate(thrust, torque[0], torque[1], yaw_t)
        self._sat_pos, self._sat_neg = alloc.saturation_positive, alloc.saturation_negative
        self.thrust_in_force = thrust
        self.rates_sp_in_force = rate_sp
        self.q_sp_in_force = q_sp
        return allocation.rotor_speed_commands(alloc.motors, v.params)

    def _rate_gains(self) -> fc.RateGains:
        p = self.params

        def per_axis(gain: str) -> tuple[float, float, float]:
            return p[f"MC_ROLLRATE_{gain}"], p[f"MC_PITCHRATE_{gain}"], p[f"MC_YAWRATE_{gain}"]

        return fc.RateGains(
            p=per_axis("P"),
            i=per_axis("I"),
            d=per_axis("D"),
            ff=per_axis("FF"),
            k=per_axis("K"),
            int_lim=(p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]),
        )

    def _pos_gains(self) -> fc.PosGains:
        p = self.params
        return fc.PosGains(
            xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"],
            xy_vel_p=p["MPC_XY_VEL_P_ACC"], xy_vel_i=p["MPC_XY_VEL_I_ACC"], xy_vel_d=p["MPC_XY_VEL_D_ACC"],
            z_vel_p=p["MPC_Z_VEL_P_ACC"], z_vel_i=p["MPC_Z_VEL_I_ACC"], z_vel_d=p["MPC_Z_VEL_D_ACC"],
            xy_vel_max=p["MPC_XY_VEL_MAX"], z_vel_max_up=p["MPC_Z_VEL_MAX_UP"], z_vel_max_dn=p["MPC_Z_VEL_MAX_DN"],
            hover_thrust=p["MPC_THR_HOVER"], thrust_min=p["MPC_THR_MIN"], thrust_max=p["MPC_THR_MAX"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
        )
