"""The compiled estimator gives the plain Python reference's estimates to the bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_plant import kernel
from sitl_plant.estimator import PX4_SIH, ErrorModel, Estimator

pytestmark = pytest.mark.skipif(not kernel.AVAILABLE, reason="numba is not importable")

STEPS_MS = (0, 0, 1, 4, 4, 4, 4, 8, 8, 12, 16, 37, 250, 3000)
"""Time steps between two samples [ms]: repeats of the same instant, the cadences, gaps."""


def truth_samples(seed: int, n: int) -> list[tuple]:
    """``n`` samples of a random truth, each ("att", t, euler, rates) or ("pos", t, position,
    velocity, landed), the two streams on clocks of their own; landed and flying in runs;
    yaw and roll also far outside (-pi, pi)."""
    rng = np.random.default_rng(seed)
    t_att = t_pos = int(rng.integers(0, 1000))
    landed = True
    out: list[tuple] = []
    for _ in range(n):
        if rng.random() < 0.6:
            t_att += int(rng.choice(STEPS_MS))
            spread = 20.0 if rng.random() < 0.2 else 1.0
            euler = tuple((rng.standard_normal(3) * (0.3, 0.2, 2.0) * spread).tolist())
            out.append(("att", t_att, euler, tuple(rng.standard_normal(3).tolist())))
        else:
            t_pos += int(rng.choice(STEPS_MS))
            if rng.random() < 0.02:
                landed = not landed
            pos = tuple((rng.standard_normal(3) * 50.0).tolist())
            out.append(("pos", t_pos, pos, tuple((rng.standard_normal(3) * 5.0).tolist()), landed))
    return out


def replay(est: Estimator, samples: list[tuple]) -> list[tuple]:
    """Every estimate and, after it, the error properties."""
    trail = []
    for kind, t, a, b, *landed in samples:
        if kind == "att":
            e = est.attitude(t, a, b)
            trail.append((e.t_ms, e.euler_rad, e.q, e.rates_rad_s, est.attitude_error_rad()))
        else:
            p = est.position(t, a, b, landed[0])
            trail.append((p.t_ms, p.position_m, p.velocity_m_s, est.altitude_error_m, est.bias_m))
    return trail


MODELS = [PX4_SIH,
          ErrorModel(ground_offset_m=(0.3, 0.3), alt_position_noise_std_m=0.0, attitude_white_rad=0.0,
                     flight_bias_m=-0.4, bias_tau_s=0.7, tilt_corr_s=0.3, yaw_std_rad=2.0, xy_drift_corr_s=0.05)]


@pytest.mark.parametrize("model", MODELS, ids=["px4-sih", "other"])
@pytest.mark.parametrize("seed", [1, 2])
def test_compiled_and_reference_estimates_are_identical(model, seed):
    samples = truth_samples(seed, 6000)
    assert {s[-1] for s in samples if s[0] == "pos"} == {True, False}  # landed and flying
    ref = Estimator(np.random.default_rng(seed), model, compiled=False)
    fast = Estimator(np.random.default_rng(seed), model, compiled=True)
    assert ref._state is None and fast._state is not None
    assert fast.ground_offset_m == ref.ground_offset_m and fast.bias_m == ref.bias_m
    trail_ref, trail_fast = replay(ref, samples), replay(fast, samples)
    for i, (a, b) in enumerate(zip(trail_ref, trail_fast)):
        assert a == b, (i, samples[i], a, b)
    assert len(trail_fast) == len(samples)
    for trail in (trail_ref, trail_fast):  # Python numbers out, in both
        assert {type(v) for row in trail for part in row[1:] for v in (part if isinstance(part, tuple) else (part,))} \
            == {float}
    # the same draws: both generators are left in the same state
    assert fast._rng.bit_generator.state == ref._rng.bit_generator.state
    # the yaw was wrapped from far outside, negative and positive
    yaws = [row[1][2] for row, s in zip(trail_fast, samples) if s[0] == "att"]
    assert all(-math.pi <= y < math.pi for y in yaws)
    assert min(s[2][2] for s in samples if s[0] == "att") < -20.0 < 20.0 < max(s[2][2] for s in samples if s[0] == "att")


@pytest.mark.parametrize("compiled", [False, True])
def test_a_sample_older_than_the_last_is_refused_and_changes_nothing(compiled):
    est = Estimator(np.random.default_rng(8), compiled=compiled)
    twin = Estimator(np.random.default_rng(8), compiled=compiled)
    for e in (est, twin):
        e.attitude(100, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        e.position(100, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    with pytest.raises(ValueError, match="older"):
        est.attitude(96, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="older"):
        est.position(96, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert est.attitude(104, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == twin.attitude(104, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert est.position(108, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False) == \
        twin.position(108, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)


def test_the_default_follows_the_kernel_and_compiled_needs_it(monkeypatch):
    assert Estimator(np.random.default_rng(0))._state is not None
    monkeypatch.setattr(kernel, "AVAILABLE", False)
    assert Estimator(np.random.default_rng(0))._state is None
    with pytest.raises(ValueError, match="numba"):
        Estimator(np.random.default_rng(0), compiled=True)


def test_the_estimator_blocks_tile_the_array():
    cascade = 2 + 2, 2 + 3  # (a, s1, stages) of order 2 and 3
    parts = {"EST_TILT": 2 * cascade[0], "EST_TILT_WANDER": 2 * 3, "EST_YAW": 3, "EST_ATTITUDE_WHITE": 1,
             "EST_RATE_WHITE": 1, "EST_ALT": cascade[1], "EST_XY": 2 * cascade[1], "EST_ALT_WANDER": cascade[0],
             "EST_ALT_NOISE": cascade[0], "EST_BIAS": 1, "EST_GROUND_OFFSET": 1, "EST_FLIGHT_BIAS": 1, "EST_BIAS_TAU": 1}
    assert {n for n in dir(kernel) if n.startswith("EST_")} == set(parts) | {"EST_SIZE"}
    covered = sorted(i for name, n in parts.items() for i in range(getattr(kernel, name), getattr(kernel, name) + n))
    assert covered == list(range(kernel.EST_SIZE))
