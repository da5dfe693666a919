"""The flight's phases as a state machine (pure: no I/O, no clock).

:class:`PhaseMachine` decides, for every event, what the companion sends and what
it reports; the control loop (``companion.loop.ControlLoop``) feeds it the
events and does the sending, the logging and the telemetry. Events in:

* a tick (:meth:`PhaseMachine.tick`): the ATTITUDE paired with its position
  (``companion.tick.Tick``) and the wall time [s] it was handled at;
* what the autopilot reports: its landed state (EXTENDED_SYS_STATE,
  :meth:`~PhaseMachine.on_landed_state`), armed or not (HEARTBEAT,
  :meth:`~PhaseMachine.on_armed`), the answer to the companion's arm command
  (:meth:`~PhaseMachine.on_arm_ack`), the land mode shown
  (:meth:`~PhaseMachine.on_land_mode`);
* the flight procedure's steps: an arm command about to go
  (:meth:`~PhaseMachine.expect_arm`), the landing begun
  (:meth:`~PhaseMachine.begin_landing`), commanding ended
  (:meth:`~PhaseMachine.stop`), a stop requested by a signal
  (:meth:`~PhaseMachine.stop_requested`);
* the watchdog (:meth:`PhaseMachine.watchdog`), given the wall time [s].

Out, for each: an :class:`Output`: the setpoint to send now (if any), with the
time_boot_ms to stamp it with; the events that follow it, in order (the
setpoint goes first, so that nothing adds to the reaction time); and the error
that ends the flight, to be raised once the setpoint and the events are out.

=============  ===============================================================
``waiting``    nothing (until the first finite state with a flight computer)
``preflight``  idle (thrust 0, rates 0): streamed while the autopilot gets
               ready, before the mode change (as MAVSDK does) and while arming
``liftoff``    from the tick after the arm ACK: :data:`LIFTOFF_THRUST_FACTOR`
               x hover thrust, rates 0, until the vehicle leaves the ground
               (landed state no longer ON_GROUND or UNDEFINED, or the
               estimate :data:`LIFTOFF_CLIMB_M` above its height at the first
               lift-off tick: the only sign from an autopilot without
               EXTENDED_SYS_STATE); the controller does not run, so nothing
               winds up (ArduCopter keeps its motors off for ARMING_DELAY, 2 s);
               still on the ground after ``liftoff_timeout_s`` of stamp time:
               :class:`LiftoffTimeout`
``mission``    the flight computer's setpoint; mission time t = 0 at the
               lift-off tick (controller and integrators start there), t and
               every dt from time_boot_ms; after ``total_s`` the landing phase
               (:attr:`PhaseMachine.mission_done`)
``landing``    hover (hover thrust, rates 0) until the land mode shows, then
               idle; idle throughout if the mission never started
``stopped``    nothing
=============  ===============================================================

Safety, by the given times: a tick without a finite state is not fresh; no fresh
state for :attr:`PhaseMachine.watchdog_s` of wall time (the larger of
:data:`STALE_PERIODS` control periods and ``stale_s``) makes the watchdog send
the safe command (hover in the mission, the lift-off thrust in lift-off, idle
otherwise) once every period; after ``stale_timeout_s`` in preflight, lift-off
or the mission, :class:`StateLost`. A frozen state in the mission (in the air,
the position's or the attitude's values unchanged for longer than ``stale_s`` of
stamp time while the stamps advance, ``companion.tick.Tick.position_unchanged_ms``
and ``attitude_unchanged_ms``, and the thrust or the body rates sent meanwhile
moved by more than :data:`FROZEN_EVIDENCE`) is held, as PX4 holds when its estimate goes
invalid: hover thrust, levelled by the attitude while that is live
(``FlightComputer.hold``). The controller does not run, so it integrates no
frozen error, and its first step after the hold has dt 0, so it integrates
nothing across it. Held ticks count as replaced (``frozen``); frozen for longer
than ``stale_timeout_s`` of stamp time, :class:`StateLost`. A finite state
outside the mission's envelope in lift-off or the mission:
:class:`EnvelopeExceeded`.

Mission ticks are counted (:attr:`PhaseMachine.mission_ticks`), and those on
which the safe command replaced the controller's (``stale``,
``nonfinite_state``, ``nonfinite_command``, ``frozen``) and those missing from a
gap in the ATTITUDE stamps longer than ``stale_s`` (``gap``) by reason
(:attr:`PhaseMachine.replaced`); :attr:`PhaseMachine.replaced_share` is what a
flight's clean verdict is judged on.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

from companion import envelope, safety
from companion.actuation import Setpoint
from companion.envelope import Envelope
from companion.errors import CompanionError, SessionError
from companion.tick import Counters, FlightComputer, StepResult, Tick, finite_measurement

STALE_PERIODS = 3.0
"""Control periods without a fresh state (at least the stale time) before the watchdog sends
the safe command."""
LIFTOFF_THRUST_FACTOR = 1.05
"""Thrust between the arm ACK and lift-off: this times the autopilot's hover thrust (a land
detector that compares thrust with hover, as sitl-plant's does, then sees a take-off)."""
LIFTOFF_CLIMB_M = 0.3
"""A climb of the estimate this large [m] since the arm ACK also counts as lift-off (the only
sign without EXTENDED_SYS_STATE)."""
LANDED_UNDEFINED, LANDED_ON_GROUND = 0, 1
"""MAV_LANDED_STATE values: the autopilot does not know, or the vehicle is on the ground."""
FROZEN_EVIDENCE = 1e-3
"""A thrust (0..1) or body-rate [rad/s] command that moved more than this while the position
or the attitude kept exactly the same values is what shows the state frozen: a vehicle
answers such a command within the stale time, however ideal its simulation."""
CHANNEL_NAMES = ("z", "roll", "pitch", "yaw")
"""The controller's channels, in the order of ``FlightCommand.channels``."""


