"""MCAP recording, dashboard plots and the telemetry commands' errors (no sessions)."""

from __future__ import annotations

import io
import json

from mcap.reader import make_reader

from mission import cli
from mission.dashboard import PLOT_CHANNELS, History, plot_messages, render_png
from mission.record import McapRecorder, schema_for
from tests.unit.test_telemetry_analysis import flight

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_the_recorder_writes_one_typed_channel_per_key_readable_by_mcap():
    msgs, _, _ = flight(n=50)
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for i, (key, obj) in enumerate(msgs):
        rec.write(key, json.dumps(obj).encode(), 1_700_000_000_000_000_000 + i)
    rec.write("uav/1/companion/event", json.dumps(msgs[PRE_EVENT][1]).encode(), 1)  # again, from the history
    rec.write("uav/1/companion/step", b"{oops", 2)
    rec.write("uav/9/custom/thing", b'{"x": 1}', 3)  # not a telemetry key: refused
    rec.finish()
    buf.seek(0)
    reader = make_reader(buf)
    summary = reader.get_summary()
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {"/uav/1/companion/step", "/uav/1/companion/event", "/uav/1/plant/truth"}
    schemas = {s.id: s for s in summary.schemas.values()}
    step_ch = topics["/uav/1/companion/step"]
    assert step_ch.message_encoding == "json" and step_ch.metadata == {"zenoh_key": "uav/1/companion/step"}
    assert schemas[step_ch.schema_id].encoding == "jsonschema"
    assert json.loads(schemas[step_ch.schema_id].data)["properties"]["state"]["properties"]["z_m"]
    counts = summary.statistics.channel_message_counts
    assert counts[step_ch.id] == 55 and counts[topics["/uav/1/companion/event"].id] == 2
    seqs = []
    for _, _channel, message in reader.iter_messages(topics=["/uav/1/companion/step"]):
        obj = json.loads(message.data)
        assert message.publish_time == obj["t_boot_ms"] * 1_000_000 and message.sequence == obj["seq"]
        assert message.log_time >= 1_700_000_000_000_000_000
        seqs.append(obj["seq"])
    assert seqs == list(range(55))
    refused = {k: v for k, v in rec.intake.counts().items() if v}
    assert refused == {"malformed_json": 1, "unknown_key": 1} and rec.end.done()
    assert rec.intake.duplicates["companion/event"] == 1
    (meta,) = [m for m in reader.iter_metadata() if m.name == "refused"]
    assert meta.metadata["unknown_key"] == "1" and meta.metadata["malformed_json"] == "1"
    assert "55 (seq 0..54, 0 missing)" in rec.summary()


PRE_EVENT = 5  # index of mission_start in flight()'s messages


def test_plot_messages_history_and_png():
    msgs, _, _ = flight(n=300)
    steps = [obj for key, obj in msgs if key.endswith("step")]
    m = plot_messages(steps[-1])
    assert set(m) == set(PLOT_CHANNELS)
    assert m["altitude"]["z_ref_m"] == 5.0 and m["roll"]["roll_ref_rad"] == -0.3 and len(m["u"]) == 6
    for name, schema in PLOT_CHANNELS.items():
        assert set(m[name]) <= set(schema["properties"])
    h = History(window_s=1.0)
    for s in steps:
        h.add(plot_messages(s))
    cols = h.columns()
    assert cols["t"][-1] == steps[-1]["t_mission_s"] and cols["t"][-1] - cols["t"][0] <= 1.0
    assert len(cols["t"]) >= 100
    h.add(plot_messages(steps[PRE_EVENT]))  # mission time went back: a new run
    assert len(h.columns()["t"]) == 1
    png = render_png(cols, "uav/1")
    assert png.startswith(PNG_MAGIC) and len(png) > 10_000
    assert schema_for("uav/1/companion/step")[0] == "companion.step"


def test_telemetry_commands_report_bad_options_in_one_line(tmp_path, capsys):
    for argv in (["analyze", "--zenoh-connect", "bogus"], ["record", "--out", str(tmp_path / "x.mcap"),
                                                             "--zenoh-config", str(tmp_path / "none.json5")],
                 ["dashboard", "--zenoh-listen", "127.0.0.1:7449"], ["analyze", "--timeout", "0"]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("mission: ") and err.count("\n") == 1, err
