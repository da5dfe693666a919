"""Replay of real autopilots' recorded streams through the companion's tick pipeline.

The recordings of PX4 SITL (SIH) and ArduCopter SITL talking to the companion
(``reference-autopilots/``, beside the repository in ``../shared``) are fed, in their
recorded order and with their recorded stamps, to the control loop's message
handlers (:class:`companion.loop.ControlLoop`: ``StateAligner`` + ``FlightComputer``)
over an in-memory link: no sockets, no clock. The loop then flies the recorded
mission as it would have: phases, lift-off, prediction, dt, replaced ticks.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from companion.autopilots import ARDUPILOT, PX4, Autopilot  # noqa: E402
from companion.loop import ControlLoop, StopRequest  # noqa: E402
from companion.mission_file import Mission, load  # noqa: E402
from companion.phases import Phase  # noqa: E402
from companion.readiness import Readiness  # noqa: E402
from companion.session import Session  # noqa: E402
from companion.tick import Counters, FlightComputer, StateAligner  # noqa: E402
from tests.sitl.conftest import RecordingSink

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = ROOT.parent / "shared" / "reference-autopilots"
SCENARIOS = ROOT / "mission" / "scenarios"

pytestmark = pytest.mark.skipif(not REFERENCE.is_dir(),
                                reason=f"recordings of real autopilots not found at {REFERENCE} "
                                       "(shared/ beside the repository)")


class MemoryLink:
    """A link that keeps what is sent and never receives."""

    datagram = True
    endpoint = SimpleNamespace(text="memory")

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> bool:
        self.sent.append(data)
        return True

    def recv(self, timeout_s: float) -> None:
        return None

    def close(self) -> None:
        return None


def read_messages(path: Path, types: set[str]) -> list[Any]:
    """The messages of ``types`` in a tlog, in recorded order."""
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = conn.recv_match(type=list(types))
        if m is None:
            return out
        out.append(m)


def autopilot_params(folder: str, ap: Autopilot) -> dict[str, float]:
    doc = json.loads((REFERENCE / folder / "params.json").read_text())["params"]
    out = dict(ap.optional_params)
    for name, p in doc.items():
        if name in out or name in ap.required_params:
            raw = p.get("value_float_field", p.get("value"))
            out[name] = ap.decode_param(raw, p["type"])
    return out


@dataclass
class Replay:
    loop: ControlLoop
    samples: RecordingSink
    attitudes: list[Any]
    positions: list[Any]
    mission_attitudes: list[int]
    """time_boot_ms of the ATTITUDEs from the arm ACK to the end of the flown mission."""


def replay(folder: str, scenario: str, ap: Autopilot) -> Replay:
    """Feed the recording of ``scenario`` on ``folder``'s autopilot to a control loop."""
    mission: Mission = load(SCENARIOS / f"{scenario}.toml")
    msgs = read_messages(REFERENCE / folder / f"{scenario}-autopilot-to-companion.tlog",
                         {"ATTITUDE", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "COMMAND_ACK", "HEARTBEAT"})
    params = autopilot_params(folder, ap)
    sink = RecordingSink()
    session = Session(MemoryLink(), autopilot=ap.name)
    session.autopilot = ap
    loop = ControlLoop(session, mission, mission.controller, mission.timing.control_rate_hz, sink, None,
                       StopRequest(), 1.0)
    loop.computer = FlightComputer(mission, None, params[ap.hover_param],
                                   ap.rate_loop(params, mission.torque_scale_n_m), loop.counters)
    session.handler = loop
    attitudes, positions, mission_attitudes = [], [], []
    armed_ack = False
    for m in msgs:
        kind = m.get_type()
        if m.get_srcComponent() != 1:
            continue
        if session.target is None:
            session.target = (m.get_srcSystem(), 1)
        if kind == "ATTITUDE":
            attitudes.append(m)
            loop.on_attitude(m, 0)
            if armed_ack and loop.phase in (Phase.LIFTOFF, Phase.MISSION):
                mission_attitudes.append(m.time_boot_ms)
        elif kind == "LOCAL_POSITION_NED":
            positions.append(m)
            loop.on_position(m)
        elif kind == "EXTENDED_SYS_STATE":
            session.landed_state = m.landed_state
            loop.on_extended_sys_state(m)
        elif kind == "HEARTBEAT":
            session.armed = bool(m.base_mode & 128)
        elif kind == "COMMAND_ACK" and m.command == 400 and m.result == 0 and not armed_ack:
            armed_ack = True
            loop.expect_arm()
            loop.on_command_ack(m.command, m.result)
    return Replay(loop, sink, attitudes, positions, mission_attitudes)