class Phase(enum.Enum):
    """Where the flight is (the module doc says what each sends); the value is the
    name telemetry uses."""

    WAITING = "waiting"
    PREFLIGHT = "preflight"
    LIFTOFF = "liftoff"
    MISSION = "mission"
    LANDING = "landing"
    STOPPED = "stopped"


class Interrupted(CompanionError):
    """A stop was requested (first request: land)."""


class StopNow(CompanionError):
    """A second stop was requested: stop commanding at once."""


class StateLost(SessionError):
    """No fresh state for longer than the stale timeout."""


class LiftoffTimeout(SessionError):
    """Armed, but the vehicle did not leave the ground in time."""


class EnvelopeExceeded(SessionError):
    """The vehicle left the mission's flight envelope (companion.envelope)."""


# -- events out ------------------------------------------------------------------------


class Armed(NamedTuple):
    """The arm ACK came: lift-off thrust from this tick on."""

    time_boot_ms: int
    thrust_norm: float


class LiftedOff(NamedTuple):
    """The vehicle left the ground: the mission starts at this tick."""

    time_boot_ms: int
    by: str
    """``landed_state`` or ``climb``."""
    liftoff_s: float
    """From the arm ACK to lift-off [s of time_boot_ms]."""


class MissionStarted(NamedTuple):
    """After the first mission setpoint left (the telemetry's ``mission_start``)."""

    time_boot_ms: int
    liftoff_s: float
    by: str


class MissionStep(NamedTuple):
    """A mission tick on which the controller's setpoint was sent."""

    tick: Tick
    t_s: float
    """Mission time [s]."""
    dt_s: float
    """Since the previous controller step [s]; 0 on the first."""
    result: StepResult


class Replaced(NamedTuple):
    """The safe command replaced the controller's for a reason other than a stale tick."""

    time_boot_ms: int
    reason: str
    """``nonfinite_state``, ``nonfinite_command`` or ``frozen``."""
    so_far: int
    """Ticks replaced for this reason so far (``Counters``)."""


class TiltLimited(NamedTuple):
    """The tilt went beyond the model's limit: the vehicle is levelled."""

    time_boot_ms: int
    tilt_max_rad: float


class Saturated(NamedTuple):
    """A channel's command became saturated."""

    time_boot_ms: int
    channel: str
    """One of :data:`CHANNEL_NAMES`."""


class EnvelopeLeft(NamedTuple):
    time_boot_ms: int
    why: str


class MissionEnded(NamedTuple):
    """The mission's time is over: landing."""

    time_boot_ms: int
    t_s: float
    steps: int
    ticks: int
    replaced: dict[str, int]
    replaced_share: float
    missing_ticks: int
    tilt_limited: int


class StateStale(NamedTuple):
    """No fresh state for ``quiet_s`` [s of wall time]: the safe command goes out."""

    time_boot_ms: int
    quiet_s: float


