"""The compiled wind samples are the reference's (Vehicle._wind_sample), float for float."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant import kernel
from sitl_plant.airframe import QuadParams
from sitl_plant.autopilot import AttitudeTarget, Autopilot
from sitl_plant.disturbance import Constant, Sine, StepGust, Sum, Turbulence, Wind, paper_wind
from sitl_plant.parameters import ParamTable
from sitl_plant.vehicle import Vehicle

pytestmark = pytest.mark.skipif(kernel.wind_samples is None, reason="numba is not importable")


def _random_model(rng: np.random.Generator) -> Constant | Sine | StepGust:
    kind = rng.integers(3)
    if kind == 0:
        return Constant(float(rng.choice([0.0, -0.0, rng.normal()])))
    if kind == 1:
        return Sine(float(rng.normal()), float(rng.uniform(0.0, 5.0)), float(rng.uniform(-4.0, 4.0)),
                    float(rng.choice([0.0, -0.0, rng.normal()])))
    duration = float(rng.uniform(0.001, 0.5))
    rise = float(rng.choice([0.0, rng.uniform(0.0, duration / 2.0)]))
    return StepGust(float(rng.normal()), float(rng.uniform(0.0, 0.3)), duration, rise)


def _random_wind(rng: np.random.Generator) -> Wind:
    axes = {}
    for axis in rng.permutation(["x", "y", "z", "roll", "pitch", "yaw"])[: rng.integers(1, 7)]:
        n = int(rng.integers(1, 4))
        models = [_random_model(rng) for _ in range(n)]
        axes[str(axis)] = models[0] if n == 1 else Sum(models)
    return Wind(axes)


def _reference(v: Vehicle, n: int) -> np.ndarray:
    return np.array([v._wind_sample(v.steps + j) for j in range(n)], dtype=float)


@pytest.mark.parametrize("seed", range(40))
def test_samples_equal_the_reference_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    wind = _random_wind(rng)
    assert wind.terms() is not None
    dt = float(rng.choice([1e-3, 2.5e-3, 4e-3]))
    v = Vehicle(QuadParams(), wind, dt_s=dt, wind_start_s=float(rng.choice([0.0, 0.05, 0.4])))
    for _ in range(60):
        n = int(rng.integers(1, 9))
        got = v.wind_samples(n)
        want = _reference(v, n)
        assert got.shape == want.shape == (n, 3, 6)
        assert np.array_equal(got, want), f"step {v.steps}: {got - want}"
        assert np.array_equal(np.signbit(got), np.signbit(want))  # -0.0 stays -0.0, 0.0 stays 0.0
        v.steps += int(rng.integers(0, n + 1))  # as commit_steps moves on by the steps a kernel ran


def test_the_paper_wind_over_a_flight_is_the_reference_one():
    v = Vehicle(QuadParams(), paper_wind(), wind_start_s=0.0)
    for k in range(0, 20_000, 4):
        v.steps = k
        assert np.array_equal(v.wind_samples(4), _reference(v, 4))


def test_a_wind_that_is_not_a_function_of_time_has_no_terms():
    turbulent = Wind({"z": Sum([Sine(0.5, 0.5), Turbulence(0.1, 0.3, np.random.default_rng(0))])})
    assert turbulent.terms() is None
    assert Wind({"z": Sum([Sum([Constant(1.0)])])}).terms() is None  # nested sums: the reference path


def _fly(wind: Wind) -> list[list[float]]:
    table = ParamTable({})
    ap = Autopilot(table, Vehicle(table.vehicle(), wind, dt_s=1e-3))
    v = ap.vehicle
    hover = table["MPC_THR_HOVER"]

    def setpoint(thrust: float) -> None:
        assert ap.attitude_target(AttitudeTarget(128, (1.0, 0.0, 0.0, 0.0), (0.1, -0.05, 0.02), thrust), v.t_s)

    setpoint(0.0)
    assert ap.set_mode(1, 6, 0, v.t_s).result == 0
    assert ap.arm_disarm(1, 0, v.t_s).result == 0
    states = []
    while v.t_s < 3.0:
        setpoint(hover * (1.3 if v.position_m[2] < 1.0 else 1.0))
        ap.advance(4)
        states.append(list(v.x))
    return states


@pytest.mark.parametrize("wind", [paper_wind(), Wind({"z": Sum([Sine(0.5, 0.5), StepGust(1.0, 1.0, 0.5, 0.1)]),
                                                      "yaw": Constant(-0.2)})], ids=["paper", "sum"])
def test_a_flight_on_compiled_wind_is_the_flight_on_the_reference(wind, monkeypatch):
    compiled = _fly(wind)
    monkeypatch.setattr(kernel, "wind_samples", None)
    reference = _fly(wind)
    assert len(compiled) == len(reference) > 500
    assert all(a == b for a, b in zip(compiled, reference))
    assert not all(math.isclose(compiled[0][i], compiled[-1][i]) for i in range(3))  # it flew


def _steps_on_wrench(wind: Wind) -> list[list[float]]:
    v = Vehicle(QuadParams(), wind, wind_start_s=0.01)
    weight = v.params.mass_kg * v.params.gravity_m_s2
    states = []
    for k in range(3000):  # on the ground, a climb, a roll torque, and back down to the ground
        thrust = weight * (0.9 if k < 200 else 1.2 if k < 1500 else 0.7)
        v.step_wrench((thrust, 0.002 if 500 <= k < 700 else 0.0, 0.0, 0.0))
        states.append(list(v.x))
    return states


@pytest.mark.parametrize("wind", [paper_wind(), Wind({"z": Sum([Constant(-0.3), StepGust(2.0, 0.5, 1.0, 0.2)])})],
                         ids=["paper", "sum"])
def test_single_steps_on_compiled_wind_are_the_reference_ones(wind, monkeypatch):
    compiled = _steps_on_wrench(wind)
    monkeypatch.setattr(kernel, "wind_samples", None)
    reference = _steps_on_wrench(wind)
    assert compiled == reference
    assert max(s[2] for s in compiled) > 0.1  # it left the ground
