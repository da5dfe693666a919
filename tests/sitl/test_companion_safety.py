"""Each safety rule of the companion, against a fake autopilot that misbehaves."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.sitl.fake_autopilot import (
    AP_GUIDED_NOGPS,
    AP_STABILIZE,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    gcs_command,
    mavlink,
    wait_until,
)

pytestmark = pytest.mark.sitl

ROOT = Path(__file__).resolve().parents[2]


def flying(fake, n: int = 20):
    """Predicate: the fake has received ``n`` setpoints with thrust in OFFBOARD, armed."""
    return lambda: fake.armed and sum(1 for sp in fake.setpoints if sp.custom_mode == PX4_OFFBOARD
                                      and sp.thrust > 0.0) >= n


def is_hover(sp, hover: float) -> bool:
    return sp.thrust == pytest.approx(hover) and sp.rates == (0.0, 0.0, 0.0)


def test_nan_state_never_reaches_the_wire_and_hover_is_sent_instead(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    # Only the NaN rule is under test: on a loaded machine this thread may take longer than the
    # fixture's 0.5 s stale timeout to end the burst of NaN states, which would land the vehicle.
    flight = companion(mission_file(1.5), fake, stale_timeout_s=3.0)
    wait_until(flying(fake), what="the mission to start")
    n0 = len(fake.setpoints)
    fake.bad.nan_roll = True
    hover = fake.params["MPC_THR_HOVER"]
    wait_until(lambda: sum(is_hover(sp, hover) for sp in fake.setpoints[n0:]) >= 10, what="hover setpoints")
    fake.bad.nan_roll = False
    report = flight.result()
    assert all(math.isfinite(x) for sp in fake.setpoints for x in sp.rates + (sp.thrust,))
    assert report.counters.nonfinite_state > 0
    assert "safety" in flight.sink.kinds()
    assert all(math.isfinite(v) for s in flight.sink.steps for v in s["state"].values())


def test_autopilot_heartbeat_lost_stops_commanding_and_fails(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(8.0), fake, stale_timeout_s=3.0)  # only the HEARTBEAT rule may end it
    wait_until(flying(fake), what="the mission to start")
    fake.bad.heartbeat = False
    err = flight.aborted()
    assert err.reason.startswith("autopilot HEARTBEAT lost: none for"), err.reason
    assert "although other messages still arrive" in err.reason
    assert err.reason.endswith("stopped commanding") and not err.landed
    assert not any(c.command == mavlink.MAV_CMD_DO_SET_MODE and c.params[1] == 4.0 for c in fake.commands)


def test_autopilot_silent_is_lost_after_the_short_timeout(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(8.0), fake, stale_timeout_s=3.0)
    wait_until(flying(fake), what="the mission to start")
    fake.bad.heartbeat = False
    fake.bad.streams = False
    err = flight.aborted()
    assert err.reason.startswith("autopilot lost: nothing from it for") and not err.landed


def test_mode_changed_by_a_second_client_stops_commanding_at_once(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0), fake)
    wait_until(flying(fake), what="the mission to start")
    assert gcs_command(fake.gcs_port, mavlink.MAV_CMD_DO_SET_MODE, (129.0, 3.0, 0.0)) == mavlink.MAV_RESULT_ACCEPTED
    err = flight.aborted()
    assert err.reason.startswith("autopilot left OFFBOARD for POSCTL") and not err.landed
    changed_ms = next(t for t, m in fake.mode_history if m == PX4_POSCTL)
    # Every setpoint answers an ATTITUDE sent before the autopilot reported the new mode.
    assert max(sp.time_boot_ms for sp in fake.setpoints) <= changed_ms
    assert fake.custom_mode == PX4_POSCTL


def test_ardupilot_switched_out_of_guided_nogps_by_the_pilot_stops_commanding(fake_autopilot, mission_file,
                                                                              companion):
    fake = fake_autopilot("ardupilot")
    flight = companion(mission_file(5.0), fake)
    wait_until(lambda: fake.armed and sum(sp.custom_mode == AP_GUIDED_NOGPS and sp.thrust > 0.0
                                          for sp in fake.setpoints) >= 20, what="the mission to start")
    fake.set_mode_by_itself(AP_STABILIZE)
    err = flight.aborted()
    assert err.reason.startswith("autopilot left GUIDED_NOGPS for STABILIZE") and not err.landed
    changed_ms = next(t for t, m in fake.mode_history if m == AP_STABILIZE and t > 0)
    assert max(sp.time_boot_ms for sp in fake.setpoints) <= changed_ms


def test_state_stream_stopping_gets_hover_then_abort_and_land(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(5.0), fake, stale_timeout_s=0.3)
    wait_until(flying(fake), what="the mission to start")
    fake.bad.streams = False
    n0 = len(fake.setpoints)
    err = flight.aborted()
    assert err.reason.startswith("no fresh ATTITUDE/LOCAL_POSITION_NED for 0.3 s; landed") and err.landed
    hover = fake.params["MPC_THR_HOVER"]
    # After the last ATTITUDE's own answer, the wall-clock watchdog sends hover, echoing its time.
    before_land = [sp for sp in fake.setpoints[n0:] if sp.custom_mode == PX4_OFFBOARD]
    watchdog = before_land[-10:]
    assert len(watchdog) == 10 and all(is_hover(sp, hover) for sp in watchdog)
    assert {sp.time_boot_ms for sp in watchdog} == {fake.attitudes_sent[-1]}
    assert fake.mode_history[-1][1] == PX4_LAND and not fake.armed
    assert "stale_state" in flight.sink.kinds()


def test_tilt_beyond_the_limit_levels_the_vehicle(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.euler = [1.03, 0.0, 0.0]  # FRD roll right, beyond tilt_max_rad = 1.0, inside the envelope's 1.05
    flight = companion(mission_file(0.2), fake)
    report = flight.result()
    assert report.tilt_limited == report.ticks > 0 and not report.clean
    levelling = -min(4.0 * 1.03, math.radians(fake.params["MC_ROLLRATE_MAX"]))
    assert len(flight.sink.steps) == report.steps > 0
    for sample in flight.sink.steps:
        assert sample["setpoint"]["rates_frd_rad_s"][0] == pytest.approx(levelling)
        assert any(sp.rates[0] == pytest.approx(levelling) for sp in fake.setpoints
                   if sp.time_boot_ms == sample["t_boot_ms"])
    assert ("saturation", "tilt_limit") in [(k, d) for k, _, d, _ in flight.sink.events]


def test_sigterm_lands_then_exits(fake_autopilot, tmp_path):
    fake = fake_autopilot("px4")
    mission = tmp_path / "long.toml"
    mission.write_text('name = "long"\n[timing]\nduration_s = 30.0\n'
                       '[reference]\nz = [{ kind = "step", value = 1.0 }]\n', encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "--connect", fake.companion_endpoint,
                             "--mission", str(mission), "--no-telemetry"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(flying(fake), timeout_s=15.0, what="the mission to start")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + signal.SIGTERM
    assert err.strip().splitlines() == ["companion: interrupted by SIGTERM; landed"]
    assert out == ""
    assert fake.mode_history[-1][1] == PX4_LAND and not fake.armed
