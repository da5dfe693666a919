"""One control tick, from MAVLink state messages to a setpoint (pure: no I/O, no clock).

:class:`StateAligner` makes every ATTITUDE a tick. Real autopilots send their
state asynchronously: PX4 sends ATTITUDE at about 211 Hz and LOCAL_POSITION_NED
at its estimator's 125 Hz with gaps of 24-40 ms, so the newest position is 0-36 ms
older than the attitude (or, arriving late, a few ms newer); ArduCopter sends
both at 250 Hz with equal stamps, but the position of a stamp arrives just after
its ATTITUDE. The aligner therefore *predicts* the newest LOCAL_POSITION_NED to
the ATTITUDE's time_boot_ms with its own velocity (constant velocity:
``x + vx * (t_att - t_pos)``, the velocity kept), and calls the tick stale only
when that position is more than ``stale_s`` (default :data:`DEFAULT_STALE_S`,
0.1 s of stamp time, longer than any gap either autopilot shows) away from the
attitude. ODOMETRY and ATTITUDE_QUATERNION carry nothing the two do not: on PX4
they are the same estimator samples at the same stamps, sent less often, so they
are not read. Messages whose time_boot_ms does not increase are dropped.
Everything dropped or replaced is counted in :class:`Counters`.

A frozen estimate (an estimator stuck on its last sample, or a bridge repeating it)
keeps its stamps advancing, so it is never stale by age: the aligner also measures, per
tick, how long the values of the newest LOCAL_POSITION_NED (x, y, z, vx, vy, vz) and
of the ATTITUDE (angles and rates) have stayed bit for bit the same while their stamps
advanced (:attr:`Tick.position_unchanged_ms`, :attr:`Tick.attitude_unchanged_ms`). No
estimator of a vehicle in the air repeats a sample exactly (noise, wind, the vehicle's
own motion); one on the ground may (an ideal estimate of a vehicle at rest), so whether
a tick is frozen is decided by the flight's phase (``companion.phases``: in the air in
the mission, longer than the stale time).

:class:`FlightComputer` runs the controller (``companion.control.flight.step``)
on the paired state in the paper's frame, maps U1..U4 to a body-rate and thrust
setpoint through the inverse of the autopilot's own path (PX4's rate PID,
``companion.actuation.to_setpoint``; ArduCopter's shaping, angle P, rate PID and
angle boost, ``companion.actuation_ardupilot.to_setpoint``) and applies the safety rules of
``companion.safety``. Its controller believes the mission file's VehicleModel
with the thrust envelope cut to what thrust 0..1 can deliver according to the
autopilot's hover thrust, so that the controller's own saturation (and
anti-windup) sees the real limit. Every integral and derivative in it uses the dt
given, which the loop takes from the stamps of the steps it ran. With
``[identification]`` on (the default) it feeds ``companion.identification`` every
tick it flew the controller's command and adopts what converged: the thrust per
unit command (thrust scaling, envelope and hover command) and, opt-in, the control
effectiveness per axis (the controller's inertias, so ``b0``);
``FlightComputer.identified()`` reports it.

:func:`step_sample` builds the telemetry step sample (schema in
``mavwire.schema``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from companion import actuation_ardupilot, identification, safety
from companion.actuation import ActuationState, RateLoopModel, Setpoint, ThrustModel, thrust_envelope_n, to_setpoint
from companion.actuation_ardupilot import ArduPilotAttitudeModel, ArduPilotState
from companion.control import flight
from companion.control.common import ChannelCommand
from companion.frames import PaperMeasurement, to_paper_frame, torques_to_frd
from companion.mission_file import Mission

Vec3 = tuple[float, float, float]


DEFAULT_STALE_S = 0.1
"""A position more than this far [s of time_boot_ms] from the ATTITUDE makes the tick stale."""


@dataclass
class Counters:
    """Messages and commands dropped or replaced since the start."""

    out_of_order_attitude: int = 0
    out_of_order_position: int = 0
    stale: int = 0
    """ATTITUDE ticks without a LOCAL_POSITION_NED within ``stale_s`` of their stamp."""
    predicted: int = 0
    """ATTITUDE ticks whose position was predicted over a non-zero time."""
    nonfinite_state: int = 0
    nonfinite_command: int = 0
    tilt_limited: int = 0
    frozen: int = 0
    """Mission ticks held (hover thrust, levelled) because the state stopped changing."""


class Tick(NamedTuple):
    time_boot_ms: int
    measurement: PaperMeasurement | None
    """The state in the paper's frame, the position predicted to ``time_boot_ms``; None
    when no position within ``stale_s`` pairs with the ATTITUDE."""
    euler_frd_rad: Vec3
    rates_frd_rad_s: Vec3
    position_age_ms: int | None = None
    """time_boot_ms of the ATTITUDE minus that of the position used (the prediction
    horizon; negative when the position is newer); None without a position."""
    position_unchanged_ms: int = 0
    """How long [ms of time_boot_ms] the values of the position used have stayed exactly the
    same while its stamps advanced (0: the newest sample differs from the one before)."""
    attitude_unchanged_ms: int = 0
    """The same for the ATTITUDE's values (angles and rates)."""


