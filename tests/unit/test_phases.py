"""The flight's phases (companion.phases.PhaseMachine): every transition, fed events by hand, no I/O, no clock."""

from __future__ import annotations

import math
import os
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion import safety  # noqa: E402
from companion.autopilots import PX4  # noqa: E402
from companion.envelope import Envelope  # noqa: E402
from companion.frames import PaperMeasurement  # noqa: E402
from companion.loop import DEFAULT_MAX_REPLACED_SHARE, FlightReport, LatencyStats  # noqa: E402
from companion.mission_file import from_mapping  # noqa: E402
from companion.phases import (  # noqa: E402
    LANDED_ON_GROUND,
    LANDED_UNDEFINED,
    LIFTOFF_CLIMB_M,
    LIFTOFF_THRUST_FACTOR,
    Armed,
    EnvelopeExceeded,
    EnvelopeLeft,
    Interrupted,
    LiftedOff,
    LiftoffTimeout,
    MissionEnded,
    MissionStarted,
    MissionStep,
    Phase,
    PhaseMachine,
    Replaced,
    Saturated,
    StateFresh,
    StateLost,
    StateStale,
    StopNow,
    TiltLimited,
)
from companion.tick import Counters, FlightComputer, Tick  # noqa: E402

IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
RATE_HZ = 250.0
PERIOD_MS = 4
HOVER = 0.32
MISSION = from_mapping({"name": "t", "timing": {"duration_s": 1.0},
                        "reference": {"z": [{"kind": "step", "value": 1.0}]}})


class RecordingComputer(FlightComputer):
    """A real flight computer that remembers the ``landed`` flag of every step."""

    landed_flags: list[bool]

    def step(self, tick, t_s, dt_s, period_s, landed):  # noqa: ANN001, ANN201 - the parent's signature
        self.landed_flags.append(landed)
        return super().step(tick, t_s, dt_s, period_s, landed)


def machine(with_computer: bool = True, **kw: Any) -> PhaseMachine:
    args = dict(rate_hz=RATE_HZ, total_s=MISSION.timing.total_s, stale_s=0.1, stale_timeout_s=1.0,
                liftoff_timeout_s=10.0)
    limits = kw.pop("limits", MISSION.envelope)
    args.update(kw)
    m = PhaseMachine(limits=limits, counters=Counters(), **args)  # type: ignore[arg-type]
    if with_computer:
        params = dict(PX4.optional_params, MPC_THR_HOVER=HOVER)
        m.computer = RecordingComputer(MISSION, None, HOVER, PX4.rate_loop(params, MISSION.torque_scale_n_m),
                                       m.counters)
        m.computer.landed_flags = []
    return m


def state(z: float = 0.0, roll: float = 0.0, vz: float = 0.0) -> PaperMeasurement:
    return PaperMeasurement(0.0, 0.0, z, 0.0, 0.0, vz, roll, 0.0, 0.0, 0.0, 0.0, 0.0)


def tick(t_ms: int, z: float | None = 0.0, roll: float = 0.0, meas: PaperMeasurement | None = None) -> Tick:
    if meas is None and z is not None:
        meas = state(z, roll)
    return Tick(t_ms, meas, (roll, 0.0, 0.0), (0.0, 0.0, 0.0), 0)


def kinds(out) -> list[type]:  # noqa: ANN001
    return [type(e) for e in out.events]


def to_liftoff(m: PhaseMachine, t_ms: int = 1000) -> int:
    """Preflight, then armed: returns the stamp of the first lift-off tick."""
    m.tick(tick(t_ms), 0.0)
    m.expect_arm()
    m.on_arm_ack(True)
    out = m.tick(tick(t_ms + PERIOD_MS), 0.0)
    assert m.phase is Phase.LIFTOFF and kinds(out) == [Armed]
    return t_ms + PERIOD_MS


