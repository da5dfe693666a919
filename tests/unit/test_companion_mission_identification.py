"""The mission file's [model] presence and [identification] table."""

from __future__ import annotations

import pytest

from companion.mission_file import MissionFileError, from_mapping

BASE = {"name": "m", "reference": {"z": [{"kind": "step", "value": 1.0}]}}


def test_model_given_tells_a_described_vehicle_from_the_default():
    assert not from_mapping(BASE).model_given
    assert from_mapping({**BASE, "model": {"mass_kg": 1.2}}).model_given


def test_identification_defaults_and_switches():
    ident = from_mapping(BASE).identification
    assert ident.enabled and ident.thrust and not ident.effectiveness
    off = from_mapping({**BASE, "identification": {"enabled": False}}).identification
    assert not off.enabled
    on = from_mapping({**BASE, "identification": {"effectiveness": True}}).identification
    assert on.effectiveness


@pytest.mark.parametrize("table, message", [
    ({"enable": True}, r"m: identification: unknown key\(s\) enable \(known: effectiveness, enabled, thrust\)"),
    ({"enabled": 1}, r"m: identification.enabled must be true or false, got 1"),
])
def test_bad_identification_tables_are_named(table, message):
    with pytest.raises(MissionFileError, match=message):
        from_mapping({**BASE, "identification": table}, source="m")
