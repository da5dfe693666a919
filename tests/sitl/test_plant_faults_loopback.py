"""Injected link and estimate faults in a running plant (in-process, loopback)."""

from __future__ import annotations

import pytest

from sitl_plant.faults import LinkFault, SensorFault
from mavtest.inprocess import InProcessPlant

pytestmark = pytest.mark.sitl


def attitude_stamps(faults, seed: int = 0) -> list[int]:
    p = InProcessPlant(profile="ideal", faults=faults, seed=seed)
    p.run(3.0)
    return p.stamps("ATTITUDE")


def test_outgoing_loss_is_seeded_and_at_its_rate() -> None:
    clean = attitude_stamps([])
    lossy = attitude_stamps([LinkFault("api", dir="out", loss=0.3)])
    assert 0.22 < 1 - len(lossy) / len(clean) < 0.38
    assert set(lossy) <= set(clean)
    assert lossy == attitude_stamps([LinkFault("api", dir="out", loss=0.3)])
    assert lossy != attitude_stamps([LinkFault("api", dir="out", loss=0.3)], seed=1)


def test_outage_and_delay() -> None:
    stamps = attitude_stamps([LinkFault("api", dir="out", outage_s=(1.0, 1.0))])
    assert not [t for t in stamps if 1000 <= t < 2000] and max(stamps) > 2500
    p = InProcessPlant(profile="ideal", faults=[LinkFault("api", dir="out", delay_ms=100.0)])
    p.run(2.0)
    # The last 100 ms of states were still held when the run ended.
    assert max(p.stamps("ATTITUDE")) <= 1900


def test_position_bias_reaches_the_wire() -> None:
    p = InProcessPlant(faults=[SensorFault("bias", start_s=1.0, bias_m=(5.0, 0.0, 0.0))])
    p.run(2.0)
    xs = [(m.time_boot_ms, m.x) for m in p.messages if m.get_type() == "LOCAL_POSITION_NED"]
    before = [x for t, x in xs if t < 1000]
    after = [x for t, x in xs if t >= 1100]
    assert before and after and max(map(abs, before)) < 1.0 and min(after) > 4.0


def test_fault_counts_are_reported_per_link() -> None:
    p = InProcessPlant(profile="ideal", faults=[LinkFault("api", dir="out", loss=0.5, dup=0.2)])
    p.run(1.0)
    (counts,) = p.plant.fault_counts().values()
    assert counts["out_dropped"] > 10 and counts["out_duplicated"] > 3 and counts["in_dropped"] == 0
