"""The compiled inner loop gives the same flight as the plain Python reference."""

import math

import pytest

from sitl_plant import kernel
from sitl_plant.autopilot import AttitudeTarget, Autopilot
from sitl_plant.parameters import ParamTable
from sitl_plant.server import wind_from_params
from sitl_plant.vehicle import Vehicle

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not importable")


def fly(compiled: bool, monkeypatch, efficiency=(1.0, 1.0, 1.0, 1.0)) -> tuple[list[float], list[tuple]]:
    import numpy as np

    monkeypatch.setattr(kernel, "AVAILABLE", compiled)
    params = ParamTable({"SIM_WIND_AMP": 0.5, "SIM_TURB_SIG": 0.2, "SIM_TURB_AXES": 63})
    vehicle = Vehicle(params.vehicle(), wind_from_params(params, {}, np.random.default_rng(3)), wind_start_s=None)
    vehicle.rotor_efficiency = efficiency
    ap = Autopilot(params, vehicle)
    trail = []
    for k in range(1250):  # 5 s at a 250 Hz control rate, 4 physics steps per tick
        t = vehicle.t_s
        rates = (0.3 * math.sin(2.0 * t), -0.2 * math.cos(3.0 * t), math.nan if k % 3 else 0.05)
        mask = 128 | (4 if math.isnan(rates[2]) else 0)
        ap.attitude_target(AttitudeTarget(mask, (1.0, 0.0, 0.0, 0.0), tuple(0.0 if math.isnan(r) else r for r in rates),
                                          0.36 + 0.05 * math.sin(t)), t)
        if k == 1:
            assert ap.set_mode(1, 6, 0, t).result == 0
            assert ap.arm_disarm(1, 0, t).result == 0
        ap.advance(4)
        trail.append((ap.thrust_in_force, *ap.rates_sp_in_force, *vehicle.x))
    return vehicle.x, trail


@pytest.mark.parametrize("efficiency", [(1.0, 1.0, 1.0, 1.0), (0.85, 1.0, 1.0, 1.0)])
def test_compiled_and_reference_paths_agree(monkeypatch, efficiency):
    x_ref, trail_ref = fly(False, monkeypatch, efficiency)
    x_fast, trail_fast = fly(True, monkeypatch, efficiency)
    assert x_ref[2] > 1.0  # it flew, in the air, through the compiled path
    worst = max(abs(a - b) for a, b in zip(x_ref, x_fast))
    assert worst <= 1e-12, f"states differ by {worst}"
    for a, b in zip(trail_ref, trail_fast):
        assert a == pytest.approx(b, abs=1e-12)
