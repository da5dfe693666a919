"""The compiled physics step (kernel.rk4_step) gives exactly the floats of the Python reference."""

from __future__ import annotations

import random

import numpy as np
import pytest

from mission.inprocess import fly_ideal
from mission.scenario import find
from sitl_plant import dynamics as dyn
from sitl_plant import kernel
from sitl_plant.airframe import QuadParams
from sitl_plant.vehicle import Vehicle

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not importable")


def _random_state(rng: random.Random) -> list[float]:
    x = [rng.uniform(-5.0, 5.0) for _ in range(dyn.STATE_SIZE)]
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = sum(v * v for v in q) ** 0.5
    x[dyn.QW:dyn.QZ + 1] = [v / n for v in q]
    x[dyn.W1:dyn.W4 + 1] = [rng.uniform(0.0, 900.0) for _ in range(4)]
    return x


@pytest.mark.parametrize("applied", [False, True])
def test_one_step_is_the_references_to_the_last_bit(applied):
    rng = random.Random(7)
    p = QuadParams()
    for _ in range(300):
        x = _random_state(rng)
        u = [rng.uniform(0.0, 900.0) for _ in range(4)] if not applied else [rng.uniform(0.0, 15.0)] + [
            rng.uniform(-0.3, 0.3) for _ in range(3)]
        eff = (1.0, 1.0, 1.0, 1.0) if applied else tuple(rng.uniform(0.5, 1.0) for _ in range(4))
        wind = tuple(tuple(rng.uniform(-1.0, 1.0) for _ in range(6)) for _ in range(3))
        h = rng.choice((1e-3, 2e-3, 5e-4))
        ref = dyn.rk4_step(x, u, p, h, *wind, wrench=u if applied else None, efficiency=eff)
        xn = np.empty(dyn.STATE_SIZE)
        kernel.rk4_step(np.array(x), np.array(u), applied, kernel.physics_params(p, eff), h, np.array(wind), xn)
        assert xn.tolist() == ref  # exactly: the same operations in the same order


def test_the_vehicle_steps_through_the_compiled_step_with_the_references_results(monkeypatch):
    def steps(compiled: bool) -> list[float]:
        monkeypatch.setattr(kernel, "AVAILABLE", compiled)
        v = Vehicle(QuadParams(), state=dyn.initial_state((0.0, 0.0, 2.0), (0.1, -0.05, 0.3), 450.0))
        for k in range(200):
            v.step((470.0 + k, 460.0, 455.0 - k, 450.0))
            v.rotor_efficiency = (1.0, 0.8, 1.0, 1.0) if k == 100 else v.rotor_efficiency
        for _ in range(50):
            v.step_wrench((7.0, 0.01, -0.02, 0.001))
        return v.x

    assert steps(True) == steps(False)


def test_an_ideal_run_flies_the_same_with_the_compiled_step(monkeypatch):
    scenario = find("paper-roll-step")
    monkeypatch.setattr(kernel, "AVAILABLE", False)
    reference = fly_ideal(scenario, "itsmc3")
    monkeypatch.setattr(kernel, "AVAILABLE", True)
    fast = fly_ideal(scenario, "itsmc3")
    assert fast.trace.x == reference.trace.x and fast.trace.u == reference.trace.u
    assert repr(fast.metrics_estimate) == repr(reference.metrics_estimate)