class StateAligner:
    """Pairs each ATTITUDE with the newest LOCAL_POSITION_NED, predicted to its time (see
    module doc). ``stale_s`` [s] > 0: the largest prediction horizon accepted.

    Takes pymavlink messages (or anything with their field names).
    """

    def __init__(self, counters: Counters, stale_s: float = DEFAULT_STALE_S) -> None:
        if not (math.isfinite(stale_s) and stale_s > 0.0):
            raise ValueError(f"stale_s must be a finite number > 0 [s], got {stale_s!r}")
        self.stale_s = stale_s
        self.counters = counters
        self._stale_ms = stale_s * 1000.0
        self._position: Any = None
        self._position_since_ms = 0
        """Stamp of the first position sample with the newest one's values."""
        self._last_attitude_ms: int | None = None
        self._attitude_values: tuple[float, ...] | None = None
        self._attitude_since_ms = 0

    def position(self, msg: Any) -> bool:
        """Store a LOCAL_POSITION_NED; False (and counted) if its time_boot_ms does not increase."""
        last = self._position
        if last is not None and msg.time_boot_ms <= last.time_boot_ms:
            self.counters.out_of_order_position += 1
            return False
        if last is None or _position_values(msg) != _position_values(last):
            self._position_since_ms = msg.time_boot_ms
        self._position = msg
        return True

    def attitude(self, msg: Any) -> Tick | None:
        """The tick of an ATTITUDE; None (and counted) if its time_boot_ms does not increase."""
        t = msg.time_boot_ms
        if self._last_attitude_ms is not None and t <= self._last_attitude_ms:
            self.counters.out_of_order_attitude += 1
            return None
        self._last_attitude_ms = t
        euler = (msg.roll, msg.pitch, msg.yaw)
        rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        values = euler + rates
        if values != self._attitude_values:
            self._attitude_values = values
            self._attitude_since_ms = t
        pos = self._position
        if pos is None or abs(t - pos.time_boot_ms) > self._stale_ms:
            self.counters.stale += 1
            return Tick(t, None, euler, rates, None if pos is None else t - pos.time_boot_ms)
        age_ms = t - pos.time_boot_ms
        still_pos = pos.time_boot_ms - self._position_since_ms
        still_att = t - self._attitude_since_ms
        h = age_ms * 1e-3
        if age_ms:
            self.counters.predicted += 1
        vel = (pos.vx, pos.vy, pos.vz)
        ned = (pos.x + pos.vx * h, pos.y + pos.vy * h, pos.z + pos.vz * h)
        return Tick(t, to_paper_frame(ned, vel, euler, rates), euler, rates, age_ms, still_pos, still_att)


def _position_values(msg: Any) -> tuple[float, ...]:
    """The values of a LOCAL_POSITION_NED (its stamp aside)."""
    return (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)


class StepResult(NamedTuple):
    setpoint: Setpoint
    command: flight.FlightCommand | None
    """The controller's output; None when the state was not usable."""
    reference: flight.FlightReference
    replaced: str
    """'' when the controller's setpoint was sent, else why the safe command replaced it
    (``stale``, ``nonfinite_state``, ``nonfinite_command``, ``frozen``)."""
    tilt_limited: bool