RECORDINGS = [("px4-sih", "paper-z-step", PX4), ("px4-sih", "paper-roll-step", PX4),
              ("arducopter-sitl", "paper-z-step", ARDUPILOT), ("arducopter-sitl", "paper-roll-step", ARDUPILOT)]


@pytest.fixture(scope="module", params=RECORDINGS, ids=[f"{f}/{s}" for f, s, _ in RECORDINGS])
def recorded(request: pytest.FixtureRequest) -> tuple[str, str, Replay]:
    folder, scenario, ap = request.param
    return folder, scenario, replay(folder, scenario, ap)


def test_the_recorded_mission_is_flown_without_a_replaced_tick(recorded):
    folder, scenario, r = recorded
    loop = r.loop
    assert loop.mission_done, "the replay must fly the whole mission"
    assert loop.replaced == {}, f"{folder}/{scenario}: replaced ticks {loop.replaced}"
    assert loop.steps == loop.mission_ticks == len(r.samples.steps)
    # Every recorded ATTITUDE of the mission was a tick (PX4: ~211 Hz, not 250).
    t0 = r.samples.steps[0]["t_boot_ms"]
    in_window = [t for t in r.mission_attitudes if t >= t0]
    assert [s["t_boot_ms"] for s in r.samples.steps] == in_window[:len(r.samples.steps)]


def test_dt_of_every_step_is_the_difference_of_the_stamps(recorded):
    _, _, r = recorded
    steps = r.samples.steps
    assert steps[0]["timing"]["dt_s"] == 0.0
    for prev, s in zip(steps, steps[1:]):
        assert s["timing"]["dt_s"] == pytest.approx((s["t_boot_ms"] - prev["t_boot_ms"]) * 1e-3, abs=1e-12)
        assert s["t_mission_s"] == pytest.approx((s["t_boot_ms"] - steps[0]["t_boot_ms"]) * 1e-3, abs=1e-12)
    gaps = {round(s["timing"]["dt_s"] * 1000) for s in steps[1:]}
    assert len(gaps) >= 2, "the recorded ticks are irregular (PX4 4 and 8 ms, ArduCopter 2-6 ms)"


def test_mission_time_starts_at_lift_off(recorded):
    folder, _, r = recorded
    start = [e for e in r.samples.events if e[0] == "mission_start"]
    assert len(start) == 1
    liftoff_s = start[0][3]["liftoff_s"]
    assert start[0][3]["liftoff_by"] == "landed_state"
    if folder == "arducopter-sitl":
        assert 2.0 <= liftoff_s <= 3.0, "ArduCopter: motors off for ARMING_DELAY (2 s), then spool-up"
    else:
        assert liftoff_s <= 0.1, "PX4 reports IN_AIR as soon as thrust is up"


def old_rule_replaced(attitudes: list[int], arrivals: list[tuple[str, int]], period_ms: float) -> int:
    """Ticks the companion before prediction replaced: no position received yet whose stamp is
    not newer than the ATTITUDE's and at most 1.5 periods older."""
    window = set(attitudes)
    newest: list[int] = []
    n = 0
    for kind, t in arrivals:
        if kind == "p":
            newest.append(t)
            newest = newest[-8:]
        elif t in window:
            older = [p for p in newest if p <= t]
            if not older or t - older[-1] > 1.5 * period_ms:
                n += 1
    return n


def test_px4_altitude_step_replay_reproduces_the_ticks_replaced_before_prediction():
    r = replay("px4-sih", "paper-z-step", PX4)
    arrivals = []
    pos = iter(r.positions)
    att = iter(r.attitudes)
    for m in read_messages(REFERENCE / "px4-sih" / "paper-z-step-autopilot-to-companion.tlog",
                           {"ATTITUDE", "LOCAL_POSITION_NED"}):
        arrivals.append(("p", next(pos).time_boot_ms) if m.get_type() == "LOCAL_POSITION_NED"
                        else ("a", next(att).time_boot_ms))
    steps = [s["t_boot_ms"] for s in r.samples.steps]
    before = old_rule_replaced(steps, arrivals, 4.0)
    # 94 of 2195 in the tap's arrival order (the companion itself counted 199 stale ticks).
    assert before > 0.03 * len(steps), "the rule before prediction refused positions 4-36 ms old"
    assert r.loop.replaced == {}