def to_mission(m: PhaseMachine, t_ms: int = 1000) -> int:
    """Preflight, armed, lifted off (landed state IN_AIR): returns the stamp of the first mission tick."""
    t = to_liftoff(m, t_ms) + PERIOD_MS
    m.on_landed_state(IN_AIR)
    out = m.tick(tick(t), 0.0)
    assert m.phase is Phase.MISSION, out
    return t


# -- input ------------------------------------------------------------------------------


def test_the_landed_state_codes_are_mavlinks():
    assert LANDED_ON_GROUND == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert LANDED_UNDEFINED == mavlink.MAV_LANDED_STATE_UNDEFINED


@pytest.mark.parametrize("name, value", [("rate_hz", 0.0), ("total_s", -1.0), ("stale_s", math.nan),
                                         ("stale_timeout_s", math.inf), ("liftoff_timeout_s", 0.0)])
def test_a_time_or_rate_that_is_not_finite_and_positive_is_refused_by_name(name, value):
    with pytest.raises(ValueError, match=name):
        machine(**{name: value})


def test_the_phases_carry_the_names_telemetry_uses():
    assert [p.value for p in Phase] == ["waiting", "preflight", "liftoff", "mission", "landing", "stopped"]


# -- waiting and preflight --------------------------------------------------------------


def test_waiting_sends_nothing_until_a_finite_state_with_a_flight_computer():
    m = machine(with_computer=False)
    assert m.tick(tick(1000), 0.0).setpoint is None and m.phase is Phase.WAITING
    m = machine()
    assert m.tick(tick(1000, z=None), 0.0).setpoint is None
    assert m.tick(tick(1004, meas=state(z=math.nan)), 0.0).setpoint is None
    assert m.phase is Phase.WAITING and not m.has_state
    out = m.tick(tick(1008), 0.0)
    assert m.phase is Phase.PREFLIGHT and m.has_state
    assert out.setpoint == safety.IDLE and out.time_boot_ms == 1008 and out.events == () and out.abort is None


def test_preflight_streams_idle_and_waits_for_an_accepted_arm_command_the_companion_sent():
    m = machine()
    m.tick(tick(1000), 0.0)
    m.on_arm_ack(True)  # an ACK to someone else's command: not ours
    assert m.tick(tick(1004), 0.0).setpoint == safety.IDLE and m.phase is Phase.PREFLIGHT
    m.expect_arm()
    m.on_arm_ack(False)  # refused (ArduPilot while it settles): retried, still waiting
    assert m.tick(tick(1008), 0.0).setpoint == safety.IDLE and not m.arm_accepted
    m.on_arm_ack(True)
    assert m.arm_accepted and m.phase is Phase.PREFLIGHT  # the next tick starts the lift-off
    out = m.tick(tick(1012), 0.0)
    assert m.phase is Phase.LIFTOFF
    assert out.setpoint == safety.hover(LIFTOFF_THRUST_FACTOR * HOVER)
    assert out.events == (Armed(1012, pytest.approx(LIFTOFF_THRUST_FACTOR * HOVER)),)


# -- lift-off ---------------------------------------------------------------------------


def test_lift_off_by_the_landed_state_starts_the_mission_at_that_tick():
    m = machine()
    t_arm = to_liftoff(m)
    m.on_landed_state(LANDED_ON_GROUND)
    assert m.tick(tick(t_arm + 4), 0.0).setpoint.thrust_norm == pytest.approx(LIFTOFF_THRUST_FACTOR * HOVER)
    m.on_landed_state(LANDED_UNDEFINED)  # not a sign of leaving the ground
    m.tick(tick(t_arm + 8), 0.0)
    assert m.phase is Phase.LIFTOFF and not m.flown
    m.on_landed_state(IN_AIR)
    out = m.tick(tick(t_arm + 12), 0.0)
    assert m.phase is Phase.MISSION and m.flown
    assert m.liftoff_s == pytest.approx(0.012) and m.liftoff_by == "landed_state"
    assert kinds(out) == [LiftedOff, MissionStarted, MissionStep]
    assert out.events[1] == MissionStarted(t_arm + 12, pytest.approx(0.012), "landed_state")
    step = out.events[2]
    assert step.t_s == 0.0 and step.dt_s == 0.0 and out.setpoint == step.result.setpoint
    assert m.steps == m.mission_ticks == 1


