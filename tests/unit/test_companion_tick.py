"""One tick without sockets: prediction to the ATTITUDE's time_boot_ms, the controller, the safety rules, the sample."""

import math
from types import SimpleNamespace

import pytest

from companion.autopilots import PX4
from companion.mission_file import from_mapping
from companion.tick import Counters, FlightComputer, StateAligner, step_sample

MISSION = from_mapping({"name": "t", "reference": {"z": [{"kind": "step", "value": 5.0}]}})


def att(t, roll=0.0, pitch=0.0, yaw=0.0):
    return SimpleNamespace(time_boot_ms=t, roll=roll, pitch=pitch, yaw=yaw, rollspeed=0.0, pitchspeed=0.0,
                           yawspeed=0.0)


def pos(t, z_ned=-1.0, vx=0.0, vz=0.0):
    return SimpleNamespace(time_boot_ms=t, x=0.0, y=0.0, z=z_ned, vx=vx, vy=0.0, vz=vz)


def computer(counters, hover=0.32):
    params = dict(PX4.optional_params, MPC_THR_HOVER=hover)
    return FlightComputer(MISSION, None, hover, PX4.rate_loop(params, MISSION.torque_scale_n_m), counters)


def test_the_newest_position_is_predicted_to_the_attitude_time_with_its_velocity():
    c = Counters()
    a = StateAligner(c)
    a.position(pos(100, -1.0, vz=-2.0, vx=1.0))  # climbing at 2 m/s, moving north at 1 m/s
    tick = a.attitude(att(104))
    assert tick.position_age_ms == 4
    assert tick.measurement.z_m == pytest.approx(1.0 + 2.0 * 0.004)
    assert tick.measurement.x_m == pytest.approx(0.004) and tick.measurement.vz_m_s == 2.0
    a.position(pos(112, -1.5, vz=-2.0))  # arrives before the ATTITUDE it is newer than
    back = a.attitude(att(108))
    assert back.position_age_ms == -4 and back.measurement.z_m == pytest.approx(1.5 - 0.008)
    same = a.attitude(att(112))
    assert same.position_age_ms == 0 and same.measurement.z_m == 1.5
    assert c.predicted == 2 and c.stale == 0


def test_a_tick_is_stale_only_beyond_the_stale_time():
    c = Counters()
    a = StateAligner(c, stale_s=0.1)
    assert a.attitude(att(50)).measurement is None  # no position yet
    a.position(pos(100))
    assert a.attitude(att(140)).measurement is not None  # PX4's 40 ms gaps fly through
    assert a.attitude(att(200)).measurement is not None  # exactly 0.1 s
    late = a.attitude(att(201))
    assert late.measurement is None and late.position_age_ms == 101
    assert c.stale == 2
    with pytest.raises(ValueError, match="stale_s must be a finite number > 0"):
        StateAligner(c, stale_s=0.0)


def test_out_of_order_messages_are_dropped_and_counted():
    c = Counters()
    a = StateAligner(c)
    assert a.position(pos(100)) and not a.position(pos(100)) and not a.position(pos(96))
    assert a.attitude(att(100)) is not None
    assert a.attitude(att(100)) is None and a.attitude(att(92)) is None
    assert (c.out_of_order_position, c.out_of_order_attitude) == (2, 2)


def test_the_setpoint_respects_the_thrust_model_and_rate_limits():
    c = Counters()
    fc = computer(c)
    a = StateAligner(c)
    a.position(pos(0, 0.0))
    res = fc.step(a.attitude(att(0)), 0.0, 0.0, 0.004, landed=True)
    assert res.replaced == "" and res.command is not None
    # 5 m below the reference: full climb, capped by what thrust 0..1 delivers
    max_thrust = MISSION.model.mass_kg * MISSION.model.gravity_m_s2 / 0.32
    assert res.command.u[0] <= min(MISSION.model.thrust_max_n, max_thrust) + 1e-9
    assert 0.0 < res.setpoint.thrust_norm <= 1.0
    assert res.setpoint.thrust_norm == pytest.approx(res.command.u[0] / max_thrust)