def finite_measurement(m: PaperMeasurement | None) -> bool:
    """Whether ``m`` is present and every field finite (one sum: NaN and inf propagate)."""
    return m is not None and math.isfinite(sum(m))


THRUST_SLEW_TC_S = 2.0
"""Time constant [s] with which the flown thrust scale follows an adopted one."""
LIFTOFF_HEIGHT_M = 0.1
"""Identification starts once the vehicle is this far above where the mission began [m]."""
ADOPT_PERIOD_S = 0.5
"""After adopting identified values, wait this long before the next adoption [s of mission time]."""
Actuation = RateLoopModel | ArduPilotAttitudeModel
"""The model of the autopilot's path from SET_ATTITUDE_TARGET to torque (``Autopilot.actuation``)."""


def _controller_kernel(compiled: bool | None) -> ModuleType | None:
    """``companion.control.kernel`` when the controller runs compiled: ``compiled`` True, or None
    and numba importable (imported here, so that importing this module does not load numba)."""
    if compiled is False:
        return None
    from companion.control import kernel

    if kernel.njit is None:
        if compiled:
            raise ValueError("the compiled controller needs numba (and COMPANION_PURE_PYTHON unset)")
        return None
    return kernel


def warm_up() -> None:
    """Load the compiled controller now (numba's import and its cached code: about 0.3-0.5 s),
    not at the first step; nothing without numba."""
    kernel = _controller_kernel(None)
    if kernel is not None:
        kernel.warm_up()


