"""The control loop over MAVLink: lockstep echo, mission time, dropped messages, trace, CLI."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from companion import cli
from tests.sitl.fake_autopilot import PX4_OFFBOARD, mavlink, wait_until

pytestmark = pytest.mark.sitl


def test_each_setpoint_echoes_the_attitude_it_answers_in_lockstep(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4", lockstep=True)
    report = companion(mission_file(0.4), fake).result()
    assert report.steps == 100
    sent = set(fake.attitudes_sent)
    echoes = Counter(sp.time_boot_ms for sp in fake.setpoints)
    assert set(echoes) <= sent
    first, last = min(echoes), max(echoes)
    answered = [t for t in fake.attitudes_sent if first <= t <= last]
    assert all(echoes[t] >= 1 for t in answered), "every ATTITUDE in lockstep gets its setpoint"
    assert fake.lockstep_timeouts == 0
    # Commands sent while setpoints stream go out just before a setpoint: the
    # lockstep autopilot handles them at the time of the ATTITUDE it waits on.
    streamed = [c for c in fake.commands if c.sim_ms > first and c.command in (
        mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert len(streamed) >= 3 and all(c.sim_ms in sent for c in streamed)


def test_mission_time_and_dt_come_from_time_boot_ms(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(0.2, warmup_s=0.1), fake)
    report = flight.result()
    steps = flight.sink.steps
    assert report.steps == len(steps) == 75
    t0 = steps[0]["t_boot_ms"]
    assert [s["t_mission_s"] for s in steps] == pytest.approx([(s["t_boot_ms"] - t0) / 1000 for s in steps])
    assert steps[0]["timing"]["dt_s"] == 0.0 and all(s["timing"]["dt_s"] == pytest.approx(0.004) for s in steps[1:])
    start = [e for e in flight.sink.events if e[0] == "mission_start"]
    assert start and start[0][3]["warmup_s"] == 0.1 and start[0][3]["duration_s"] == 0.2
    assert start[0][3]["control_rate_hz"] == 250.0 and start[0][1] == t0
    assert "mission_end" in flight.sink.kinds()


def test_stale_and_out_of_order_messages_are_dropped_and_counted(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(1.0), fake)
    wait_until(lambda: sum(sp.custom_mode == PX4_OFFBOARD and sp.thrust > 0 for sp in fake.setpoints) > 20,
               what="the mission to start")
    fake.inject_old_attitude()
    wait_until(lambda: not fake._inject_old_attitude, what="the old ATTITUDE to go out")
    fake.bad.position_lag_ms = 150  # older than the stale time (0.1 s): stale
    n0 = len(fake.attitudes_sent)
    wait_until(lambda: len(fake.attitudes_sent) > n0 + 40, what="stale ticks")  # 0.16 s: 0.1 s to go stale
    fake.bad.position_lag_ms = 0
    report = flight.result()
    assert report.counters.out_of_order_attitude == 1
    assert report.counters.stale >= 5
    positions = sorted(fake.positions_sent)

    def stale(t_ms: int) -> bool:
        paired = [p for p in positions if p <= t_ms]
        return not paired or t_ms - paired[-1] > 100

    stepped = {s["t_boot_ms"] for s in flight.sink.steps}
    stale_ticks = [t for t in fake.attitudes_sent if stale(t)]
    assert len(stale_ticks) >= 5 and not stepped & set(stale_ticks), "a stale tick must not step the controller"
    hover = fake.params["MPC_THR_HOVER"]
    answers = [sp for sp in fake.setpoints if sp.time_boot_ms in stale_ticks and sp.custom_mode == PX4_OFFBOARD]
    assert answers and all(sp.thrust == pytest.approx(hover) for sp in answers)


def test_trace_holds_every_step_sample_as_a_json_line(fake_autopilot, mission_file, companion, tmp_path):
    fake = fake_autopilot("px4")
    trace = tmp_path / "trace.jsonl"
    flight = companion(mission_file(0.2), fake, trace_path=trace)
    report = flight.result()
    lines = [json.loads(line) for line in trace.read_text().splitlines()]
    assert lines == flight.sink.steps and len(lines) == report.steps
    s = lines[0]
    assert set(s) == {"seq", "t_boot_ms", "t_mission_s", "phase", "state", "ref", "channels", "u", "setpoint", "timing"}
    assert set(s["channels"]["z"]) == {"e", "s", "s_dot", "xi", "omega", "u", "u_unsat"}
    assert s["setpoint"]["type_mask"] == 128 and s["setpoint"]["time_boot_ms"] == s["t_boot_ms"]


def test_cli_exits_0_with_a_summary_or_1_with_one_line_naming_the_reason(fake_autopilot, mission_file, tmp_path,
                                                                          capsys):
    fake = fake_autopilot("px4")
    path = tmp_path / "m.toml"
    path.write_text('name = "cli"\n[timing]\nduration_s = 0.2\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n')
    assert cli.main(["--connect", fake.companion_endpoint, "--mission", str(path), "--no-telemetry"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("mission cli completed with itsmc3 on px4: 50 steps") and err == ""
    refusing = fake_autopilot("px4")
    refusing.bad.refuse[mavlink.MAV_CMD_DO_SET_MODE] = mavlink.MAV_RESULT_DENIED
    assert cli.main(["--connect", refusing.companion_endpoint, "--mission", str(path), "--no-telemetry"]) == 1
    out, err = capsys.readouterr()
    assert err.splitlines() == ["companion: DO_SET_MODE(OFFBOARD) refused: DENIED"] and out == ""


def test_cli_bad_input_exits_2_naming_it(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\n[reference]\nz = [{ kind = "jump" }]\n')
    assert cli.main(["--mission", str(path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"companion: {path}: reference.z[0].kind must be one of step, hold, ramp, sine, got 'jump'"]
    ok = tmp_path / "ok.toml"
    ok.write_text('name = "ok"\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n')
    assert cli.main(["--mission", str(ok), "--connect", "udpin:127.0.0.1:99999"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "companion: udpin:127.0.0.1:99999: port must be a number in 1..65535, got '99999'"]
