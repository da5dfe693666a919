"""Fault injection logic: the grammar, link faults on the simulated clock, estimate faults."""

from __future__ import annotations

import math

import pytest

from sitl_plant.estimator import PositionEstimate
from sitl_plant.faults import (
    FaultError,
    LinkFault,
    LinkFaults,
    RotorFault,
    SensorFault,
    SensorFaults,
    faults_of_link,
    parse_fault,
)


def test_grammar() -> None:
    f = parse_fault("link=api,loss=0.3,delay_ms=20,jitter_ms=5,outage=10:2.5,seed=7,dir=out")
    assert f == LinkFault("api", "out", 0.3, 0.0, 0.0, 20.0, 5.0, (10.0, 2.5), 7)
    s = parse_fault("sensor=position,mode=bias,bias_m=1:0:-0.5,start_s=3")
    assert s == SensorFault("bias", 3.0, math.inf, (1.0, 0.0, -0.5), 0.0, None)


@pytest.mark.parametrize("spec,message", [
    ("loss=0.3", "must start with link="),
    ("link=api,loss=1.5", r"loss must be in \[0, 1\]"),
    ("link=api,loss=abc", "loss needs a number"),
    ("link=api,lose=0.1", "unknown key 'lose'"),
    ("link=radio", "link must be api, gcs, all or a link index"),
    ("link=api,outage=5", "outage must be START_S:DURATION_S"),
    ("link=api,dir=up", "dir must be in, out or both"),
    ("sensor=gps", "the only sensor is position"),
    ("sensor=position,mode=stuck", "mode must be frozen, bias or noise"),
    ("sensor=position,bias_m=1:2", "bias_m must be X:Y:Z"),
    ("link=api,loss=0.1,loss=0.2", "loss given twice"),
    ("link=api,seed=-1", "seed needs a non-negative integer"),
])
def test_grammar_errors_name_the_problem(spec: str, message: str) -> None:
    with pytest.raises(FaultError, match=message):
        parse_fault(spec)


def test_faults_of_link() -> None:
    fs = [LinkFault("api"), LinkFault("gcs"), LinkFault("all"), LinkFault("2")]
    assert faults_of_link(fs, 0) == [fs[0], fs[2]]
    assert faults_of_link(fs, 2) == [fs[1], fs[2], fs[3]]


def run(faults: list[LinkFault], n: int = 2000, seed: int = 0) -> list[tuple[float, bytes]]:
    lf = LinkFaults(faults, seed, 0)
    out = []
    for k in range(n):
        now = float(k)
        out += [(now, d) for d in lf.outbound(k.to_bytes(4, "little"), now)]
    out += [(math.inf, d) for d in lf.release_outbound(math.inf)]
    return out


def test_loss_rate_and_determinism() -> None:
    a = run([LinkFault("api", loss=0.3)])
    assert 0.27 < 1 - len(a) / 2000 < 0.33
    assert a == run([LinkFault("api", loss=0.3)])
    assert a != run([LinkFault("api", loss=0.3)], seed=1)


def test_delay_jitter_duplication_reordering_outage() -> None:
    delayed = run([LinkFault("api", delay_ms=10.0)], n=50)
    assert all(t - int.from_bytes(d, "little") == 10.0 for t, d in delayed[:-1] if math.isfinite(t))
    dup = run([LinkFault("api", dup=0.5)])
    assert 900 < len(dup) - 2000 < 1100
    reordered = [int.from_bytes(d, "little") for _, d in run([LinkFault("api", reorder=0.2)])]
    # Each reordered datagram swaps with the next (the very last may still be waiting for one).
    assert len(set(range(2000)) - set(reordered)) <= 1 and len(reordered) == len(set(reordered))
    assert reordered != sorted(reordered)
    out = run([LinkFault("api", outage_s=(0.5, 0.5))])
    sent = {int.from_bytes(d, "little") for _, d in out}
    assert not sent & set(range(500, 1000)) and set(range(500)) <= sent


def test_direction() -> None:
    lf = LinkFaults([LinkFault("api", dir="in", loss=1.0)], 0, 0)
    assert lf.outbound(b"x", 0.0) == [b"x"] and lf.inbound(b"x", 0.0) == []


def test_sensor_faults() -> None:
    s = SensorFaults([SensorFault("frozen", start_s=1.0, duration_s=1.0), SensorFault("bias", 3.0, bias_m=(1, 2, 3))], 0)
    samples = [PositionEstimate(t, (t / 1000.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for t in range(0, 4000, 500)]
    out = [s.apply(p) for p in samples]
    assert out[2].position_m == out[3].position_m == (0.5, 0.0, 0.0) and out[3].t_ms == 1500
    assert out[4].position_m == (2.0, 0.0, 0.0)
    assert out[6].position_m == (4.0, 2.0, 3.0)
    noisy = SensorFaults([SensorFault("noise", sigma_m=0.5)], 3)
    vals = [noisy.apply(PositionEstimate(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))).position_m[0] for t in range(2000)]
    assert 0.45 < (sum(v * v for v in vals) / len(vals)) ** 0.5 < 0.55


def test_rotor_fault_grammar() -> None:
    assert parse_fault("rotor=2,efficiency=0.7,start_s=5") == RotorFault(2, 0.7, 5.0)
    with pytest.raises(FaultError, match="rotor must be 1, 2, 3 or 4"):
        parse_fault("rotor=5,efficiency=0.5")
    with pytest.raises(FaultError, match="needs efficiency"):
        parse_fault("rotor=1")


def test_a_weak_rotor_tilts_and_weakens_the_vehicle() -> None:
    from sitl_plant import dynamics as dyn
    from sitl_plant.airframe import QuadParams
    from sitl_plant.vehicle import Vehicle

    def hover(eff):
        p = QuadParams()
        v = Vehicle(p, state=dyn.initial_state(position_m=(0.0, 0.0, 10.0)), wind_start_s=None)
        v.rotor_efficiency = eff
        w = (p.mass_kg * p.gravity_m_s2 / (4 * p.kf_n_s2)) ** 0.5
        for i in range(4):
            v.x[dyn.W1 + i] = w
        for _ in range(200):
            v.step((w, w, w, w))
        return v

    nominal, weak = hover((1.0, 1.0, 1.0, 1.0)), hover((0.7, 1.0, 1.0, 1.0))
    assert abs(nominal.position_m[2] - 10.0) < 1e-6 and max(map(abs, nominal.rates_rad_s)) < 1e-9
    assert weak.position_m[2] < 10.0 - 0.01 and max(map(abs, weak.rates_rad_s)) > 0.1
