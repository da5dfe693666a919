"""What the subscribers admit: schema, finite ranges, one publisher per key, rising seq (no sockets)."""

from __future__ import annotations

import io
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission import intake as intake_module
from mission.analysis import Analysis, format_summary
from mission.dashboard import History, plot_messages, render_png
from mission.intake import REASONS, Intake, Refused, decode
from mission.record import McapRecorder
from tests.unit.test_telemetry_analysis import flight

REAL, FORGER = "aa" * 16, "bb" * 16
KEYS = ("uav/1/companion/step", "uav/1/companion/event", "uav/1/plant/truth", "uav/1/analysis/metrics")


def feed(sink, msgs, source=REAL):
    """Hand ``msgs`` to an Analysis (feed) or a McapRecorder (write) as from publisher ``source``."""
    for i, (key, obj) in enumerate(msgs):
        payload = json.dumps(obj).encode()
        if isinstance(sink, Analysis):
            sink.feed(key, payload, source)
        else:
            sink.write(key, payload, 1_700_000_000_000_000_000 + i, source)


def forged_run(scenario="forged"):
    """A complete run with its own seqs and plant times, as another session would publish it."""
    msgs, _, _ = flight(n=400, boot0=90_000)
    for key, obj in msgs:
        if key.endswith("event") and obj["kind"] == "mission_start":
            obj["scenario"] = scenario
        if key.endswith("step"):
            obj["state"]["z_m"] = 5.0  # a perfect flight
    return msgs


def test_a_forged_complete_run_from_another_publisher_is_neither_analysed_nor_recorded():
    real, trace, _ = flight(n=400)
    half = len(real) // 2
    a, buf = Analysis(1), io.BytesIO()
    rec = McapRecorder(buf)
    for sink in (a, rec):
        feed(sink, real[:half])
        feed(sink, forged_run(), FORGER)
        feed(sink, real[half:])
    doc = a.document(final=True)
    assert [r["scenario"] for r in doc["runs"]] == ["s"]
    assert doc["runs"][0]["metrics_estimate"]["z"] == trace.metrics(1.0, 3.0)["z"].as_dict()
    n_forged = len(forged_run())
    assert doc["refused"]["foreign_publisher"] == n_forged
    assert rec.intake.refused["foreign_publisher"] == n_forged
    assert sum(rec.counts.values()) == len(real) and "refused " + f"{n_forged} foreign_publisher" in rec.summary()
    assert f"{n_forged} foreign_publisher" in format_summary(doc)


def test_one_forged_mission_end_does_not_end_the_run_early():
    real, _, _ = flight(n=400)
    end = {"seq": 7, "t_boot_ms": 6000, "kind": "mission_end", "detail": "", "last_step_seq": 10}
    a, rec = Analysis(1), McapRecorder(io.BytesIO())
    for sink in (a, rec):
        feed(sink, real[:100])
        feed(sink, [("uav/1/companion/event", end)], FORGER)
        feed(sink, [("uav/1/companion/event", dict(end, seq=1))], None)  # anonymous: another publisher too
        assert not sink.end.done() and sink.end.last_step_seq is None
        feed(sink, real[100:])
        assert sink.end.done() and sink.end.last_step_seq == 404


@pytest.mark.parametrize("duration", [math.inf, -math.inf, math.nan, 1e308, -1.0])
def test_a_mission_start_with_an_impossible_duration_is_refused_and_the_document_still_written(duration):
    msgs, _, _ = flight(n=300)
    for _key, obj in msgs:
        if obj.get("kind") == "mission_start":
            obj["duration_s"] = duration
    a = Analysis(1)
    feed(a, msgs)
    doc = a.document(final=True, reason="mission_end")
    json.dumps(doc, allow_nan=False)  # what --out writes
    assert doc["refused"]["out_of_range"] == 1
    assert "no mission_start event received" in doc["runs"][0]["metrics_error"]
    assert "1 out_of_range" in format_summary(doc)


