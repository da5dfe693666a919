"""On the ground, a torque cannot lift the vehicle: the emulated PX4 mixes without air-mode.

Found through the full stack: after the paper's roll step (-0.3 rad held for 10 s) a vehicle
drifting at 30 m/s was sent to Land; it touched down tens of metres from the land point
with its position controller still tilting it back there, and the mixer raised the
collective thrust to make room for the saturated roll torque (air-mode, which PX4 leaves
off by default). The vehicle hopped every few milliseconds and its landing was detected
only minutes later.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant import allocation, kernel
from sitl_plant import dynamics as dyn
from sitl_plant.autopilot import ON_GROUND, AttitudeTarget, Autopilot
from sitl_plant.disturbance import parse_wind_spec
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

ROLLED = dyn.quaternion_from_euler(0.3, 0.0, 0.0)  # FLU roll +0.3 rad, FRD roll -0.3 rad


@pytest.mark.parametrize("thrust, roll, pitch", [(0.12, 0.9, 0.0), (0.25, -0.9, 0.4), (0.3, 2.0, -2.0),
                                                 (0.0, 0.5, 0.5)])
def test_a_large_torque_at_low_thrust_never_raises_the_collective(thrust, roll, pitch):
    a = allocation.allocate(thrust, roll, pitch, 0.0)
    assert sum(a.motors) <= 4.0 * thrust + 1e-12
    assert all(0.0 <= m <= 1.0 for m in a.motors)
    assert a.saturation_positive[0] == (roll > 0) and a.saturation_negative[0] == (roll < 0)


def test_under_full_power_the_collective_gives_way_downwards():
    a = allocation.allocate(0.95, 0.3, 0.0, 0.0)
    assert a.thrust_limited and max(a.motors) == pytest.approx(1.0)
    assert a.motors[3] - a.motors[1] == pytest.approx(0.3)  # the roll torque asked for is kept


def test_land_after_a_long_bank_touches_down_once_and_is_detected_within_seconds():
    # The full-stack draw that showed it: the paper's vehicle 7 % lighter than its hover
    # thrust says, the paper's wind doubled on z and roll.
    table = ParamTable({"SIM_MASS": 0.607, "MPC_THR_HOVER": 0.3183})
    wind = parse_wind_spec("z=sine:0.96:0.583:0:0,roll=sine:0.96:0.583:0:0", np.random.default_rng(1))
    ap = Autopilot(table, Vehicle(table.vehicle(), wind, dt_s=1e-3))
    v = ap.vehicle

    def bank(thrust: float) -> None:
        q = (ROLLED[0], -ROLLED[1], -ROLLED[2], -ROLLED[3])  # FLU to FRD
        assert ap.attitude_target(AttitudeTarget(7, q, (0.0, 0.0, 0.0), thrust), v.t_s)

    bank(0.0)
    assert ap.set_mode(1, 6, 0, v.t_s).result == 0
    assert ap.arm_disarm(1, 0, v.t_s).result == 0
    hover = table["MPC_THR_HOVER"] / math.cos(0.3)
    while v.t_s < 8.0:  # climb to 2 m and hold it banked: the vehicle races sideways
        bank(hover * (1.0 + 0.3 * (2.0 - v.position_m[2]) - 0.3 * v.velocity_m_s[2]))
        ap.advance(20)
    assert abs(v.velocity_m_s[1]) > 20.0
    assert ap.land(v.t_s).result == 0
    t_land = v.t_s
    texts: list[str] = []
    touchdowns = 0
    was_on_ground = False
    while ap.landed_state != ON_GROUND and v.t_s < t_land + 60.0:
        ap.advance(4)
        touchdowns += v.on_ground and not was_on_ground
        was_on_ground = v.on_ground
        texts += [t for _, t in ap.take_texts()]
    took_s = v.t_s - t_land
    assert ap.landed_state == ON_GROUND and "Landing detected" in texts, f"not landed {took_s:.0f} s after Land"
    assert took_s < 10.0 and touchdowns <= 2


@pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not importable")
def test_the_compiled_allocation_is_the_reference_one():
    rng = np.random.default_rng(3)
    m = np.empty(4)
    ctl = np.zeros(kernel.CTL_SIZE)
    for thrust, roll, pitch, yaw in zip(rng.uniform(0.0, 1.0, 400), rng.uniform(-2.5, 2.5, 400),
                                        rng.uniform(-2.5, 2.5, 400), rng.uniform(-1.5, 1.5, 400)):
        ref = allocation.allocate(thrust, roll, pitch, yaw)
        kernel._allocate(thrust, roll, pitch, yaw, m, ctl)
        assert tuple(m) == pytest.approx(ref.motors, abs=1e-12)
        s = kernel.CTL_SAT_POS
        n = kernel.CTL_SAT_NEG
        assert tuple(bool(c) for c in ctl[s:s + 3]) == ref.saturation_positive
        assert tuple(bool(c) for c in ctl[n:n + 3]) == ref.saturation_negative
        assert bool(ctl[kernel.CTL_THRUST_SHIFTED]) == ref.thrust_limited