def test_lift_off_without_a_landed_state_is_a_climb_of_the_estimate_from_the_first_lift_off_tick():
    m = machine()
    t = to_liftoff(m)  # at z = 0
    for k, z in enumerate([0.1, LIFTOFF_CLIMB_M * 0.99, math.nan, 0.2], start=1):
        m.tick(tick(t + 4 * k, z=z), 0.0)
    assert m.phase is Phase.LIFTOFF
    out = m.tick(tick(t + 20, z=LIFTOFF_CLIMB_M), 0.0)
    assert m.phase is Phase.MISSION and m.liftoff_by == "climb" and LiftedOff in kinds(out)


def test_no_lift_off_within_the_timeout_lands_after_sending_the_lift_off_command():
    m = machine(liftoff_timeout_s=0.1)
    t = to_liftoff(m)
    assert m.tick(tick(t + 100), 0.0).abort is None  # 0.1 s: not beyond
    out = m.tick(tick(t + 104), 0.0)
    assert isinstance(out.abort, LiftoffTimeout) and "after 0.1 s" in str(out.abort)
    assert out.setpoint == safety.hover(LIFTOFF_THRUST_FACTOR * HOVER)


def test_leaving_the_envelope_in_lift_off_aborts_after_the_setpoint_and_its_event():
    m = machine()
    t = to_liftoff(m)
    out = m.tick(tick(t + 4, roll=MISSION.envelope.max_tilt_rad + 0.1), 0.0)
    assert isinstance(out.abort, EnvelopeExceeded) and out.setpoint == safety.hover(LIFTOFF_THRUST_FACTOR * HOVER)
    assert kinds(out) == [EnvelopeLeft] and "max_tilt_rad" in out.events[0].why


# -- the mission ------------------------------------------------------------------------


def test_the_mission_runs_the_controller_with_time_and_dt_from_the_stamps_and_ends_in_landing():
    m = machine()
    t0 = to_mission(m)
    out = m.tick(tick(t0 + 8, z=0.1), 0.0)  # one ATTITUDE lost: dt is 8 ms
    step = out.events[-1]
    assert isinstance(step, MissionStep) and step.t_s == pytest.approx(0.008) and step.dt_s == pytest.approx(0.008)
    t = t0 + 8
    while not m.mission_done:
        t += PERIOD_MS
        out = m.tick(tick(t, z=0.2), 0.0)
    # The last tick at or beyond total_s - half a period ends it: hover, not the controller.
    assert (t - t0) * 1e-3 == pytest.approx(MISSION.timing.total_s - 0.5 * m.period_s, abs=m.period_s)
    assert m.phase is Phase.LANDING and out.setpoint == m.computer.hover
    assert kinds(out) == [MissionEnded]
    end = out.events[0]
    # Steps at 0, 8, 12, ..., 996 ms: the lost ATTITUDE is a missing tick, not a replaced one.
    assert end.steps == m.steps == 249 and end.ticks == m.mission_ticks == 249 and end.replaced == {}
    assert end.replaced_share == 0.0 and m.missing_ticks == 1
    assert m.computer.landed_flags and not any(m.computer.landed_flags)  # IN_AIR: the integrator runs


def test_landing_hovers_until_the_land_mode_shows_then_idles_and_stopped_sends_nothing():
    m = machine()
    t = to_mission(m)
    m.begin_landing()
    assert m.tick(tick(t + 4), 0.0).setpoint == m.computer.hover
    m.on_land_mode()
    assert m.tick(tick(t + 8), 0.0).setpoint == safety.IDLE
    m.stop()
    assert m.tick(tick(t + 12), 0.0) == (None, 0, (), None) and m.phase is Phase.STOPPED
    assert m.watchdog(100.0)[1] == math.inf


