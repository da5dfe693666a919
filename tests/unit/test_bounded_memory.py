"""What a long flight accumulates stays bounded: the companion's latency statistics and the
analysis's events (the soak: 900,000 steps and 9,400 events an hour)."""

from __future__ import annotations

import json
import math
import random
import tracemalloc

import pytest

from companion.loop import LATENCY_RELATIVE_ACCURACY, LatencyStats
from mavwire import schema
from mission.analysis import MAX_EVENTS, Analysis


def test_latency_percentiles_are_within_the_sketchs_accuracy_and_the_maximum_exact():
    rng = random.Random(4)
    xs = [rng.lognormvariate(5.8, 0.6) for _ in range(20_000)]
    stats = LatencyStats()
    for x in xs:
        stats.add(x)
    p = stats.percentiles()
    ordered = sorted(xs)
    for name, q in (("p50", 0.5), ("p90", 0.9), ("p99", 0.99)):
        exact = ordered[int(q * (len(xs) - 1))]
        assert p[name] == pytest.approx(exact, rel=2 * LATENCY_RELATIVE_ACCURACY + 1e-3)
    assert p["max"] == max(xs) and stats.count == len(xs)
    assert all(math.isnan(v) for v in LatencyStats().percentiles().values())


def test_latency_statistics_do_not_grow_with_the_steps():
    rng = random.Random(5)
    stats = LatencyStats()
    for _ in range(20_000):
        stats.add(rng.lognormvariate(5.8, 0.6))
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(200_000):
            stats.add(rng.lognormvariate(5.8, 0.6))
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 50_000  # a list of them grew by 32 bytes a step: 6.4 MB here


def test_the_analysis_keeps_only_the_run_events_and_counts_the_others():
    a = Analysis(1)
    key = schema.event_key(1)
    n = MAX_EVENTS + 500  # more than it could keep: a long flight's saturation events
    for seq in range(n):
        ev = {"seq": seq, "t_boot_ms": 1000 + seq, "kind": "saturation", "detail": "yaw", "last_step_seq": None}
        a.feed(key, json.dumps(ev).encode())
    end = {"seq": n, "t_boot_ms": 1000 + n, "kind": "mission_end", "detail": "done", "last_step_seq": None,
           "steps": 0, "ticks": 0, "replaced": {}, "replaced_share": 0.0}
    a.feed(key, json.dumps(end).encode())
    doc = a.document(final=True)
    assert len(a._events) == 1 and a.end.last_step_seq is None and a.end._end_at is not None
    assert doc["samples"]["event"] == n + 1 and doc["gaps"]["event"]["missing"] == 0
    assert doc["refused"]["too_large"] == 0
