"""Link faults set at run time by PARAM_SET: SIM_FLT_DUP, SIM_FLT_REORDER, SIM_FLT_JITTER
(next to SIM_FLT_LOSS and SIM_FLT_DELAY), their ranges, and the lockstep rule for the API link."""

from __future__ import annotations

import logging

import pytest

from mavwire.codec import Encoder, mavlink
from mavwire.link import Endpoint
from sitl_plant.parameters import REAL32
from sitl_plant.server import Plant, PlantConfig


def endpoint() -> Endpoint:
    return Endpoint("udpin", "udpin:127.0.0.1:0", "127.0.0.1", 0)


def make_plant(links: int = 1, **config) -> Plant:
    config.setdefault("profile", "ideal")
    return Plant(PlantConfig(endpoints=[endpoint() for _ in range(links)], **config))


def set_param(plant: Plant, name: str, value: float) -> None:
    """A PARAM_SET of ``name`` as it arrives on the API link."""
    frame = Encoder(42, 190).pack(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, REAL32))
    lk = plant.links[0]
    for m in lk.decoder.decode(frame):
        plant._handle(lk, m)


def through(plant: Plant, link: int, n: int, step_ms: float = 4.0) -> list[tuple[float, bytes]]:
    """Send ``n`` datagrams out of ``link`` one each ``step_ms`` of simulated time, then wait a
    while: (release time [ms], datagram) of every one of them that came out (the plant's own
    datagrams, such as the echo of a PARAM_SET, left aside)."""
    faults = plant.links[link].faults
    assert faults is not None
    out = []
    for k in range(n + 2600):
        now = k * step_ms
        got = faults.outbound(bytes([k % 256, k // 256]), now) if k < n else faults.release_outbound(now)
        out += [(now, d) for d in got if len(d) == 2]
    return out


def test_duplication_reordering_and_jitter_are_set_at_run_time_and_cleared_again() -> None:
    plant = make_plant(seed=3)
    try:
        set_param(plant, "SIM_FLT_DUP", 1.0)
        assert plant.params["SIM_FLT_DUP"] == 1.0
        out = [d for _, d in through(plant, 0, 10)]
        assert out == [bytes([k, 0]) for k in range(10) for _ in range(2)]  # each one twice, in order

        set_param(plant, "SIM_FLT_DUP", 0.0)
        set_param(plant, "SIM_FLT_REORDER", 1.0)
        out = [d for _, d in through(plant, 0, 7)]
        # Every one held until the next has gone: the first swaps with the echo of the PARAM_SET
        # (held first), then pairs swap; the last waits for a next one.
        assert out == [bytes([k, 0]) for k in (0, 2, 1, 4, 3, 6, 5)]

        set_param(plant, "SIM_FLT_REORDER", 0.0)
        set_param(plant, "SIM_FLT_JITTER", 40.0)
        delays = []
        for now, d in through(plant, 0, 200):
            delays.append(now - 4.0 * (d[0] + 256 * d[1]))
        assert len(delays) == 200 and 0.0 <= min(delays) and max(delays) <= 40.0 + 4.0
        assert max(delays) > 30.0 and len(set(delays)) > 5  # spread over the window, not one fixed delay

        set_param(plant, "SIM_FLT_JITTER", 0.0)
        assert [d for _, d in through(plant, 0, 5)] == [bytes([k, 0]) for k in range(5)]
    finally:
        plant.close()


def test_run_time_link_faults_draw_from_the_seed() -> None:
    def run(seed: int) -> list[tuple[float, bytes]]:
        plant = make_plant(seed=seed)
        try:
            for name, value in (("SIM_FLT_DUP", 0.3), ("SIM_FLT_REORDER", 0.2), ("SIM_FLT_JITTER", 10.0)):
                set_param(plant, name, value)
            return through(plant, 0, 300)
        finally:
            plant.close()

    first = run(7)
    assert first == run(7) and first != run(8)
    counts = {d: sum(1 for _, x in first if x == d) for _, d in first}
    assert 50 < sum(1 for c in counts.values() if c == 2) < 130  # about 30 % of 300 duplicated


@pytest.mark.parametrize("name, value", [("SIM_FLT_DUP", 1.5), ("SIM_FLT_REORDER", -0.1),
                                         ("SIM_FLT_JITTER", 20000.0)])
def test_a_value_out_of_range_is_refused_and_the_old_one_kept(name: str, value: float, caplog) -> None:
    plant = make_plant()
    try:
        set_param(plant, name, value)
        assert plant.params[name] == 0.0 and plant.stats.invalid == 1
        assert f"PARAM_SET refused: {name}" in caplog.text
        assert plant.links[0].faults is None  # nothing was switched on
    finally:
        plant.close()


def test_in_lockstep_the_api_link_takes_duplication_but_not_jitter_or_reordering(caplog) -> None:
    plant = make_plant(links=2, clock="lockstep")
    try:
        with caplog.at_level(logging.WARNING, logger="sitl_plant.server"):
            for name, value in (("SIM_FLT_DUP", 1.0), ("SIM_FLT_JITTER", 50.0), ("SIM_FLT_REORDER", 1.0)):
                set_param(plant, name, value)
        assert "SIM_FLT_JITTER applies to the GCS links only" in caplog.text
        assert "SIM_FLT_REORDER applies to the GCS links only" in caplog.text
        api = through(plant, 0, 4)
        assert api == [(4.0 * k, bytes([k, 0])) for k in range(4) for _ in range(2)]  # twice, at once, in order
        gcs = through(plant, 1, 8)  # the GCS link: held (jitter) and swapped
        assert any(now > 4.0 * d[0] for now, d in gcs) and [d for _, d in gcs] != sorted(d for _, d in gcs)
    finally:
        plant.close()


@pytest.mark.sitl_plant(profile="ideal", clock="realtime")
def test_mavtest_set_fault_duplicates_the_plants_stream_and_refuses_out_of_range_values(sitl_plant) -> None:
    sitl_plant.stream_attitude(250.0)
    sitl_plant.api.wait("ATTITUDE")
    with pytest.raises(ValueError, match=r"SIM_FLT_DUP: 2.0 is outside \[0, 1\]"):
        sitl_plant.set_fault(loss=0.5, dup=2.0)
    assert sitl_plant.set_param("SIM_FLT_LOSS", 0.0) == 0.0  # nothing of the refused call was sent
    sitl_plant.set_fault(dup=1.0, jitter_ms=2.0, reorder=0.1)
    stamps: list[int] = []
    while len(stamps) < 200:
        stamps += [m.time_boot_ms for m in sitl_plant.api.recv(1.0) if m.get_type() == "ATTITUDE"]
    twice = {t for t in stamps if stamps.count(t) == 2}
    assert len(twice) > 80  # every ATTITUDE twice (one at either end of the window may be cut)
    sitl_plant.set_fault(dup=0.0, jitter_ms=0.0, reorder=0.0)