def test_landing_before_the_mission_started_idles_throughout():
    m = machine()
    to_liftoff(m)
    m.begin_landing()
    assert m.tick(tick(2000), 0.0).setpoint == safety.IDLE


def test_the_landed_flag_of_the_rate_loop_model_is_the_landed_state_else_disarmed():
    m = machine()
    t = to_liftoff(m)
    m.on_armed(True)
    m.tick(tick(t + 4, z=LIFTOFF_CLIMB_M), 0.0)  # no landed state: a climb lifts off
    m.on_armed(False)
    m.tick(tick(t + 8), 0.0)
    m.on_landed_state(LANDED_ON_GROUND)
    m.tick(tick(t + 12), 0.0)
    m.on_landed_state(IN_AIR)
    m.tick(tick(t + 16), 0.0)
    assert m.computer.landed_flags == [False, True, True, False]


def test_stale_and_non_finite_ticks_are_replaced_by_hover_and_counted_by_reason():
    m = machine()
    t = to_mission(m)
    out = m.tick(tick(t + 4, z=None), 0.0)
    assert out.setpoint == m.computer.hover and out.events == ()
    out = m.tick(tick(t + 8, meas=state(z=math.nan)), 0.0)
    assert out.setpoint == m.computer.hover and out.events == (Replaced(t + 8, "nonfinite_state", 1),)
    assert m.replaced == {"stale": 1, "nonfinite_state": 1} and m.steps == 1 and m.mission_ticks == 3
    out = m.tick(tick(t + 12), 0.0)
    assert kinds(out) == [MissionStep] and out.events[0].dt_s == pytest.approx(0.012)  # since the last step


def test_a_gap_in_the_stamps_longer_than_the_stale_time_counts_its_missing_ticks_as_replaced():
    m = machine()
    t = to_mission(m)
    m.tick(tick(t + 100), 0.0)  # 96 ms: within the stale time, 24 periods
    assert m.replaced == {} and m.missing_ticks == 24
    m.tick(tick(t + 304), 0.0)  # 204 ms: 50 ticks missing
    assert m.replaced == {"gap": 50} and m.mission_ticks == 3 + 50 and m.missing_ticks == 24 + 50


@pytest.mark.parametrize("replaced, clean", [(2, True), (3, False)])
def test_replaced_ticks_beyond_the_allowed_share_make_the_flight_not_clean(replaced, clean):
    m = machine()
    t = to_mission(m)
    for k in range(1, 250):
        m.tick(tick(t + 4 * k, z=None if k <= replaced else 0.0), 0.0)
    assert m.mission_ticks == 250 and m.replaced == {"stale": replaced}
    assert (m.replaced_share <= DEFAULT_MAX_REPLACED_SHARE) is clean
    report = FlightReport("t", "itsmc3", "px4", m.steps, m.counters, 0, LatencyStats(), ticks=m.mission_ticks,
                          replaced=dict(m.replaced))
    assert report.clean is clean and report.replaced_share == pytest.approx(replaced / 250)


def test_leaving_the_envelope_in_the_mission_aborts_after_the_step():
    m = machine(limits=Envelope(max_altitude_m=2.0))
    t = to_mission(m)
    out = m.tick(tick(t + 4, z=2.5), 0.0)
    assert isinstance(out.abort, EnvelopeExceeded) and kinds(out) == [MissionStep, EnvelopeLeft]
    assert out.setpoint == out.events[0].result.setpoint


def test_tilt_limit_and_saturation_are_reported_when_they_begin():
    m = machine()
    t = to_mission(m)
    tilted = [m.tick(tick(t + 4 * k, roll=1.02), 0.0) for k in (1, 2)]
    assert TiltLimited(t + 4, m.computer.model.tilt_max_rad) in tilted[0].events
    assert TiltLimited not in kinds(tilted[1])  # once, while it lasts
    assert m.counters.tilt_limited == 2
    # At 1.02 rad the thrust that holds altitude is beyond the envelope: z saturates, once.
    assert [e for out in tilted for e in out.events if isinstance(e, Saturated)] == [Saturated(t + 4, "z")]
    level = m.tick(tick(t + 12), 0.0)
    assert kinds(level) == [MissionStep]
    again = m.tick(tick(t + 16, roll=1.02), 0.0)
    assert TiltLimited(t + 16, m.computer.model.tilt_max_rad) in again.events


