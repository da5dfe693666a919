"""The batched ideal-path kernel against the plain per-run reference (mission.inprocess.fly_ideal)."""

from __future__ import annotations

import math

import pytest

from companion.control.flight import CONTROLLER_NAMES
from mission import sweep
from mission.batch import fly_ideal_batch
from mission.inprocess import fly_ideal, latency_steps
from mission.scenario import from_mapping

DOC = {
    "name": "batch-check",
    "primary_channel": "roll",
    "timing": {"warmup_s": 0.5, "duration_s": 2.5},
    "wind": {
        "z": {"kind": "sine", "amplitude": 0.5, "frequency_hz": 0.5},
        "roll": {"kind": "turbulence", "sigma": 0.3, "tau_s": 0.2},
        "pitch": {"kind": "gust", "magnitude": 0.4, "start_s": 1.0, "duration_s": 0.6, "rise_s": 0.2},
        "x": {"kind": "constant", "magnitude": 0.1},
        "yaw": {"kind": "turbulence", "sigma": 0.1, "tau_s": 0.5},
    },
    "reference": {
        "z": [{"kind": "step", "at_s": 0.0, "value": 1.0}],
        "roll": [{"kind": "step", "at_s": 1.0, "value": 0.2}],
        "pitch": [{"kind": "sine", "at_s": 0.5, "amplitude": 0.1, "frequency_hz": 1.0}],
        "yaw": [{"kind": "ramp", "at_s": 0.8, "value": 0.2, "duration_s": 1.0}],
    },
}
VARY = {
    "mass_kg": "uniform(-0.3, 0.3)",
    "ixx_kg_m2": "uniform(-0.3, 0.3)",
    "izz_kg_m2": "normal(0, 0.1)",
    "wind.amplitude": "uniform(0, 1)",
    "wind.sigma": "loguniform(0.05, 0.5)",
    "timing.control_rate_hz": "choice(200, 250, 500)",
    "control.latency_s": "choice(0, 0.001, 0.002)",
}


def _draws(n: int) -> list[tuple]:
    base = from_mapping({**DOC, "sweep": {"vary": VARY}}, "batch-check.toml")
    spec = sweep.spec_from(base, draws=n, seed=3)
    return [sweep.draw_scenario(base, spec, k) for k in range(n)]


def _close(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_batched_metrics_match_the_per_run_reference(controller: str) -> None:
    draws = _draws(3)
    batch = fly_ideal_batch([d[0] for d in draws], controller, [d[2] for d in draws])
    for (scenario, params, latency), got in zip(draws, batch):
        want = fly_ideal(scenario, controller, latency).metrics_truth
        for ch in ("z", "roll"):
            for name, value in want[ch]._asdict().items():
                assert _close(getattr(got[ch], name), value), (controller, params, ch, name)


def test_a_draw_flies_the_same_alone_and_in_a_batch() -> None:
    draws = _draws(3)
    together = fly_ideal_batch([d[0] for d in draws], "itsmc3", [d[2] for d in draws])
    alone = fly_ideal_batch([draws[2][0]], "itsmc3", [draws[2][2]])
    assert together[2] == alone[0]


def test_latency_is_bounded_by_one_control_period() -> None:
    scenario = from_mapping(DOC, "batch-check.toml")
    assert latency_steps(scenario.timing, 0.004) == 4
    with pytest.raises(ValueError, match="one control period"):
        latency_steps(scenario.timing, 0.005)
    with pytest.raises(ValueError, match="control latency"):
        fly_ideal(scenario, "pid", -0.001)


def test_a_batch_rejects_draws_of_different_scenarios() -> None:
    a = from_mapping(DOC, "a.toml")
    b = from_mapping({**DOC, "timing": {"warmup_s": 0.0, "duration_s": 2.5}}, "b.toml")
    with pytest.raises(ValueError, match="share the window"):
        fly_ideal_batch([a, b], "smc")
