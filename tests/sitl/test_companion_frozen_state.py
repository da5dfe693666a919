"""A frozen estimate against the companion's real session and loop (fake autopilot, UDP on loopback)."""

from __future__ import annotations

import pytest

from tests.sitl.fake_autopilot import PX4_LAND, PX4_OFFBOARD, wait_until

pytestmark = pytest.mark.sitl


def test_a_state_frozen_in_the_air_is_held_at_hover_then_lands_after_the_stale_timeout(
        fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    flight = companion(mission_file(8.0), fake, stale_timeout_s=0.5)
    wait_until(lambda: fake.armed and sum(1 for sp in fake.setpoints if sp.custom_mode == PX4_OFFBOARD
                                          and sp.thrust > 0.0) >= 20, what="the mission to start")
    fake.euler = [0.02, -0.01, 0.0]  # FRD; the estimate then repeats itself exactly, stamps advancing
    fake.bad.frozen = True
    frozen_at = fake.attitudes_sent[-1]
    err = flight.aborted()
    assert "estimate frozen for 0.5 s (the same values while time_boot_ms advanced); landed" in err.reason
    assert err.landed
    hover = fake.params["MPC_THR_HOVER"]
    # Held from the stale time (0.1 s) on; the attitude froze too, so nothing levels: zero rates.
    held = [sp for sp in fake.setpoints if sp.custom_mode == PX4_OFFBOARD and sp.time_boot_ms > frozen_at + 150]
    assert held and all(sp.thrust == pytest.approx(hover) and sp.rates == (0.0, 0.0, 0.0) for sp in held)
    assert ("safety", "frozen: levelled hover command sent") in [(k, d) for k, _, d, _ in flight.sink.events]
    assert fake.mode_history[-1][1] == PX4_LAND