@pytest.mark.parametrize("phase", ["preflight", "liftoff", "mission"])
def test_no_fresh_state_for_the_stale_timeout_aborts_every_phase_but_landing(phase):
    m = machine(stale_timeout_s=0.5)
    m.tick(tick(1000), 0.0)
    if phase != "preflight":
        to_liftoff(m, 1004) if phase == "liftoff" else to_mission(m, 1004)
    assert m.phase is Phase(phase)
    first, _ = m.watchdog(0.5)  # stale since 0.1 s, not yet for longer than the timeout
    assert first.abort is None and kinds(first) == [StateStale] and first.setpoint is not None
    out, _ = m.watchdog(0.51)
    assert isinstance(out.abort, StateLost) and out.events == ()
    m.begin_landing()
    assert m.watchdog(5.0)[0].abort is None


def test_the_replaced_event_carries_the_count_so_far():
    m = machine()
    t = to_mission(m)
    counts = [e.so_far for k in range(1, 4) for e in m.tick(tick(t + 4 * k, meas=state(z=math.inf)), 0.0).events]
    assert counts == [1, 2, 3] and m.counters.nonfinite_state == 3


# -- watchdog and stop requests ---------------------------------------------------------


def test_the_watchdog_sends_the_safe_command_each_period_and_aborts_after_the_stale_timeout():
    m = machine(stale_timeout_s=0.5)
    t = to_mission(m)
    m.tick(tick(t + 4), 10.0)  # fresh at wall time 10 s
    assert m.watchdog_s == 0.1  # the stale time: longer than 3 periods
    out, wake = m.watchdog(10.05)
    assert out == (None, 0, (), None) and wake == pytest.approx(10.0 + m.watchdog_s)
    out, wake = m.watchdog(10.12)
    assert out.events == (StateStale(t + 4, pytest.approx(0.12)),) and out.setpoint == m.computer.hover
    assert out.time_boot_ms == t + 4 and wake == pytest.approx(10.124)
    out, _ = m.watchdog(10.121)  # within the same period: nothing more
    assert out.setpoint is None and out.events == ()
    out, _ = m.watchdog(10.13)
    assert out.setpoint == m.computer.hover and out.events == ()  # reported once
    out, _ = m.watchdog(10.6)
    assert isinstance(out.abort, StateLost) and "0.6 s" in str(out.abort)
    m.tick(tick(t + 8), 10.7)
    out, _ = m.watchdog(10.701)
    assert out.events == (StateFresh(t + 8),) and out.setpoint is None


def test_the_watchdog_in_lift_off_keeps_the_lift_off_thrust_and_never_aborts_a_landing():
    m = machine(stale_timeout_s=0.5)
    to_liftoff(m)  # fresh at wall time 0
    out, _ = m.watchdog(0.2)
    assert out.setpoint == safety.hover(LIFTOFF_THRUST_FACTOR * HOVER)
    m.begin_landing()
    out, _ = m.watchdog(5.0)
    assert out.abort is None and out.setpoint == safety.IDLE  # never flown: idle


def test_the_watchdog_waits_for_the_first_state():
    m = machine()
    assert m.watchdog(1e6) == ((None, 0, (), None), math.inf)


def test_a_first_stop_request_lands_unless_landing_and_a_second_stops_at_once():
    m = machine()
    to_mission(m)
    first = m.stop_requested(False, "SIGINT")
    assert isinstance(first.abort, Interrupted) and "SIGINT" in str(first.abort)
    m.begin_landing()
    assert m.stop_requested(False, "SIGINT").abort is None
    assert isinstance(m.stop_requested(True, "SIGTERM").abort, StopNow)
