"""Against an ArduPilot-like autopilot the companion maps U1..U4 through ArduCopter's own path."""

from __future__ import annotations

import math

import pytest

pytestmark = pytest.mark.sitl


def test_tilted_ardupilot_gets_thrust_that_its_angle_boost_brings_back_to_u1(fake_autopilot, mission_file,
                                                                             companion):
    fake = fake_autopilot("ardupilot")
    fake.euler = [0.3, -0.2, 0.0]  # FRD; within the tilt limit
    flight = companion(mission_file(0.2), fake)
    flight.result()
    hover = fake.params["MOT_THST_HOVER"]
    max_thrust = 0.65 * 9.81 / hover
    boost = 1.0 / (math.cos(0.3) * math.cos(-0.2))
    checked = 0
    for sample in flight.sink.steps:
        u1 = sample["u"][0]
        wanted = min(1.0, u1 / max_thrust)
        if wanted * boost < 1.0:
            # what ArduCopter flies (thrust x boost) is the controller's U1, not U1 / cos(tilt) once more
            assert sample["setpoint"]["thrust"] * boost == pytest.approx(wanted)
            checked += 1
    assert checked > 20
