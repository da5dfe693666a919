"""The autopilot's own modes fly on the navigation estimate once one is handed in (px4 profile)."""

from __future__ import annotations

import pytest

from sitl_plant import frames
from sitl_plant.autopilot import Autopilot
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

OFFSET_UP_M = 0.3
"""The estimate's constant error in this test: it believes the vehicle 0.3 m higher than it is."""


def autopilot() -> Autopilot:
    table = ParamTable({})
    return Autopilot(table, Vehicle(table.vehicle(), dt_s=1e-3))


def run(ap: Autopilot, seconds: float, with_estimate: bool) -> None:
    """``seconds`` of simulated time; with an estimate every 8 ms (EKF2's cadence), offset upwards."""
    for _ in range(round(seconds / 0.008)):
        if with_estimate:
            n, e, d = frames.flip_vector(ap.vehicle.position_m)
            ap.navigation_estimate((n, e, d - OFFSET_UP_M), frames.flip_vector(ap.vehicle.velocity_m_s))
        ap.advance(8)


@pytest.mark.parametrize("with_estimate", [False, True])
def test_takeoff_and_hold_control_the_estimate(with_estimate):
    ap = autopilot()
    run(ap, 0.1, with_estimate)
    home_up = -ap.home_ned[2]
    assert home_up == pytest.approx(OFFSET_UP_M if with_estimate else 0.0, abs=1e-6)  # home from the estimate
    assert ap.arm_disarm(1, 0, ap.vehicle.t_s).result == 0
    run(ap, 2.0, with_estimate)
    assert ap.landed and ap.vehicle.position_m[2] == pytest.approx(0.0, abs=1e-3)  # armed in Hold: idle on the ground
    assert ap.takeoff(ap.vehicle.t_s).result == 0
    run(ap, 12.0, with_estimate)
    assert ap.nav_state == "AUTO_LOITER"
    believed_up = ap.vehicle.position_m[2] + (OFFSET_UP_M if with_estimate else 0.0)
    target_up = home_up + ap.params["MIS_TAKEOFF_ALT"]
    # The believed altitude is held within Takeoff's 0.2 m acceptance of its target; the truth is
    # off by the estimate's error.
    assert believed_up == pytest.approx(target_up, abs=0.25)
    assert ap.vehicle.position_m[2] == pytest.approx(ap.params["MIS_TAKEOFF_ALT"], abs=0.25)