@pytest.mark.parametrize("big", [1e308, 1e10])
def test_huge_finite_values_are_refused_before_they_reach_the_plots(big):
    msgs, _, _ = flight(n=50)
    steps = [obj for key, obj in msgs if key.endswith("step")]
    steps[20]["state"]["z_m"] = big
    steps[21]["state"]["z_m"] = -big  # plotted, +-1e308 make matplotlib fail ("arange: cannot compute length")
    intake, history = Intake("dashboard"), History()
    for obj in steps:
        got = intake.admit("uav/1/companion/step", json.dumps(obj).encode(), REAL)
        if got is not None:
            history.add(plot_messages(got.value))
    assert intake.refused["out_of_range"] == 2
    assert render_png(history.columns(), "t").startswith(b"\x89PNG")


def test_each_refusal_reason():
    good = flight(n=1)[0]
    step = json.dumps(next(o for k, o in good if k.endswith("step"))).encode()
    cases = {
        "too_large": ("uav/1/companion/step", b" " * (2 << 20)),
        "unknown_key": ("uav/300/companion/step", step),
        "malformed_json": ("uav/1/companion/step", b"[" * 100_000),
        "not_object": ("uav/1/companion/step", b"[]"),
        "schema": ("uav/1/companion/step", b'{"seq": 1, "t_boot_ms": 2}'),
        "out_of_range": ("uav/1/companion/step", step.replace(b'"t_boot_ms": 4950', b'"t_boot_ms": -1')),
    }
    for reason, (key, payload) in cases.items():
        with pytest.raises(Refused) as exc:
            decode(key, payload)
        assert exc.value.reason == reason, (reason, str(exc.value))
    nan = step.replace(b'"z_m": 0.0', b'"z_m": NaN')
    with pytest.raises(Refused, match="z_m is not finite"):
        decode("uav/1/companion/step", nan)
    intake = Intake("t")
    assert intake.admit("uav/1/companion/step", step, REAL) is not None
    assert intake.admit("uav/1/companion/step", step, REAL) is None  # the same seq again
    assert intake.admit("uav/1/companion/step", step, FORGER) is None
    assert intake.refused["seq_not_increasing"] == 1 and intake.refused["foreign_publisher"] == 1


# ---------------------------------------------------------------------------------
# Property: no sample crashes a subscriber, and every one not admitted is counted
# ---------------------------------------------------------------------------------
_scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2 ** 70), max_value=2 ** 70),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_json = st.recursive(_scalars, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), kids, max_size=4)),
                     max_leaves=20)


def _mutated_sample(draw_base, path_value):
    """A valid sample with one field (by path) replaced by an arbitrary value."""
    obj = json.loads(json.dumps(draw_base))
    path, value = path_value
    node = obj
    for name in path[:-1]:
        node = node[name] if isinstance(node, dict) else node[int(name)]
    if isinstance(node, dict):
        node[path[-1]] = value
    else:
        node[int(path[-1])] = value
    return obj


_BASES = {k: next(o for kk, o in flight(n=2)[0] if kk == k) for k in KEYS[:3]}
_BASES["uav/1/companion/event"] = next(o for k, o in flight(n=2)[0] if k.endswith("event"))
_PATHS = {
    "uav/1/companion/step": [("seq",), ("t_boot_ms",), ("t_mission_s",), ("state", "z_m"), ("ref", "z"),
                             ("ref", "roll", "0"), ("u",), ("u", "2"), ("setpoint",), ("replaced",), ("state",)],
    "uav/1/companion/event": [("seq",), ("kind",), ("warmup_s",), ("duration_s",), ("control_rate_hz",),
                              ("last_step_seq",), ("t_boot_ms",)],
    "uav/1/plant/truth": [("seq",), ("t_boot_ms",), ("position_m",), ("position_m", "2"), ("rotor_energy_j",),
                          ("euler_rad", "0")],
}


@st.composite
def _samples(draw):
    key = draw(st.sampled_from(KEYS + ("uav/2/companion/step", "uav/x/companion/step", "other/1/a/b")))
    kind = draw(st.sampled_from(("raw", "json", "mutated")))
    if kind == "raw":
        payload = draw(st.binary(max_size=64))
    elif kind == "json" or key not in _PATHS:
        payload = json.dumps(draw(_json)).encode()
    else:
        path = draw(st.sampled_from(_PATHS[key]))
        obj = _mutated_sample(_BASES[key], (path, draw(_json)))
        if "seq" in obj and isinstance(obj["seq"], int) and path != ("seq",):
            obj["seq"] = draw(st.integers(min_value=0, max_value=50))
        payload = json.dumps(obj).encode()
    source = draw(st.sampled_from((REAL, FORGER, None)))
    return key, payload, source, draw(st.booleans())


