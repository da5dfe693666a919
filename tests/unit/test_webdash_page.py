"""What the page makes of admitted samples of odd shape or extreme value: text, never an exception."""

from __future__ import annotations

import json
import math

from mission.intake import MAX_ABS_VALUE, Intake
from mission.webdash import LiveStore, _metrics_html, csv_bytes
from tests.unit.test_webdash_store import step


def test_metrics_of_any_admitted_shape_are_shown_escaped():
    intake = Intake("dashboard")
    docs = [
        {"sysid": 1, "final": False, "metrics_estimate": {"z": {"rms": 0.25, "<b>x</b>": "<script>1</script>"}}},
        {"sysid": 1, "final": True, "metrics_estimate": [1, 2]},
        {"sysid": 1, "final": False, "metrics_estimate": {"z": 3.0, "roll": {"rms": [1, {"a": None}]}}},
        {"sysid": 1, "final": False, "metrics_estimate": None, "reason": {"<i>": 1}},
    ]
    pages = []
    for k, doc in enumerate(docs):
        got = intake.admit("uav/1/analysis/metrics", json.dumps(doc).encode(), "zid")
        assert got is not None, k
        pages.append(_metrics_html(got.value))
    assert "<td>0.25</td>" in pages[0] and "&lt;script&gt;" in pages[0] and "<script>" not in pages[0]
    assert "&lt;b&gt;x&lt;/b&gt;" in pages[0]
    assert "none yet" in pages[1] and "none yet" in pages[3] and "<i>" not in pages[3]
    assert "<td>roll</td>" in pages[2] and "<td>z</td>" not in pages[2]


def test_the_largest_admitted_values_reach_the_plots_and_the_csv_as_they_are():
    intake, store = Intake("dashboard"), LiveStore()
    for seq, z in enumerate((MAX_ABS_VALUE, -MAX_ABS_VALUE, None, 1.0)):
        sample = step(seq, 1000 + 4 * seq)
        sample["state"]["z_m"] = z
        sample["u"] = [MAX_ABS_VALUE, -MAX_ABS_VALUE, 0.0, None]
        payload = json.dumps(sample).encode()
        got = intake.admit("uav/1/companion/step", payload, "zid")
        assert got is not None, seq
        store.add(got, payload, 1_000_000_000 + seq)
    for seq, z in enumerate((1e308, -1e308)):  # beyond the range: refused, counted, not stored
        sample = step(10 + seq, 1100 + 4 * seq)
        sample["state"]["z_m"] = z
        assert intake.admit("uav/1/companion/step", json.dumps(sample).encode(), "zid") is None
    assert intake.counts()["out_of_range"] == 2
    rows, total = store.rows_since(1, 0, 30.0)
    assert total == 4 and [r[2] for r in rows[:2]] == [MAX_ABS_VALUE, -MAX_ABS_VALUE] and math.isnan(rows[2][2])
    assert store.health(now_ms=1_000.0)[0]["steps"] == 4
    lines = csv_bytes(rows).decode().splitlines()
    assert lines[1].split(",")[2] == repr(MAX_ABS_VALUE) and lines[3].split(",")[2] == ""
