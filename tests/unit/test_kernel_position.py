"""The compiled position-controlled modes (Takeoff, Hold, Land, Return, the failsafe's descent) fly as the
plain Python reference does, bit for bit."""

import math

import numpy as np
import pytest

from sitl_plant import kernel
from sitl_plant.autopilot import AttitudeTarget, Autopilot
from sitl_plant.parameters import ParamTable
from sitl_plant.server import wind_from_params
from sitl_plant.vehicle import Vehicle

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not importable")

TICKS = 4  # physics steps per 4 ms control tick
X0 = 11  # where the vehicle state starts in a row of the trail


def fly(compiled: bool, monkeypatch, script: str, on_estimate: bool,
        efficiency=(1.0, 1.0, 1.0, 1.0)) -> tuple[list[tuple], int]:
    """Fly ``script``; returns the trail of every tick and how many steps the position kernel ran."""
    monkeypatch.setattr(kernel, "AVAILABLE", compiled)
    ran = [0]
    if compiled:
        real = kernel.position_steps

        def counted(*args):
            done = real(*args)
            ran[0] += done
            return done

        monkeypatch.setattr(kernel, "position_steps", counted)
    params = ParamTable({"SIM_WIND_AMP": 0.5, "SIM_TURB_SIG": 0.2, "SIM_TURB_AXES": 63, "MIS_TAKEOFF_ALT": 3.0,
                         "COM_OBL_RC_ACT": 0 if script != "return" else 3})
    vehicle = Vehicle(params.vehicle(), wind_from_params(params, {}, np.random.default_rng(5)), wind_start_s=None)
    vehicle.rotor_efficiency = efficiency
    ap = Autopilot(params, vehicle)
    noise = np.random.default_rng(11)
    trail = []
    for k in range(3500):  # 14 s
        t = vehicle.t_s
        if on_estimate:  # an estimate that is not the truth, new every tick
            pos, vel = vehicle.position_m, vehicle.velocity_m_s
            ap.navigation_estimate((pos[0] + 0.05, -pos[1] + 0.01 * noise.standard_normal(), -pos[2] - 0.1),
                                   (vel[0], -vel[1] + 0.01 * noise.standard_normal(), -vel[2]))
        if k == 1:
            assert ap.takeoff(t).result == 0
            assert ap.arm_disarm(1, 0, t).result == 0
        if script == "land" and k == 1200:
            assert ap.land(t).result == 0
        if script in ("failsafe", "return") and 1000 <= k < 1100:
            # OFFBOARD on body rates for 0.4 s, then the setpoints stop: offboard loss
            ap.attitude_target(AttitudeTarget(128 | 4, (1.0, 0.0, 0.0, 0.0), (0.4, 0.0, 0.0), 0.5), t)
            if k == 1000:
                assert ap.set_mode(1, 6, 0, t).result == 0
        if script == "touchdown" and k >= 1000:  # OFFBOARD body rates with too little thrust: it sinks to the ground
            ap.attitude_target(AttitudeTarget(128 | 4, (1.0, 0.0, 0.0, 0.0), (0.05, 0.0, 0.0), 0.2), t)
            if k == 1000:
                assert ap.set_mode(1, 6, 0, t).result == 0
        if script == "failsafe" and k == 2200:  # the signal returns
            ap.attitude_target(AttitudeTarget(128 | 4, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.4), t)
        ap.advance(TICKS)
        trail.append((ap.nav_state, ap.armed, ap.landed_state, ap.thrust_in_force, *ap.rates_sp_in_force,
                      *ap.q_sp_in_force, *vehicle.x, *vehicle.accel_m_s2))
    return trail, ran[0]


@pytest.mark.parametrize("script,on_estimate,efficiency", [
    ("land", False, (1.0, 1.0, 1.0, 1.0)),
    ("land", True, (1.0, 0.85, 1.0, 1.0)),
    ("failsafe", True, (1.0, 1.0, 1.0, 1.0)),
    ("failsafe", False, (1.0, 1.0, 1.0, 1.0)),
    ("return", True, (1.0, 1.0, 1.0, 1.0)),
    ("return", False, (1.0, 1.0, 1.0, 1.0)),
    ("touchdown", True, (1.0, 1.0, 1.0, 1.0)),
])
def test_compiled_position_modes_fly_as_the_reference(monkeypatch, script, on_estimate, efficiency):
    ref, _ = fly(False, monkeypatch, script, on_estimate, efficiency)
    fast, ran = fly(True, monkeypatch, script, on_estimate, efficiency)
    states = {row[0] for row in ref}
    assert "AUTO_LOITER" in states and "AUTO_TAKEOFF" in states  # it took off and held
    assert max(row[X0 + 2] for row in ref) > 2.0  # up in the air (z, paper frame)
    if script == "land":
        assert ref[-1][1] is False  # landed and disarmed
    if script == "failsafe":
        assert ref[2199][0] == "POSCTL" and ref[2200][0] == "OFFBOARD"  # descended in place until the signal returned
    if script == "return":
        assert "AUTO_RTL" in states
    if script == "touchdown":
        assert ref[-1][0] == "OFFBOARD" and ref[-1][X0 + 2] == 0.0  # on the ground in OFFBOARD
    assert ran > len(ref), "the position kernel flew less than a quarter of the flight"
    for k, (a, b) in enumerate(zip(ref, fast)):
        if a[0] == "OFFBOARD":  # the OFFBOARD kernel reports the attitude after its last step as the setpoint
            a, b = a[:7] + a[11:], b[:7] + b[11:]
        assert a == b, f"tick {k}: the compiled path differs from the reference"


def test_hypot_is_cpythons():
    rng = np.random.default_rng(2)
    a = rng.standard_normal(20000) * 10.0 ** rng.integers(-8, 4, 20000)
    b = rng.standard_normal(20000) * 10.0 ** rng.integers(-8, 4, 20000)
    hyp = kernel._hypot
    for x, y in list(zip(a.tolist(), b.tolist())) + [(0.0, 0.0), (-0.0, 3.0), (1e-310, 2e-310), (math.inf, 1.0)]:
        assert hyp(x, y) == math.hypot(x, y), (x, y)


def test_warm_up_runs_every_kernel():
    kernel.warm_up()  # the plant calls it before flying; a failure here would stop the plant at start-up
