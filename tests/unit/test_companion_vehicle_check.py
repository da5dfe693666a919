"""The default vehicle model against what an autopilot says about its vehicle."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.control.flight import VehicleModel
from companion.vehicle_check import contradictions, probe_params

DEFAULT = VehicleModel()
PX4_SIH = Path("/work/shared/reference-autopilots/px4-sih/params.json")


def test_a_matching_autopilot_raises_nothing():
    assert contradictions(DEFAULT, "px4", {"MPC_THR_HOVER": 0.354, "SIH_MASS": 0.65, "CA_ROTOR_COUNT": 4.0},
                          "MPC_THR_HOVER") == []
    assert contradictions(DEFAULT, "ardupilot", {"MOT_THST_HOVER": 0.39, "FRAME_CLASS": 1.0}, "MOT_THST_HOVER") == []


def test_hover_thrust_far_from_the_models_is_named():
    (w,) = contradictions(DEFAULT, "px4", {"MPC_THR_HOVER": 0.6}, "MPC_THR_HOVER")
    assert w.startswith("MPC_THR_HOVER=0.6 means full thrust is 1.67 x the weight") and "has 2.83" in w


def test_sih_airframe_and_rotor_count_are_compared():
    found = contradictions(DEFAULT, "px4", {"MPC_THR_HOVER": 0.354, "SIH_MASS": 3.0, "SIH_IXX": 0.023,
                                            "CA_ROTOR_COUNT": 6.0}, "MPC_THR_HOVER")
    assert found == ["SIH_MASS=3 kg, the model has mass_kg 0.65",
                     "SIH_IXX=0.023 kg m^2, the model has ixx_kg_m2 0.0075 (authority off by 3.1 x)",
                     "CA_ROTOR_COUNT=6, the model is a quadrotor"]
    (w,) = contradictions(DEFAULT, "ardupilot", {"MOT_THST_HOVER": 0.39, "FRAME_CLASS": 2.0}, "MOT_THST_HOVER")
    assert w == "FRAME_CLASS=2 (hexa), the model is a quadrotor"


def test_parameters_the_autopilot_does_not_have_are_not_compared():
    probes = probe_params("px4")
    assert set(probes) == {"SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "CA_ROTOR_COUNT"}
    assert contradictions(DEFAULT, "px4", {"MPC_THR_HOVER": 0.35, **probes}, "MPC_THR_HOVER") == []


@pytest.mark.skipif(not PX4_SIH.exists(), reason="the PX4 SIH recording is not on this machine")
def test_the_recorded_px4_sih_vehicle_contradicts_the_default_model():
    raw = json.loads(PX4_SIH.read_text())["params"]
    params = {n: raw[n]["value_float_field"] for n in ("MPC_THR_HOVER", "SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ")}
    found = contradictions(DEFAULT, "px4", params, "MPC_THR_HOVER")
    assert [f.split("=")[0] for f in found] == ["MPC_THR_HOVER", "SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ"]
