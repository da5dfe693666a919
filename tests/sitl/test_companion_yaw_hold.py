"""The yaw channel through PX4's rate loop: held without a limit cycle.

PX4 low-passes the rate loop's yaw torque (MC_YAW_TQ_CUTOFF, 2 Hz) and yaw's torque
authority per unit inertia is a twelfth of roll's; through them the attitude gains once
drove 3-ITSMC's yaw into a saturated limit cycle (|U4| at its 0.076 N m limit, yaw
swinging 0.07 rad) once the paper's wind on roll stirred it, which the in-process path, with no
lag, never showed.
"""

from __future__ import annotations

import json
import sys

import pytest

pytestmark = pytest.mark.sitl

HOLD = ('name = "hold"\n[timing]\nwarmup_s = 2\nduration_s = 4\n'
        '[reference]\nz = [{ kind = "step", at_s = 0, value = 5 }]\n')


@pytest.mark.sitl_plant(profile="ideal", tap=True, seed=3, wind="paper")
def test_3_itsmc_holds_yaw_through_px4s_yaw_torque_filter(sitl_plant, tmp_path):
    (mission := tmp_path / "hold.toml").write_text(HOLD)
    trace = tmp_path / "trace.jsonl"
    companion = sitl_plant.spawn([sys.executable, "-m", "companion", "--connect", sitl_plant.tap.program_endpoint,
                                  "--mission", str(mission), "--controller", "itsmc3", "--no-telemetry",
                                  "--heartbeat-timeout", "60", "--trace", str(trace)])
    assert companion.wait(timeout=180) == 0
    steps = [json.loads(line) for line in trace.read_text().splitlines()]
    late = [s for s in steps if s["t_mission_s"] > 3.0]
    assert len(late) > 500
    u4 = sum(abs(s["u"][3]) for s in late) / len(late)
    yaw = max(abs(s["state"]["yaw_rad"]) for s in late)
    assert u4 < 1e-3, f"mean |U4| {u4:.3g} N m: the yaw loop is cycling"
    assert yaw < 2e-3, f"|yaw| up to {yaw:.3g} rad"
