"""Every message the plant builds packs, whatever the state: integer fields are clamped."""

from __future__ import annotations

import numpy as np
import pytest

from mavwire.codec import Encoder
from sitl_plant import dynamics as dyn
from sitl_plant.autopilot import Autopilot
from sitl_plant.estimator import Estimator
from sitl_plant.messages import STREAMS, MessageFactory
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle


def factory(velocity_m_s: float, height_m: float) -> MessageFactory:
    params = ParamTable()
    vehicle = Vehicle(params.vehicle(), dt_s=1e-3)
    vehicle.x[dyn.Z] = height_m
    vehicle.x[dyn.VX] = vehicle.x[dyn.VY] = vehicle.x[dyn.VZ] = velocity_m_s
    for w in (dyn.W1, dyn.W2, dyn.W3, dyn.W4):
        vehicle.x[w] = 1e6
    return MessageFactory(Autopilot(params, vehicle), 1, lambda: (10**6, 10**6, 0, 0, 0))


@pytest.mark.parametrize("velocity_m_s, height_m", [(1e4, 1e6), (-1e4, -50.0), (float("nan"), 3.0)])
@pytest.mark.parametrize("estimate", [False, True])
def test_every_stream_packs_at_extreme_states(velocity_m_s, height_m, estimate):
    f = factory(velocity_m_s, height_m)
    if estimate:
        v = f.ap.vehicle
        est = Estimator(np.random.default_rng(0))
        f.att = est.attitude(0, v.euler_rad, v.rates_rad_s)
        f.pos = est.position(0, v.position_m, v.velocity_m_s, landed=False)
    enc = Encoder(1, 1, saturate=True)  # as the plant packs
    for mid in STREAMS:
        frame = enc.pack(f.build(mid))
        assert len(frame) > 12, STREAMS[mid]


def test_fast_flight_is_clamped_not_wrapped():
    f = factory(1e4, 10.0)
    gpi, hud, gps = f.build(33), f.build(74), f.gps_raw_int()
    assert gpi.vx == 32767 and gpi.vy == -32768 and gpi.vz == -32768  # NED: y and z flip the paper frame's
    assert gps.vel == 65535
    assert hud.groundspeed > 1e4