class FlightComputer:
    """The controller, the actuation mapping and the safety rules for one mission.

    ``hover_thrust_norm`` is the autopilot's hover thrust (MPC_THR_HOVER or
    MOT_THST_HOVER, 0..1); ``actuation`` the model of its path from a rate and
    thrust setpoint to torque: PX4's rate controller (``companion.actuation``)
    or ArduCopter's attitude controller (``companion.actuation_ardupilot``), which also
    chooses the default gains (``Mission.gains``: the attitude defaults differ per path);
    ``ident`` the mission's identification settings (None: no identification); ``compiled``
    runs the controller on its compiled kernel (``companion.control.kernel``, the same results
    bit for bit; None: when numba is importable, False: ``flight.step``, the reference).
    """

    def __init__(self, mission: Mission, controller: str | None, hover_thrust_norm: float,
                 actuation: Actuation, counters: Counters,
                 ident: identification.IdentificationConfig | None = None, compiled: bool | None = None) -> None:
        # The attitude defaults depend on the path from setpoint to torque (their lag differs).
        self.gains = mission.gains(controller, "ardupilot" if isinstance(actuation, ArduPilotAttitudeModel) else "px4")
        self._base_model = mission.model
        self.actuation = actuation
        self.rate_max_rad_s = actuation.rate_max_rad_s
        self.counters = counters
        self._refs = tuple(mission.references[c] for c in flight.CHANNELS)
        self._kernel = _controller_kernel(compiled)
        if self._kernel is not None:
            k = self._kernel
            self._law = k.LAW[self.gains.controller]
            self._gains_rows = k.gains_rows((self.gains.z, self.gains.roll, self.gains.pitch, self.gains.yaw))
            self._kstate, self._knew = np.zeros(k.STATE_SIZE), np.zeros(k.STATE_SIZE)
            self._kcmd, self._kplants, self._ktp = np.zeros((4, k.CMD_SIZE)), np.zeros((4, 6)), np.zeros(2)
            self._ksp = np.zeros(8)
        self._kloop = (self._kernel.rate_loop_rows(actuation)
                       if self._kernel is not None and isinstance(actuation, RateLoopModel) else None)
        """PX4's rate loop as the kernel's array, when to_setpoint runs compiled (ArduPilot's path does not)."""
        g = mission.model.gravity_m_s2
        self.ident = ident or identification.IdentificationConfig(enabled=False)
        self._id = identification.initial_state(hover_thrust_norm, g)
        self.thrust_accel_m_s2 = g / hover_thrust_norm
        """Thrust per unit command flown with [m/s^2] (the autopilot's hover value until identified)."""
        self.thrust_target_m_s2 = self.thrust_accel_m_s2
        """The adopted value ``thrust_accel_m_s2`` moves to with time constant THRUST_SLEW_TC_S."""
        self._thrust_built = self.thrust_accel_m_s2
        self.effectiveness: Vec3 = (1.0, 1.0, 1.0)
        """Control effectiveness flown with, per FRD axis (1: the model's inertia)."""
        self.adoptions: list[tuple[float, str, float, float]] = []
        """(mission time [s], quantity, from, to) of every identified value adopted."""
        self._next_adopt_s = 0.0
        self.defer_identification = False
        """Keep each tick's identification update until :meth:`settle` (or the next step), so that a
        caller can send the setpoint first: it only affects the steps after it."""
        self._pending: tuple[Tick, float, float, bool, tuple[float, ...] | None] | None = None
        self._z0: float | None = None
        self._lifted = False
        self._apply_identified()
        self.start()

    def _apply_identified(self) -> None:
        """Build the controller's model, the thrust scaling and the hover command from the
        values flown with (the mission's model, ``thrust_accel_m_s2``, ``effectiveness``)."""
        m = self._base_model
        k = self.effectiveness
        self.thrust = ThrustModel(max_thrust_n=m.mass_kg * self.thrust_accel_m_s2)
        lo, hi = thrust_envelope_n(self.thrust)
        # roll/pitch/yaw effectiveness is FRD; inertia is per axis, the same in FLU.
        self.model = dataclasses.replace(m, thrust_min_n=max(m.thrust_min_n, lo), thrust_max_n=min(m.thrust_max_n, hi),
                                         ixx_kg_m2=m.ixx_kg_m2 / k[0], iyy_kg_m2=m.iyy_kg_m2 / k[1],
                                         izz_kg_m2=m.izz_kg_m2 / k[2])
        self.inertia = (self.model.ixx_kg_m2, self.model.iyy_kg_m2, self.model.izz_kg_m2)
        if self._kernel is not None:
            self._kmodel = self._kernel.model_row(self.model)
            t = self.thrust
            self._kthrust = np.array([t.max_thrust_n, t.thrust_min_norm, t.thrust_max_norm])
            self._kinertia = np.array(self.inertia)
        self.hover = safety.hover(min(0.95, m.gravity_m_s2 / self.thrust_accel_m_s2))

    def _identify(self, tick: Tick, t_s: float, dt_s: float, landed: bool, u_frd: tuple[float, ...] | None) -> None:
        """Feed identification one tick (``u_frd`` None: the controller's command was not sent), at
        once or, with :attr:`defer_identification`, at :meth:`settle`."""
        if self.defer_identification:
            self._pending = (tick, t_s, dt_s, landed, u_frd)
        else:
            self._identify_now(tick, t_s, dt_s, landed, u_frd)

    def settle(self) -> None:
        """Run the identification update a step or hold deferred (nothing if none is pending)."""
        pending = self._pending
        if pending is not None:
            self._pending = None
            self._identify_now(*pending)

    def _identify_now(self, tick: Tick, t_s: float, dt_s: float, landed: bool,
                      u_frd: tuple[float, ...] | None) -> None:
        """Feed identification one tick and adopt converged estimates (at most every 0.5 s of
        mission time)."""
        cfg = self.ident
        if not cfg.enabled:
            return
        meas = tick.measurement
        if u_frd is None or meas is None:
            self._id = self._id._replace(last=None, window_y=0.0, window_phi=0.0, window_n=0, hp=None,
                                         eff_window=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0))
            return
        if self._z0 is None:
            self._z0 = meas.z_m
        # Learn only from a vehicle that has visibly left the ground: one held down (or a test
        # bench) with the landed flag clear would teach that any thrust hovers.
        self._lifted = self._lifted or meas.z_m - self._z0 > LIFTOFF_HEIGHT_M
        m = self._base_model
        t_norm = max(0.0, min(1.0, u_frd[0] / self.thrust.max_thrust_n))
        accel = (u_frd[1] / m.ixx_kg_m2, u_frd[2] / m.iyy_kg_m2, u_frd[3] / m.izz_kg_m2)
        cos_tilt = math.cos(meas.roll_rad) * math.cos(meas.pitch_rad)
        self._id = identification.update(cfg, self._id, meas.vz_m_s, tick.rates_frd_rad_s, cos_tilt, t_norm, accel,
                                         dt_s, self._lifted and not landed, m.gravity_m_s2)
        changed = False
        if self.thrust_accel_m_s2 != self.thrust_target_m_s2 and dt_s > 0.0:
            # Slewed, not stepped: the controller's integrator, which has been making up for the
            # wrong scale, unwinds as the scale moves, instead of the thrust jumping under it.
            gap = self.thrust_target_m_s2 - self.thrust_accel_m_s2
            self.thrust_accel_m_s2 += gap * min(1.0, dt_s / THRUST_SLEW_TC_S)
            if abs(gap) < 1e-3 * self.thrust_target_m_s2:
                self.thrust_accel_m_s2 = self.thrust_target_m_s2
            changed = abs(self.thrust_accel_m_s2 / self._thrust_built - 1.0) > 2e-3 \
                or self.thrust_accel_m_s2 == self.thrust_target_m_s2
        if t_s >= self._next_adopt_s:
            changed = self._adopt(t_s) or changed
        if changed:
            self._thrust_built = self.thrust_accel_m_s2
            self._apply_identified()

    def _adopt(self, t_s: float) -> bool:
        """Take over converged estimates beyond the deadband (thrust: as the target the flown scale
        slews to); whether the effectiveness changed, which needs the model rebuilt now."""
        cfg = self.ident
        est = identification.estimates(cfg, self._id)
        changed = False
        theta = identification.adopt(cfg, self.thrust_target_m_s2, est.thrust_accel_m_s2)
        if theta != self.thrust_target_m_s2:
            self.adoptions.append((t_s, "thrust_accel_m_s2", self.thrust_target_m_s2, theta))
            self.thrust_target_m_s2 = theta
            self._next_adopt_s = t_s + ADOPT_PERIOD_S
        ks = list(self.effectiveness)
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            k = identification.adopt(cfg, ks[i], est.effectiveness[i])
            if k != ks[i]:
                self.adoptions.append((t_s, f"effectiveness_{axis}", ks[i], k))
                ks[i], changed = k, True
        if changed:
            self.effectiveness = (ks[0], ks[1], ks[2])
            self._next_adopt_s = t_s + ADOPT_PERIOD_S
        return changed

    def identified(self) -> dict[str, Any]:
        """What online identification found and what was adopted (empty when it is off)."""
        self.settle()
        if not self.ident.enabled:
            return {}
        est = identification.estimates(self.ident, self._id)
        g = self._base_model.gravity_m_s2
        return {
            "thrust_accel_m_s2": est.thrust_accel_m_s2,
            "hover_thrust_norm": g / est.thrust_accel_m_s2 if est.thrust_accel_m_s2 else None,
            "effectiveness_frd": list(est.effectiveness),
            "adopted": {"thrust_accel_m_s2": self.thrust_target_m_s2, "effectiveness_frd": list(self.effectiveness)},
            "adoptions": [list(a) for a in self.adoptions],
        }

    def start(self) -> None:
        """Reset the controller and the reconstructed rate-loop integrator (mission start)."""
        self.settle()
        if self._kernel is not None:
            self._kstate[:] = 0.0
        else:
            self._state = flight.initial_state(self.gains)
        self._act: ActuationState | ArduPilotState = (ArduPilotState() if isinstance(self.actuation, ArduPilotAttitudeModel)
                                                      else ActuationState())

    def reference(self, t_s: float) -> flight.FlightReference:
        r = self._refs
        return flight.FlightReference(r[0].at(t_s), r[1].at(t_s), r[2].at(t_s), r[3].at(t_s))

    def step(self, tick: Tick, t_s: float, dt_s: float, period_s: float, landed: bool) -> StepResult:
        """One step at mission time ``t_s`` [s], ``dt_s`` [s] after the previous one (0 on
        the first); ``period_s`` is the nominal control period; ``landed`` freezes the
        reconstructed rate-loop integrator as the autopilot freezes its own, and the
        controller's own state (integrals, sliding-surface memory): on the ground the
        vehicle cannot answer its commands, so what they integrate is windup."""
        self.settle()
        ref = self.reference(t_s)
        meas = tick.measurement
        h = dt_s if dt_s > 0.0 else period_s
        if meas is None:
            self._follow(self.hover, tick, h, landed)
            self._identify(tick, t_s, dt_s, landed, None)
            return StepResult(self.hover, None, ref, "stale", False)
        if not finite_measurement(meas):
            self.counters.nonfinite_state += 1
            self._identify(tick, t_s, dt_s, landed, None)
            return StepResult(self.hover, None, ref, "nonfinite_state", False)
        values = (meas.z_m, meas.vz_m_s, meas.roll_rad, meas.pitch_rad, meas.yaw_rad, meas.p_rad_s, meas.q_rad_s,
                  meas.r_rad_s)  # flight.VehicleState's fields, in order
        if self._kernel is not None:
            cmd = self._compiled_step(values, ref, dt_s)
            new_state = None
        else:
            cmd, new_state = flight.step(self.gains, self.model, self._state, flight.VehicleState(*values), ref, dt_s)
        u = cmd.u
        u_frd = (u[0],) + torques_to_frd(u[1], u[2], u[3])
        act = self.actuation
        new_act: ActuationState | ArduPilotState
        if isinstance(act, ArduPilotAttitudeModel):
            assert isinstance(self._act, ArduPilotState)
            sp, new_act = actuation_ardupilot.to_setpoint(u_frd, tick.rates_frd_rad_s, tick.euler_frd_rad,
                                                          self.inertia, self.thrust, act, self._act, h, landed)
        else:
            assert isinstance(self._act, ActuationState)
            if self._kloop is not None:
                sp, new_act = self._compiled_setpoint(u_frd, tick.rates_frd_rad_s, self._act, h, landed)
            else:
                sp, new_act = to_setpoint(u_frd, tick.rates_frd_rad_s, self.inertia, self.thrust, act, self._act, h,
                                          landed)
        if not safety.is_finite_setpoint(sp) or not safety.within_limits(sp, self.rate_max_rad_s):
            self.counters.nonfinite_command += 1
            self._follow(self.hover, tick, h, landed)
            self._identify(tick, t_s, dt_s, landed, None)
            return StepResult(self.hover, cmd, ref, "nonfinite_command", False)
        if not landed:
            if new_state is None:
                self._kstate, self._knew = self._knew, self._kstate
            else:
                self._state = new_state
        tilted = safety.tilt_rad(meas.roll_rad, meas.pitch_rad) > self.model.tilt_max_rad
        if tilted:
            self.counters.tilt_limited += 1
            sp = safety.level(sp, tick.euler_frd_rad[0], tick.euler_frd_rad[1], self.rate_max_rad_s)
            self._follow(sp, tick, h, landed)
            self._identify(tick, t_s, dt_s, landed, None)
        else:
            self._act = new_act
            self._identify(tick, t_s, dt_s, landed, u_frd)
        return StepResult(sp, cmd, ref, "", tilted)

    def _compiled_step(self, meas: tuple[float, ...], ref: flight.FlightReference, dt_s: float) -> flight.FlightCommand:
        """flight.step on the kernel (``meas``: flight.VehicleState's fields as a plain tuple): the new
        state into ``_knew`` (``_kstate`` left as it was)."""
        kernel = self._kernel
        assert kernel is not None
        kernel.flight_step(self._law, self._gains_rows, self._kmodel, self._kstate, self._knew, meas,
                           tuple(map(tuple, ref)), dt_s, self._kcmd, self._kplants, self._ktp)
        rows = self._kcmd.tolist()
        channels = (ChannelCommand._make(rows[0]), ChannelCommand._make(rows[1]), ChannelCommand._make(rows[2]),
                    ChannelCommand._make(rows[3]))
        return flight.FlightCommand((rows[0][0], rows[1][0], rows[2][0], rows[3][0]), channels)

    def _compiled_setpoint(self, u: tuple[float, ...], w: Vec3, st: ActuationState, dt_s: float,
                           landed: bool) -> tuple[Setpoint, ActuationState]:
        """to_setpoint on the kernel (PX4's rate loop, ``_kloop``)."""
        kernel = self._kernel
        assert kernel is not None
        i = st.integral
        kernel.px4_setpoint(u[0], u[1], u[2], u[3], w[0], w[1], w[2], i[0], i[1], i[2], st.yaw_torque_lp,
                            self._kinertia, self._kthrust, self._kloop, dt_s, landed, self._ksp)
        o = self._ksp.tolist()
        return Setpoint(o[0], (o[1], o[2], o[3])), ActuationState((o[4], o[5], o[6]), o[7])

    def hold(self, tick: Tick, t_s: float, dt_s: float, period_s: float, landed: bool,
             attitude_live: bool) -> StepResult:
        """The command for a frozen state (the tick's values stopped changing while its stamps
        advanced): hover thrust, roll and pitch levelled by the ATTITUDE if ``attitude_live``
        (else zero rates: a frozen attitude cannot level), yaw rate 0. The controller does not
        run, so nothing integrates the frozen error; the tick is counted (``Counters.frozen``)."""
        self.settle()
        self.counters.frozen += 1
        sp = self.hover
        if attitude_live:
            sp = safety.level(sp, tick.euler_frd_rad[0], tick.euler_frd_rad[1], self.rate_max_rad_s)
        self._follow(sp, tick, dt_s if dt_s > 0.0 else period_s, landed)
        self._identify(tick, t_s, dt_s, landed, None)
        return StepResult(sp, None, self.reference(t_s), "frozen", False)

    def _follow(self, sent: Setpoint, tick: Tick, dt_s: float, landed: bool) -> None:
        """Advance the reconstructed ArduPilot state by a setpoint sent instead of the controller's
        (ArduPilot integrates every sent rate into its target attitude; PX4's reconstructed
        integrator is left as it was)."""
        act = self.actuation
        if isinstance(act, ArduPilotAttitudeModel) and isinstance(self._act, ArduPilotState):
            _, self._act = actuation_ardupilot.step(act, self._act, sent.rates_frd_rad_s, sent.thrust_norm,
                                                    tick.euler_frd_rad, tick.rates_frd_rad_s, dt_s, landed)


