"""The streaming metrics equal the batch ones of mission.metrics / mission.trace (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission import metrics
from mission.streaming import ChannelStream, Sample, TraceWindow
from mission.trace import Trace


def _trace(rng: np.random.Generator, n: int, t0: float, nan_at: int | None = None) -> Trace:
    gaps = rng.choice([0.004, 0.008, 0.012, 0.016], size=n, p=[0.84, 0.14, 0.014, 0.006])
    t = t0 + np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    tr = Trace()
    energy = 0.0
    step_ref = rng.random() < 0.5
    for k, tk in enumerate(t):
        z = 3.0 * (1.0 - math.exp(-tk)) + 0.02 * rng.standard_normal()
        roll = 0.2 * math.sin(tk) + 0.01 * rng.standard_normal()
        if nan_at is not None and k == nan_at:
            z = math.nan
        r = {"z": 3.0, "roll": 0.0 if step_ref else 0.2 * math.sin(tk + 0.1), "pitch": 0.0, "yaw": 0.0}
        tr.append(float(tk), {"z": z, "roll": roll, "pitch": 0.0, "yaw": 0.0}, r,
                  (6.0 + rng.standard_normal(), 0.1 * rng.standard_normal(), 0.0, 0.0), energy)
        energy += 0.4 + 0.01 * rng.random()
    return tr


def _streamed(tr: Trace, start_s: float, end_s: float, end_energy: float | None = None):
    w = TraceWindow(start_s, end_s)
    for k, t in enumerate(tr.t):
        w.add(Sample(t, {c: tr.x[c][k] for c in tr.x}, {c: tr.r[c][k] for c in tr.r}, tr.u[k],
                     tr.rotor_energy_j[k], k, k))
    return w.metrics(end_energy)


def _close(a: metrics.Metrics, b: metrics.Metrics) -> None:
    for name, x, y in zip(metrics.METRIC_NAMES, a, b):
        if x is None or y is None or (isinstance(x, float) and math.isnan(x)):
            assert (x is None and y is None) or (math.isnan(x) and math.isnan(y)), (name, x, y)
        else:
            assert x == pytest.approx(y, rel=1e-9, abs=1e-9), (name, x, y)


@pytest.mark.parametrize("seed", range(12))
def test_streamed_window_metrics_equal_the_batch_ones(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 3000))
    tr = _trace(rng, n, t0=float(rng.uniform(-0.5, 0.5)), nan_at=int(rng.integers(n)) if seed % 5 == 4 else None)
    span = tr.t[-1] - tr.t[0]
    start = tr.t[0] + float(rng.uniform(-0.1, 0.5)) * span
    end = start + float(rng.uniform(0.05, 0.8)) * span  # may run past the data: a flight that stopped
    end_energy = 1234.5 if seed % 2 else None
    try:
        batch = tr.metrics(start, end, end_energy)
    except metrics.MetricsError as exc:
        with pytest.raises(metrics.MetricsError, match=str(exc).split(" holds")[0].replace("[", r"\[")):
            _streamed(tr, start, end, end_energy)
        return
    got = _streamed(tr, start, end, end_energy)
    for c in batch:
        _close(got[c], batch[c])


def test_a_paper_like_window_is_the_same_floats():
    rng = np.random.default_rng(7)
    tr = _trace(rng, 5000, 0.0)
    batch, got = tr.metrics(2.0, 12.0), _streamed(tr, 2.0, 12.0)
    assert {c: m.as_dict() for c, m in got.items()} == {c: m.as_dict() for c, m in batch.items()}


def test_the_settling_candidates_stay_few_on_a_long_steady_flight():
    rng = np.random.default_rng(1)
    ch = ChannelStream(end_s=600.0)
    at_60_s = 0
    for k in range(150_000):  # 600 s at 250 Hz: a step response, then noise around the reference
        t = k * 0.004
        ch.add(t, 2.0 * (1.0 - math.exp(-2.0 * t)) + 0.002 * rng.standard_normal(), 2.0, 6.0)
        if k == 15_000:
            at_60_s = len(ch._outside)
    # Candidates are the transient's falling |e| above the band: they do not grow with the flight.
    assert 0 < len(ch._outside) <= at_60_s < 1000
    m = ch.result()
    assert m.settling_time_s is not None and m.settling_time_s < 5.0
