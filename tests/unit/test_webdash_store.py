"""The dashboard page's store: rows per vehicle, what a page gets next, link health, downloads."""

from __future__ import annotations

import io
import json

import pytest
from mcap.reader import make_reader

from mavwire.schema import CHANNEL_FIELDS, STATE_FIELDS
from mission.intake import Admitted
from mission.webdash import STEP_COLUMNS, LiveStore, csv_bytes, mcap_bytes


def step(seq: int, t_ms: int, z: float = 1.0) -> dict:
    state = {**{name: 0.0 for name in STATE_FIELDS}, "z_m": z, "roll_rad": 0.1}
    channels = {c: {name: 0.0 for name in CHANNEL_FIELDS} for c in ("z", "roll", "pitch", "yaw")}
    channels["z"].update(s=0.5, xi=0.25)
    channels["roll"].update(s=-1.0, xi=2.0)
    channels["pitch"]["s"] = None  # a non-finite value, sent as null
    return {"seq": seq, "t_boot_ms": t_ms, "t_mission_s": None, "phase": "mission", "state": state,
            "ref": {"z": [2.0, 0, 0], "roll": [0.2, 0, 0], "pitch": [0, 0, 0], "yaw": [0, 0, 0]},
            "u": [6.0, 0.1, 0.2, 0.3], "channels": channels, "setpoint": None,
            "timing": {"dt_s": 0.004, "latency_us": 100.0}}


def feed(store: LiveStore, sysid: int, topic: str, obj: dict, rx_ms: float) -> None:
    key = f"uav/{sysid}/{topic}"
    store.add(Admitted(key, sysid, topic, obj, "zid"), json.dumps(obj).encode(), int(rx_ms * 1e6))


def test_rows_hold_the_sample_and_pages_get_only_what_is_new():
    store = LiveStore(keep_s=10.0)
    for k in range(100):
        feed(store, 1, "companion/step", step(k, 1000 + 4 * k, z=0.01 * k), 1e6 + 4 * k)
    rows, have = store.rows_since(1, 0, 30.0)
    assert have == 100 and len(rows) == 100
    last = dict(zip(STEP_COLUMNS, rows[-1]))
    assert (last["seq"], last["t_s"], last["z_m"], last["z_ref_m"], last["roll_ref_rad"]) == (99, 1.396, 0.99, 2.0, 0.2)
    assert (last["u4_n_m"], last["s_z"], last["xi_roll"]) == (0.3, 0.5, 2.0)
    assert last["s_pitch"] != last["s_pitch"]  # null: NaN
    feed(store, 1, "companion/step", step(100, 1400), 1e6 + 400)
    rows, have = store.rows_since(1, have, 30.0)
    assert have == 101 and [r[0] for r in rows] == [100.0]
    assert store.rows_since(1, have, 30.0) == ([], 101)
    assert [r[0] for r in store.rows_since(1, 0, 0.1)[0]] == [75.0 + i for i in range(26)]  # the last 0.1 s only


def test_history_is_trimmed_to_keep_s_and_a_new_run_starts_afresh():
    store = LiveStore(keep_s=1.0)
    for k in range(500):
        feed(store, 1, "companion/step", step(k, 4 * k), 4.0 * k)
    assert store.window(1, 100.0)[0][1] == pytest.approx(0.996)
    feed(store, 1, "companion/step", step(0, 0), 5000.0)  # plant time back at 0: another run
    assert [r[0] for r in store.window(1, 100.0)] == [0.0]


def test_health_counts_rates_drops_gaps_and_replaced_ticks():
    store = LiveStore()
    seqs = [s for s in range(500) if s not in range(200, 210)]
    for s in seqs:
        feed(store, 3, "companion/step", step(s, 4 * s), 10_000.0 + 4 * s)
        feed(store, 3, "plant/truth", {"seq": s, "t_boot_ms": 4 * s}, 10_000.0 + 4 * s)
    feed(store, 3, "companion/event", {"seq": 0, "t_boot_ms": 100, "kind": "safety",
                                       "detail": "stale: hover command sent", "count": 3}, 12_000.0)
    feed(store, 3, "companion/event", {"seq": 1, "t_boot_ms": 2000, "kind": "mission_end", "detail": "",
                                       "replaced": {"stale": 4, "gap": 1}}, 12_000.0)
    (h,) = store.health(now_ms=12_000.0)
    assert h["sysid"] == 3 and h["steps"] == 490 and h["missing"] == 10
    assert h["step_hz"] == pytest.approx(490 / 2.0) and h["truth_hz"] == pytest.approx(490 / 2.0)
    assert h["max_gap_ms"] == pytest.approx(44.0)
    assert (h["replaced_live"], h["replaced_final"]) == (3, 5)
    assert [e["kind"] for e in store.events(3)] == ["safety", "mission_end"]
    feed(store, 3, "companion/event", {"seq": 1, "t_boot_ms": 2000, "kind": "mission_end"}, 12_001.0)
    assert len(store.events(3)) == 2  # the history's copy of an event already seen


def test_downloads_hold_the_window_as_csv_and_mcap():
    store = LiveStore()
    for k in range(50):
        feed(store, 2, "companion/step", step(k, 1000 + 4 * k), 1e6 + 4 * k)
    feed(store, 2, "companion/event", {"seq": 0, "t_boot_ms": 1100, "kind": "mode", "detail": "OFFBOARD"}, 1e6 + 200)
    rows = store.window(2, 0.04, until_s=1.1)
    lines = csv_bytes(rows).decode().splitlines()
    assert lines[0] == ",".join(STEP_COLUMNS)
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(15, 26))
    assert lines[1].split(",")[STEP_COLUMNS.index("s_pitch")] == ""  # NaN as an empty field
    data = mcap_bytes(store.raw_window(2, 0.04, until_s=1.1))
    topics = [c.topic for _, c, _ in make_reader(io.BytesIO(data)).iter_messages()]
    assert topics.count("/uav/2/companion/step") == 11 and "/uav/2/companion/event" in topics


def test_a_store_needs_a_positive_span():
    with pytest.raises(ValueError, match="keep_s must be > 0"):
        LiveStore(keep_s=0.0)