def step_sample(seq: int, t_boot_ms: int, t_mission_s: float, phase: str, meas: PaperMeasurement,
                result: StepResult, type_mask: int, dt_s: float, latency_us: float) -> dict[str, Any]:
    """The telemetry step sample (mavwire.schema's schema) of a step that ran the
    controller; ``type_mask`` is the SET_ATTITUDE_TARGET type_mask sent."""
    cmd = result.command
    assert cmd is not None
    ref = result.reference
    sp = result.setpoint
    chans = {}
    for name, c in zip(flight.CHANNELS, cmd.channels):
        chans[name] = {"e": c.e, "s": c.s, "s_dot": c.s_dot, "xi": c.xi, "omega": c.omega, "u": c.u, "u_unsat": c.u_unsat}
    return {
        "seq": seq,
        "t_boot_ms": t_boot_ms,
        "t_mission_s": t_mission_s,
        "phase": phase,
        "state": {"x_m": meas.x_m, "y_m": meas.y_m, "z_m": meas.z_m, "vz_m_s": meas.vz_m_s,
                  "roll_rad": meas.roll_rad, "pitch_rad": meas.pitch_rad, "yaw_rad": meas.yaw_rad,
                  "p_rad_s": meas.p_rad_s, "q_rad_s": meas.q_rad_s, "r_rad_s": meas.r_rad_s},
        "ref": {"z": list(ref.z), "roll": list(ref.roll), "pitch": list(ref.pitch), "yaw": list(ref.yaw)},
        "channels": chans,
        "u": list(cmd.u),
        "setpoint": {"time_boot_ms": t_boot_ms, "type_mask": type_mask, "thrust": sp.thrust_norm,
                     "rates_frd_rad_s": list(sp.rates_frd_rad_s)},
        "timing": {"dt_s": dt_s, "latency_us": latency_us},
    }
