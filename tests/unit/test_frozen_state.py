"""A frozen estimate (values that stop changing while their stamps advance) is held, not flown.

The tick pipeline as the control loop runs it: pymavlink ATTITUDE and LOCAL_POSITION_NED
into companion.tick.StateAligner, its ticks into companion.phases.PhaseMachine with a real
FlightComputer. Before, a position frozen above the reference fed the controller a constant
error: its integral terms drove the thrust to the minimum and the vehicle fell.
"""

from __future__ import annotations

import math
import os

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion import safety  # noqa: E402
from companion.autopilots import PX4  # noqa: E402
from companion.mission_file import from_mapping  # noqa: E402
from companion.phases import LANDED_ON_GROUND, MissionStep, Phase, PhaseMachine, Replaced, StateLost  # noqa: E402
from companion.tick import Counters, FlightComputer, StateAligner  # noqa: E402

IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
HOVER = 0.32
PERIOD_MS = 4
STALE_S = 0.1
MISSION = from_mapping({"name": "frozen", "timing": {"duration_s": 20.0},
                        "reference": {"z": [{"kind": "step", "value": 1.0}]}})


class Pipeline:
    """Aligner and phase machine, fed one ATTITUDE (and LOCAL_POSITION_NED) per 4 ms."""

    def __init__(self, stale_timeout_s: float = 1.0) -> None:
        self.counters = Counters()
        self.aligner = StateAligner(self.counters, STALE_S)
        self.machine = PhaseMachine(250.0, MISSION.timing.total_s, STALE_S, stale_timeout_s, 10.0, MISSION.envelope,
                                    self.counters)
        params = dict(PX4.optional_params, MPC_THR_HOVER=HOVER)
        self.computer = FlightComputer(MISSION, None, HOVER, PX4.rate_loop(params, MISSION.torque_scale_n_m),
                                       self.counters)
        self.machine.computer = self.computer
        self.t_ms = 1000

    def feed(self, z_up_m: float, vz_up_m_s: float, roll_rad: float, position: bool = True):  # noqa: ANN201
        """One tick 4 ms after the last: the position (NED from z up) if ``position``, then the ATTITUDE."""
        self.t_ms += PERIOD_MS
        if position:
            self.aligner.position(mavlink.MAVLink_local_position_ned_message(
                self.t_ms, 0.0, 0.0, -z_up_m, 0.0, 0.0, -vz_up_m_s))
        tick = self.aligner.attitude(mavlink.MAVLink_attitude_message(self.t_ms, roll_rad, 0.0, 0.0, 0.0, 0.0, 0.0))
        assert tick is not None
        return self.machine.tick(tick, 0.0)

    def to_mission(self) -> None:
        """Preflight, armed, in the air: the mission runs from the next tick."""
        self.feed(0.0, 0.0, 0.0)
        self.machine.expect_arm()
        self.machine.on_arm_ack(True)
        self.feed(0.0, 0.0, 0.0)
        self.machine.on_landed_state(IN_AIR)
        self.feed(0.01, 0.1, 0.0)
        assert self.machine.phase is Phase.MISSION

    def fly_live(self, n: int, z0: float = 1.2):  # noqa: ANN201
        """``n`` ticks of a live hover near ``z0`` (every sample differs); the last output."""
        out = None
        for k in range(n):
            out = self.feed(z0 + 0.01 * math.sin(0.3 * k), 0.003 * math.cos(0.3 * k), 0.02 * math.sin(0.1 * k))
        return out


def test_a_position_frozen_above_the_reference_is_held_at_hover_levelled_not_flown_to_minimum_thrust():
    p = Pipeline()
    p.to_mission()
    p.fly_live(250)  # 1 s of a live state 0.2 m above the 1 m reference
    outs = []
    for k in range(200):  # 0.8 s frozen: the same position, fresh stamps, a live attitude
        roll = 0.05 * math.sin(0.05 * k)
        outs.append((roll, p.feed(1.2, -0.1, roll)))
    held = [(roll, out) for roll, out in outs[26:]]  # unchanged for longer than the stale time (0.1 s)
    hover = p.computer.hover.thrust_norm
    assert all(out.setpoint.thrust_norm == hover for _, out in held)
    assert all(out.setpoint.rates_frd_rad_s == pytest.approx((-safety.LEVEL_GAIN_PER_S * roll, 0.0, 0.0))
               for roll, out in held)
    assert all(not any(isinstance(e, MissionStep) for e in out.events) for _, out in held)  # the controller rests
    assert p.machine.replaced == {"frozen": len(held)} and p.counters.frozen == len(held)
    first = [e for _, out in held for e in out.events if isinstance(e, Replaced)]
    assert first[0].reason == "frozen" and first[0].so_far == 1
    assert all(out.abort is None for _, out in outs)
    # The stamps before the stale time still fly the controller (a live estimator repeats no sample that long).
    assert all(any(isinstance(e, MissionStep) for e in out.events) for _, out in outs[:25])
    # Thawed: the controller flies again, from where the state really is, with dt 0 on its first
    # step (integrating 0.7 s of hold in one step tipped the vehicle), then the stamps' dt.
    steps = [e for k in range(2) for e in p.feed(1.3 + 0.01 * k, 0.01, 0.0).events if isinstance(e, MissionStep)]
    assert [s.dt_s for s in steps] == [0.0, pytest.approx(0.004)] and p.machine.replaced == {"frozen": len(held)}