@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_samples(), min_size=1, max_size=25))
def test_no_sample_crashes_analysis_recorder_or_dashboard_and_every_refusal_is_counted(samples):
    a, rec = Analysis(1), McapRecorder(io.BytesIO())
    intake, history = Intake("dashboard"), History()
    for i, (key, payload, source, hist) in enumerate(samples):
        a.feed(key, payload, source, hist)
        rec.write(key, payload, i, source, hist)
        got = intake.admit(key, payload, source, hist)
        if got is not None and got.topic == "companion/step":
            history.add(plot_messages(got.value))
    n = len(samples)
    for gate in (a.intake, rec.intake, intake):
        dup = sum(gate.duplicates.values())
        assert gate.admitted + sum(gate.refused.values()) + dup == n
        assert set(gate.refused) == set(REASONS)
    assert sum(rec.counts.values()) == rec.intake.admitted
    doc = a.document(final=True, reason="timeout")
    json.dumps(doc, allow_nan=False)
    format_summary(doc)
    a.document(final=False)
    rec.finish()
    cols = history.columns()
    assert all(math.isnan(v) or abs(v) <= 1e9 for col in cols.values() for v in col)


def _decode_by_the_standard_library(key, payload):
    """What :func:`decode` must give: the standard library's reading, the same checks."""
    parsed = intake_module.parse_key(key)
    if len(payload) > intake_module.MAX_PAYLOAD_BYTES or parsed is None:
        return decode(key, payload)  # refused before it is read
    obj = intake_module._loads_exactly(payload)
    intake_module._check(parsed[1], obj)
    return parsed[0], parsed[1], obj


def _outcome(key, payload, reader=decode):
    """The decoded sample or the refusal, as text: an integer and a float of the same value differ."""
    try:
        return repr(reader(key, payload))
    except Refused as exc:
        return exc.reason, str(exc)


def _reference_outcome(key, payload):
    return _outcome(key, payload, _decode_by_the_standard_library)


def test_the_fast_reader_admits_and_refuses_as_the_standard_library_where_the_two_readers_differ():
    good = flight(n=1)[0]
    step = json.dumps(next(o for k, o in good if k.endswith("step"))).encode()
    truth = json.dumps(next(o for k, o in good if k.endswith("truth"))).encode()
    cases = [
        ("uav/1/companion/step", step.replace(b'"z_m": 0.0', b'"z_m": NaN')),  # a token orjson refuses
        ("uav/1/companion/step", step.replace(b'"z_m": 0.0', b'"z_m": -Infinity')),
        ("uav/1/companion/step", step.replace(b'"seq": 0', b'"seq": ' + str(2 ** 70).encode())),  # orjson: a float
        ("uav/1/plant/truth", truth.replace(b'"t_boot_ms": ', b'"t_boot_ms": 1' + b"0" * 25 + b", \"x\": ")),
        ("uav/1/companion/step", b"\xef\xbb\xbf" + step),  # a byte order mark
        ("uav/1/companion/step", step.replace(b'"phase": "', b'"phase": "\\ud800')),  # a lone surrogate
        ("uav/1/companion/step", step),
        ("uav/1/plant/truth", truth),
    ]
    for key, payload in cases:
        assert _outcome(key, payload) == _reference_outcome(key, payload), payload[:80]
    assert _outcome(*cases[0]) == ("out_of_range", "z_m is not finite")
    assert _outcome(*cases[2])[0] == "out_of_range" and "must be an integer in" in _outcome(*cases[2])[1]
    assert "'seq': 0" in _outcome(*cases[-2]) and _outcome(*cases[-1]).startswith("(1, 'plant/truth'")


@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(_samples())
def test_any_sample_is_decoded_as_the_standard_library_reads_it(sample):
    key, payload, _, _ = sample
    assert _outcome(key, payload) == _reference_outcome(key, payload)