class StateFresh(NamedTuple):
    """A fresh state again after :class:`StateStale`."""

    time_boot_ms: int


Event = (Armed | LiftedOff | MissionStarted | MissionStep | Replaced | TiltLimited | Saturated | EnvelopeLeft
         | MissionEnded | StateStale | StateFresh)


class Output(NamedTuple):
    """What to do after an event, in this order: send, report, raise."""

    setpoint: Setpoint | None = None
    """SET_ATTITUDE_TARGET to send now; None: nothing."""
    time_boot_ms: int = 0
    """The stamp to send it with (the tick's own, the lockstep echo)."""
    events: tuple[Event, ...] = ()
    abort: CompanionError | None = None
    """Raise this (the flight ends) once the setpoint and the events are out."""


NOTHING = Output()


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


class PhaseMachine:
    """The phases of one flight (see the module doc).

    ``rate_hz`` is the control rate [Hz]; ``total_s`` the mission's warm-up plus measured
    window [s of mission time]; ``stale_s`` [s of time_boot_ms] the longest gap in the
    ATTITUDE stamps that is not counted as missing ticks, and the longest a state may stay
    unchanged in the air before it counts as frozen; ``stale_timeout_s`` [s of wall
    time] the longest time without a fresh state before the flight is aborted (and [s of
    time_boot_ms] the longest a frozen state is held);
    ``liftoff_timeout_s`` [s of time_boot_ms] the longest wait for lift-off after the arm
    ACK; ``limits`` the mission's envelope. Every time must be finite and > 0
    (ValueError naming it otherwise). :attr:`computer` must be set before the first
    state is taken.
    """

    def __init__(self, rate_hz: float, total_s: float, stale_s: float, stale_timeout_s: float,
                 liftoff_timeout_s: float, limits: Envelope, counters: Counters | None = None) -> None:
        self.rate_hz = _positive("rate_hz", rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.total_s = _positive("total_s", total_s)
        self.stale_s = _positive("stale_s", stale_s)
        self.stale_timeout_s = _positive("stale_timeout_s", stale_timeout_s)
        self.liftoff_timeout_s = _positive("liftoff_timeout_s", liftoff_timeout_s)
        self.watchdog_s = max(STALE_PERIODS * self.period_s, self.stale_s)
        """Wall time without a fresh state before the watchdog sends the safe command [s]."""
        self.limits = limits
        self.counters = counters if counters is not None else Counters()
        self.computer: FlightComputer | None = None
        self.phase = Phase.WAITING
        self.has_state = False
        """Whether a finite state came (the flight may get ready)."""
        self.mission_done = False
        self.arm_accepted = False
        """Whether the autopilot ACCEPTED the companion's arm command."""
        self.flown = False
        """Whether the mission started (the companion took the vehicle off the ground)."""
        self.steps = 0
        """Mission ticks on which the controller's setpoint was sent."""
        self.mission_ticks = 0
        """Mission ticks: controller steps plus the ticks replaced or missing."""
        self.replaced: dict[str, int] = {}
        self.missing_ticks = 0
        """Control periods missing from gaps in the ATTITUDE stamps in the mission."""
        self.liftoff_s = math.nan
        """From the arm ACK to lift-off [s of time_boot_ms]."""
        self.liftoff_by = ""
        self._land_mode = False
        self._arming = False
        self._armed = False
        self._landed_state: int | None = None
        self._last_ms = 0
        self._last_fresh_s = -math.inf
        self._next_safe_s = 0.0
        self._stale_reported = False
        self._arm_ms = 0
        self._z_at_arm: float | None = None
        self._t0_ms = 0
        self._prev_att_ms: int | None = None
        self._prev_step_ms: int | None = None
        self._prev_tick_ms: int | None = None
        self._announce_start = False
        self._tilt_active = False
        self._saturated = [False, False, False, False]
        self._thrust_span: tuple[float, float] | None = None
        """(min, max) thrust sent since the position last changed."""
        self._rate_span: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        """(min, max) body rates sent since the attitude last changed."""
        self._frozen_position = False
        self._frozen_attitude = False
        self._position_moved = False
        """Whether the position's values changed in the mission (a vehicle still sitting on the
        ground, which an ideal simulation reports exactly constant, has not)."""
        self._attitude_moved = False

    @property
    def replaced_share(self) -> float:
        """Replaced mission ticks / mission ticks (0 without ticks)."""
        return sum(self.replaced.values()) / self.mission_ticks if self.mission_ticks else 0.0

    @property
    def last_ms(self) -> int:
        """time_boot_ms of the newest tick (0 before the first)."""
        return self._last_ms

    # -- what the autopilot reports, what the procedure does --------------------------

    def on_landed_state(self, landed_state: int) -> None:
        """EXTENDED_SYS_STATE's landed_state (MAV_LANDED_STATE)."""
        self._landed_state = landed_state

    def on_armed(self, armed: bool) -> None:
        """HEARTBEAT shows the vehicle armed (True) or disarmed."""
        self._armed = armed

    def expect_arm(self) -> None:
        """The companion sends an arm command: the next accepted one starts the lift-off."""
        self._arming = True

    def on_arm_ack(self, accepted: bool) -> None:
        """The autopilot's answer to an arm command (refusals keep waiting: it may be retried)."""
        if self._arming and accepted:
            self._arming = False
            self.arm_accepted = True

    def begin_landing(self) -> None:
        """The procedure sends the land command."""
        self.phase = Phase.LANDING

    def on_land_mode(self) -> None:
        """The autopilot shows its land mode: no more hover in the landing phase."""
        self._land_mode = True

    def stop(self) -> None:
        """Commanding ends: nothing is sent from now on."""
        self.phase = Phase.STOPPED

    def stop_requested(self, again: bool, reason: str) -> Output:
        """A stop was requested (a signal; ``again``: not the first): a first one lands
        (:class:`Interrupted`, unless landing already), a second one stops at once."""
        if again:
            return Output(abort=StopNow(f"stopped by a second {reason}"))
        if self.phase is not Phase.LANDING:
            return Output(abort=Interrupted(f"interrupted by {reason}"))
        return NOTHING

    # -- the tick ---------------------------------------------------------------------

    def tick(self, tick: Tick, now_s: float) -> Output:
        """One ATTITUDE tick (out-of-order ones already dropped), handled at wall time ``now_s`` [s]."""
        if self.phase is Phase.STOPPED:
            return NOTHING
        t_ms = tick.time_boot_ms
        self._last_ms = t_ms
        fresh = finite_measurement(tick.measurement)
        phase = self.phase
        events: list[Event] = []
        if phase is Phase.WAITING:
            if self.computer is None or not fresh:
                return NOTHING
            self.phase = phase = Phase.PREFLIGHT
            self.has_state = True
        if phase is Phase.PREFLIGHT and self.arm_accepted:
            self.phase = phase = Phase.LIFTOFF
            self._arm_ms = t_ms
            events.append(Armed(t_ms, self._liftoff_command().thrust_norm))
        if phase is Phase.LIFTOFF:
            if not self._lifted_off(tick, fresh):
                abort: CompanionError | None = self._envelope(tick, fresh, events)
                if abort is None:
                    if fresh:
                        self._last_fresh_s = now_s
                    if (t_ms - self._arm_ms) * 1e-3 > self.liftoff_timeout_s:
                        abort = LiftoffTimeout(f"armed but still on the ground after {self.liftoff_timeout_s:g} s "
                                               f"(landed_state {self._landed_state}, climb below "
                                               f"{LIFTOFF_CLIMB_M:g} m)")
                return Output(self._liftoff_command(), t_ms, tuple(events), abort)
            self._start_mission(t_ms, events)
            phase = Phase.MISSION
        if phase is Phase.MISSION:
            t_s = (t_ms - self._t0_ms) * 1e-3
            prev_att = self._prev_att_ms
            self._prev_att_ms = t_ms
            if prev_att is not None and t_ms - prev_att > 1.5e3 * self.period_s:
                self.missing_ticks += max(0, round((t_ms - prev_att) * 1e-3 * self.rate_hz) - 1)
            if t_s < self.total_s - 0.5 * self.period_s:
                return self._mission_step(tick, t_s, now_s, fresh, events)
            self.phase = Phase.LANDING
            self.mission_done = True
            sp = self._safe_command()
            events.append(MissionEnded(t_ms, t_s, self.steps, self.mission_ticks, dict(self.replaced),
                                       self.replaced_share, self.missing_ticks, self.counters.tilt_limited))
        else:
            sp = self._safe_command()
        if fresh:
            self._last_fresh_s = now_s
        return Output(sp, t_ms, tuple(events))

    def _mission_step(self, tick: Tick, t_s: float, now_s: float, fresh: bool, events: list[Event]) -> Output:
        computer = self.computer
        assert computer is not None
        t_ms = tick.time_boot_ms
        prev = self._prev_step_ms
        dt_s = (t_ms - prev) * 1e-3 if prev is not None else 0.0
        landed = self._landed()
        frozen_att, frozen_pos = self._frozen(tick, fresh and not landed)
        frozen = frozen_att or frozen_pos
        if frozen:
            res = computer.hold(tick, t_s, dt_s, self.period_s, landed, attitude_live=not frozen_att)
            # The controller resumes as at its start (dt 0): it integrates nothing across the hold.
            self._prev_step_ms = None
        else:
            res = computer.step(tick, t_s, dt_s, self.period_s, landed)
        self.mission_ticks += 1
        prev_tick = self._prev_tick_ms
        self._prev_tick_ms = t_ms
        if prev_tick is not None and t_ms - prev_tick > self.stale_s * 1000.0:
            missing = max(0, round((t_ms - prev_tick) * 1e-3 * self.rate_hz) - 1)
            self.mission_ticks += missing
            self.replaced["gap"] = self.replaced.get("gap", 0) + missing
        if self._announce_start:
            self._announce_start = False
            events.append(MissionStarted(t_ms, self.liftoff_s, self.liftoff_by))
        if fresh:
            self._last_fresh_s = now_s
        if res.replaced:
            self.replaced[res.replaced] = self.replaced.get(res.replaced, 0) + 1
            if res.replaced != "stale":
                c = self.counters
                count = {"nonfinite_state": c.nonfinite_state, "frozen": c.frozen}.get(res.replaced,
                                                                                      c.nonfinite_command)
                events.append(Replaced(t_ms, res.replaced, count))
        else:
            self._prev_step_ms = t_ms
            self.steps += 1
            events.append(MissionStep(tick, t_s, dt_s, res))
            if res.tilt_limited != self._tilt_active:
                self._tilt_active = res.tilt_limited
                if res.tilt_limited:
                    events.append(TiltLimited(t_ms, computer.model.tilt_max_rad))
            assert res.command is not None
            for i, ch in enumerate(res.command.channels):
                sat = ch.u != ch.u_unsat
                if sat != self._saturated[i]:
                    self._saturated[i] = sat
                    if sat:
                        events.append(Saturated(t_ms, CHANNEL_NAMES[i]))
        self._commanded(res.setpoint)
        abort: CompanionError | None = self._envelope(tick, fresh, events)
        if frozen and abort is None:
            for what, ms in (("attitude", tick.attitude_unchanged_ms), ("position", tick.position_unchanged_ms)):
                if ms > self.stale_timeout_s * 1000.0:
                    abort = StateLost(f"{what} estimate frozen for {ms * 1e-3:.1f} s (the same values while "
                                      f"time_boot_ms advanced)")
                    break
        return Output(res.setpoint, t_ms, tuple(events), abort)

    def _frozen(self, tick: Tick, airborne: bool) -> tuple[bool, bool]:
        """Whether the attitude and the position are frozen at this tick: unchanged for longer
        than the stale time while the commands that move them changed (the position: thrust by
        more than :data:`FROZEN_EVIDENCE`; the attitude: a body rate by more than it), in the air.
        Once frozen, each stays so until its values change (the held command is constant, so it
        is no evidence either way). A state that has not changed once in the mission is not
        frozen: the vehicle has not left the ground yet, whatever the land detector says."""
        if tick.position_unchanged_ms == 0:
            self._thrust_span, self._frozen_position, self._position_moved = None, False, True
        if tick.attitude_unchanged_ms == 0:
            self._rate_span, self._frozen_attitude, self._attitude_moved = None, False, True
        still_ms = self.stale_s * 1000.0
        if airborne and self._position_moved and tick.position_unchanged_ms > still_ms \
                and self._thrust_span is not None:
            lo, hi = self._thrust_span
            self._frozen_position = self._frozen_position or hi - lo > FROZEN_EVIDENCE
        if airborne and self._attitude_moved and tick.attitude_unchanged_ms > still_ms \
                and self._rate_span is not None:
            rlo, rhi = self._rate_span
            self._frozen_attitude = self._frozen_attitude or max(b - a for a, b in zip(rlo, rhi)) > FROZEN_EVIDENCE
        return self._frozen_attitude and airborne, self._frozen_position and airborne

    def _commanded(self, sp: Setpoint) -> None:
        """Widen the spans of what was sent since the state last changed by the setpoint ``sp``."""
        t = sp.thrust_norm
        self._thrust_span = (t, t) if self._thrust_span is None else \
            (min(self._thrust_span[0], t), max(self._thrust_span[1], t))
        r = sp.rates_frd_rad_s
        self._rate_span = (tuple(r), tuple(r)) if self._rate_span is None else \
            (tuple(map(min, self._rate_span[0], r)), tuple(map(max, self._rate_span[1], r)))

    def _envelope(self, tick: Tick, fresh: bool, events: list[Event]) -> EnvelopeExceeded | None:
        """EnvelopeExceeded (and its event) when a finite state is outside the envelope."""
        if not fresh:
            return None
        assert tick.measurement is not None
        why = envelope.violation(self.limits, tick.measurement)
        if not why:
            return None
        events.append(EnvelopeLeft(tick.time_boot_ms, why))
        return EnvelopeExceeded(f"left the flight envelope: {why}")

    def _lifted_off(self, tick: Tick, fresh: bool) -> bool:
        """Whether the vehicle left the ground: the landed state no longer ON_GROUND (nor
        UNDEFINED), or the estimate climbed LIFTOFF_CLIMB_M since the first lift-off tick."""
        ls = self._landed_state
        if ls is not None and ls not in (LANDED_ON_GROUND, LANDED_UNDEFINED):
            self.liftoff_by = "landed_state"
            return True
        if not fresh:
            return False
        m = tick.measurement
        assert m is not None
        if self._z_at_arm is None:
            self._z_at_arm = m.z_m
        if m.z_m - self._z_at_arm >= LIFTOFF_CLIMB_M:
            self.liftoff_by = "climb"
            return True
        return False

    def _start_mission(self, t_ms: int, events: list[Event]) -> None:
        assert self.computer is not None
        self.computer.start()
        self.flown = True
        self._t0_ms = t_ms
        self.liftoff_s = (t_ms - self._arm_ms) * 1e-3
        self._prev_step_ms = None
        self._prev_tick_ms = None
        self.phase = Phase.MISSION
        self._announce_start = True
        events.append(LiftedOff(t_ms, self.liftoff_by, self.liftoff_s))

    def _liftoff_command(self) -> Setpoint:
        assert self.computer is not None
        return safety.hover(min(1.0, LIFTOFF_THRUST_FACTOR * self.computer.hover.thrust_norm))

    def _safe_command(self) -> Setpoint:
        """Hover while the vehicle may be in the air under the companion's control, else idle."""
        flying = self.phase is Phase.MISSION or (self.phase is Phase.LANDING and self.flown and not self._land_mode)
        return self.computer.hover if flying and self.computer is not None else safety.IDLE

    def _landed(self) -> bool:
        """Whether the autopilot holds its rate integrator (landed state, else disarmed)."""
        if self._landed_state is None:
            return not self._armed
        return self._landed_state == LANDED_ON_GROUND

    # -- the watchdog -----------------------------------------------------------------

    def watchdog(self, now_s: float) -> tuple[Output, float]:
        """At wall time ``now_s`` [s]: what to do, and when [s, wall] to be asked again."""
        if self.phase not in (Phase.PREFLIGHT, Phase.LIFTOFF, Phase.MISSION, Phase.LANDING):
            return NOTHING, math.inf
        quiet = now_s - self._last_fresh_s
        limit = self.watchdog_s
        if quiet <= limit:
            if self._stale_reported:
                self._stale_reported = False
                return Output(events=(StateFresh(self._last_ms),)), self._last_fresh_s + limit
            return NOTHING, self._last_fresh_s + limit
        events: tuple[Event, ...] = ()
        if not self._stale_reported:
            self._stale_reported = True
            events = (StateStale(self._last_ms, quiet),)
        if self.phase is not Phase.LANDING and quiet > self.stale_timeout_s:
            return Output(events=events, abort=StateLost(f"no fresh ATTITUDE/LOCAL_POSITION_NED for {quiet:.1f} s")), \
                now_s + self.period_s
        sp = None
        if now_s >= self._next_safe_s:
            self._next_safe_s = now_s + self.period_s
            sp = self._liftoff_command() if self.phase is Phase.LIFTOFF else self._safe_command()
        return Output(sp, self._last_ms, events), now_s + self.period_s