def test_a_state_frozen_for_longer_than_the_stale_timeout_of_stamp_time_lands():
    p = Pipeline(stale_timeout_s=0.5)
    p.to_mission()
    p.fly_live(50)
    aborts = []
    for k in range(200):
        out = p.feed(1.2, 0.0, 0.01 * math.sin(0.2 * k))
        if out.abort is not None:
            aborts.append((p.t_ms, out))
            break
    assert aborts, "a frozen position was held for 0.8 s without the stale timeout (0.5 s) ending the flight"
    t_ms, out = aborts[0]
    assert isinstance(out.abort, StateLost) and "position estimate frozen for 0.5 s" in str(out.abort)
    assert out.setpoint.thrust_norm == p.computer.hover.thrust_norm  # the held command still goes out first


@pytest.mark.parametrize("position_live", [True, False])
def test_a_frozen_attitude_is_held_at_hover_with_zero_rates(position_live):
    """A frozen attitude cannot level the vehicle: zero rates, whether the position lives or not."""
    p = Pipeline()
    p.to_mission()
    p.fly_live(50)
    outs = []
    for k in range(60):  # the ATTITUDE repeats itself with fresh stamps (a roll of 0.03 rad)
        outs.append(p.feed(1.2 + (0.01 * math.sin(0.3 * k) if position_live else 0.0), 0.01, 0.03))
    held = outs[26:]
    assert held and all(out.setpoint == p.computer.hover for out in held)
    assert p.machine.replaced == {"frozen": len(held)}


def test_an_unchanging_state_on_the_ground_is_not_frozen():
    """An ideal estimate of a vehicle at rest repeats itself: on the ground that is no fault."""
    p = Pipeline()
    p.to_mission()
    p.machine.on_landed_state(LANDED_ON_GROUND)
    outs = [p.feed(0.0, 0.0, 0.0) for _ in range(100)]
    assert all(any(isinstance(e, MissionStep) for e in out.events) for out in outs)
    assert p.machine.replaced == {} and p.counters.frozen == 0


def test_the_aligner_measures_how_long_the_values_have_not_changed():
    counters = Counters()
    a = StateAligner(counters, STALE_S)

    def pos(t: int, z: float) -> bool:
        return a.position(mavlink.MAVLink_local_position_ned_message(t, 0.0, 0.0, z, 0.0, 0.0, 0.0))

    def att(t: int, roll: float):  # noqa: ANN202
        return a.attitude(mavlink.MAVLink_attitude_message(t, roll, 0.0, 0.0, 0.0, 0.0, 0.0))

    # (position_unchanged_ms, attitude_unchanged_ms) of each tick.
    pos(100, -1.0)
    assert att(100, 0.1)[5:] == (0, 0)
    pos(104, -1.0)
    assert att(104, 0.2)[5:] == (4, 0)
    pos(108, -1.0)
    assert att(108, 0.2)[5:] == (8, 4)
    assert att(112, 0.2)[5:] == (8, 8)  # no new position: its newest one has been still since 100
    pos(116, -1.001)
    assert att(116, 0.3)[5:] == (0, 0)
    assert not pos(116, -1.002) and counters.out_of_order_position == 1  # stamps that stop: dropped as before


def test_a_state_that_never_changed_in_the_mission_is_still_on_the_ground_not_frozen():
    """The land detector may say 'in the air' while an ideal simulation still reports the vehicle
    sitting exactly still: that state has not frozen, it has not moved yet."""
    p = Pipeline()
    p.feed(0.0, 0.0, 0.0)
    p.machine.expect_arm()
    p.machine.on_arm_ack(True)
    p.feed(0.0, 0.0, 0.0)
    p.machine.on_landed_state(IN_AIR)
    outs = [p.feed(0.0, 0.0, 0.0) for _ in range(100)]
    assert p.machine.phase is Phase.MISSION
    assert all(any(isinstance(e, MissionStep) for e in out.events) for out in outs) and p.counters.frozen == 0
