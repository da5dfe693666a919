"""PX4's default attitude and rate parameters: one source (mavwire.px4), read by both sides, and what a real PX4 reports."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from companion import safety
from companion.actuation import RateLoopModel
from companion.autopilots import PX4
from mavwire import px4
from sitl_plant.parameters import SPECS

RECORDED = Path(__file__).resolve().parents[2].parent / "shared" / "reference-autopilots" / "px4-sih" / "params.json"


def test_the_plants_parameter_table_starts_from_them():
    plant = {spec.name: spec.default for spec in SPECS}
    assert {name: plant[name] for name in px4.DEFAULTS} == dict(px4.DEFAULTS)


def test_the_companion_assumes_them_where_px4_does_not_answer():
    assumed = PX4.optional_params
    assert assumed and all(assumed[name] == px4.DEFAULTS[name] for name in assumed)
    model = RateLoopModel()
    assert (model.p, model.i, model.d, model.ff, model.k, model.int_lim) == (
        px4.RATE_P, px4.RATE_I, px4.RATE_D, px4.RATE_FF, px4.RATE_K, px4.RATE_INT_LIM)
    assert model.rate_max_rad_s == tuple(math.radians(v) for v in px4.RATE_MAX_DEG_S)
    assert safety.LEVEL_GAIN_PER_S == px4.ATTITUDE_P_PER_S[0]


@pytest.mark.skipif(not RECORDED.is_file(), reason=f"recorded PX4 parameters not found at {RECORDED}")
def test_they_are_what_a_real_px4_reports():
    recorded = json.loads(RECORDED.read_text())["params"]
    for name, value in px4.DEFAULTS.items():
        p = recorded[name]
        # REAL32 on the wire: equal to float32 precision.
        assert p.get("value_float_field", p.get("value")) == pytest.approx(value, rel=1e-6), name


def test_they_cannot_be_changed_and_an_unknown_suffix_is_named():
    with pytest.raises(TypeError):
        px4.DEFAULTS["MC_ROLLRATE_P"] = 1.0  # type: ignore[index]
    with pytest.raises(KeyError, match="MC_ROLLRATE_Q, MC_PITCHRATE_Q, MC_YAWRATE_Q"):
        px4.rate_defaults("Q")