@pytest.mark.parametrize("folder, scenario", [("px4-sih", "paper-z-step"), ("arducopter-sitl", "paper-z-step")])
def test_prediction_to_the_next_position_time_beats_holding_the_last_one(folder, scenario):
    positions = [m for m in read_messages(REFERENCE / folder / f"{scenario}-autopilot-to-companion.tlog",
                                          {"LOCAL_POSITION_NED"}) if m.get_srcComponent() == 1]
    aligner = StateAligner(Counters())
    pred_err, hold_err = [], []
    for prev, nxt in zip(positions, positions[1:]):
        aligner.position(prev)
        tick = aligner.attitude(SimpleNamespace(time_boot_ms=nxt.time_boot_ms, roll=0.0, pitch=0.0, yaw=0.0,
                                                rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0))
        if tick is None or tick.measurement is None or nxt.time_boot_ms - prev.time_boot_ms > 100:
            continue
        pred_err.append(abs(tick.measurement.z_m - (-nxt.z)))
        hold_err.append(abs(-prev.z - (-nxt.z)))
    assert len(pred_err) > 0.9 * (len(positions) - 1)
    moving = [(p, h) for p, h in zip(pred_err, hold_err) if h > 1e-3]
    assert sum(p for p, _ in moving) < 0.5 * sum(h for _, h in moving), "prediction must halve the altitude error"
    assert max(pred_err) < 0.01  # measured: 4-5 mm at most, 0.2-1 mm on average


@pytest.mark.parametrize("scenario", ["paper-z-step", "paper-roll-step"])
def test_px4s_recorded_health_reads_as_ready(scenario):
    readiness = Readiness("px4")
    seen = 0
    for m in read_messages(REFERENCE / "px4-sih" / f"{scenario}-autopilot-to-companion.tlog",
                           {"SYS_STATUS", "HEARTBEAT"}):
        if m.get_srcComponent() != 1:
            continue
        if m.get_type() == "SYS_STATUS":
            seen += 1
            readiness.sys_status(m.onboard_control_sensors_present, m.onboard_control_sensors_enabled,
                                 m.onboard_control_sensors_health)
        else:
            readiness.heartbeat(m.system_status)
        assert readiness.missing(has_state=True) == [], readiness.describe()
    assert seen > 100


def test_a_gap_in_the_stamps_longer_than_the_stale_time_counts_its_missing_ticks():
    """A synthetic stream through the same pipeline: 250 Hz, one 200 ms hole in the mission."""
    mission = load(SCENARIOS / "paper-z-step.toml")
    params = dict(PX4.optional_params, MPC_THR_HOVER=0.5)
    session = Session(MemoryLink(), autopilot="px4")
    session.autopilot, session.target = PX4, (1, 1)
    sink = RecordingSink()
    loop = ControlLoop(session, mission, mission.controller, 250.0, sink, None, StopRequest(), 1.0)
    loop.computer = FlightComputer(mission, None, 0.5, PX4.rate_loop(params, mission.torque_scale_n_m), loop.counters)

    def tick(t: int) -> None:
        # A live state (it changes a little every sample): one that stays the same in the air is frozen.
        wobble = 1e-4 * (t % 8)
        loop.on_position(SimpleNamespace(time_boot_ms=t, x=0.0, y=0.0, z=-1.0 - wobble, vx=0.0, vy=0.0, vz=0.0))
        loop.on_attitude(SimpleNamespace(time_boot_ms=t, roll=wobble, pitch=0.0, yaw=0.0, rollspeed=0.0,
                                         pitchspeed=0.0, yawspeed=0.0), 0)

    for t in range(1000, 1100, 4):
        tick(t)
    loop.expect_arm()
    loop.on_command_ack(400, 0)
    loop.on_extended_sys_state(SimpleNamespace(landed_state=2))
    for t in range(1100, 2000, 4):
        tick(t)
    for t in range(2200, 2500, 4):  # 1996 -> 2200: 50 ticks missing
        tick(t)
    assert loop.phase is Phase.MISSION and loop.replaced == {"gap": 50}
    assert loop.mission_ticks == loop.steps + 50