def test_thrust_envelope_follows_the_autopilot_hover_thrust():
    fc = computer(Counters(), hover=0.8)  # a weak vehicle: thrust 1 gives m g / 0.8
    assert fc.model.thrust_max_n == pytest.approx(MISSION.model.mass_kg * MISSION.model.gravity_m_s2 / 0.8)


def test_non_finite_state_gives_the_hover_command_and_keeps_the_controller_clean():
    c = Counters()
    fc = computer(c)
    a = StateAligner(c)
    a.position(pos(0))
    res = fc.step(a.attitude(att(0, roll=math.nan)), 0.0, 0.0, 0.004, landed=False)
    assert res.replaced == "nonfinite_state" and res.command is None
    assert res.setpoint.thrust_norm == 0.32 and res.setpoint.rates_frd_rad_s == (0.0, 0.0, 0.0)
    assert c.nonfinite_state == 1
    a.position(pos(4))
    ok = fc.step(a.attitude(att(4)), 0.004, 0.004, 0.004, landed=False)
    assert ok.replaced == "" and all(math.isfinite(u) for u in ok.command.u)


def test_tilt_beyond_the_limit_is_replaced_by_a_levelling_rate():
    c = Counters()
    fc = computer(c)
    a = StateAligner(c)
    a.position(pos(0))
    res = fc.step(a.attitude(att(0, roll=0.2, pitch=-1.1)), 0.0, 0.0, 0.004, landed=False)
    assert res.tilt_limited and c.tilt_limited == 1
    p, q, _ = res.setpoint.rates_frd_rad_s
    assert p == pytest.approx(-0.8) and q == pytest.approx(min(4.4, math.radians(220.0)))  # limited to MC_PITCHRATE_MAX


def test_step_sample_follows_the_telemetry_schema():
    c = Counters()
    fc = computer(c)
    a = StateAligner(c)
    a.position(pos(40))
    tick = a.attitude(att(40))
    res = fc.step(tick, 0.0, 0.0, 0.004, landed=True)
    s = step_sample(7, 40, 0.0, "mission", tick.measurement, res, 128, 0.0, 55.0)
    assert s["seq"] == 7 and s["t_boot_ms"] == 40 and s["phase"] == "mission"
    assert s["state"]["z_m"] == 1.0 and s["ref"]["z"] == [5.0, 0.0, 0.0]
    assert s["u"] == list(res.command.u) and s["channels"]["z"]["u"] == res.command.u[0]
    assert s["setpoint"] == {"time_boot_ms": 40, "type_mask": 128, "thrust": res.setpoint.thrust_norm,
                             "rates_frd_rad_s": list(res.setpoint.rates_frd_rad_s)}
    assert s["timing"] == {"dt_s": 0.0, "latency_us": 55.0}


def test_on_the_ground_the_controller_does_not_wind_up():
    """Landed, the vehicle cannot answer the controller: its integrals must not run (a 3-ITSMC
    left 8 s on the ground with a small attitude offset flipped the vehicle at the next climb)."""
    def run(landed: bool, steps: int) -> tuple[float, ...]:
        c = Counters()
        fc = computer(c)
        fc.start()
        a = StateAligner(c)
        u = ()
        for k in range(steps):  # at 250 Hz, tilted 0.02 rad and 0.7 m above a 0 m reference
            a.position(pos(4 * k, -0.7))
            u = fc.step(a.attitude(att(4 * k, roll=0.02, pitch=-0.02)), 0.004 * k, 0.004 if k else 0.0, 0.004,
                        landed=landed).command.u
        return u

    first = run(True, 2)  # the first step with a time step: what the frozen state gives every step
    on_ground, flying = run(True, 500), run(False, 500)
    assert on_ground == pytest.approx(first)
    assert abs(flying[1]) > 2.0 * abs(on_ground[1]) and abs(flying[2]) > 2.0 * abs(on_ground[2])
