"""The companion's reading of scenario files: what it takes, what it ignores, how it fails."""

from pathlib import Path

import pytest

from companion.control.flight import VehicleModel
from companion.mission_file import DEFAULT_TORQUE_SCALE_N_M, MissionFileError, from_mapping, load

SCENARIOS = Path(__file__).resolve().parents[2] / "mission" / "scenarios"
VALID = '''
name = "x"
[reference]
z = [{kind = "step", value = 1.0}]
'''


def write(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_every_bundled_scenario_loads_for_the_companion():
    paths = sorted(SCENARIOS.glob("*.toml"))
    assert paths
    for p in paths:
        m = load(p)
        assert m.name == p.stem and m.timing.total_s > 0.0
    roll = load(SCENARIOS / "paper-roll-step.toml")
    assert roll.timing.warmup_s == 8.0 and roll.references["roll"].at(8.0).x == -0.3
    assert roll.references["z"].at(0.0).x == 5.0 and roll.references["yaw"].at(3.0).x == 0.0


def test_defaults_and_plant_tables_are_ignored(tmp_path):
    m = load(write(tmp_path, 'seed = 3\nprimary_channel = "z"\ndescription = "d"\n' + VALID
                   + '[vehicle]\nmass_kg = 0.9\n[uncertainty]\nmass_kg = 0.1\n[wind]\npreset = "paper"\n'
                   '[timing]\nphysics_rate_hz = 1000.0\n'))
    assert m.model == VehicleModel() and m.controller == "itsmc3"
    assert (m.timing.warmup_s, m.timing.duration_s, m.timing.control_rate_hz) == (0.0, 10.0, 250.0)
    assert m.torque_scale_n_m == DEFAULT_TORQUE_SCALE_N_M
    assert m.gains().controller == "itsmc3"


def test_model_gains_and_actuation_are_read(tmp_path):
    m = load(write(tmp_path, VALID + '[model]\nmass_kg = 0.7\n[actuation]\ntorque_scale_n_m = [1.0, 1.1, 0.2]\n'
                   '[controller]\nname = "smc"\n[controller.gains.smc.z]\nk = 3.5\n'))
    assert m.model.mass_kg == 0.7 and m.model.ixx_kg_m2 == VehicleModel().ixx_kg_m2
    assert m.torque_scale_n_m == (1.0, 1.1, 0.2)
    assert m.controller == "smc" and m.gains().z.k == 3.5
    assert m.gains("itsmc3").controller == "itsmc3"


@pytest.mark.parametrize("text, message", [
    ("name = ", r"not valid TOML"),
    ("speed = 3\n" + VALID, r"unknown key\(s\) speed"),
    (VALID.replace('"x"', '"bad name"'), r"name must be a string of letters"),
    (VALID + "[timing]\nduration_s = 0.0\n", r"timing\.duration_s must be > 0"),
    (VALID + "[timing]\nwarmup_s = -1.0\n", r"timing\.warmup_s must be >= 0"),
    (VALID + '[timing]\ncontrol_rate_hz = "fast"\n', r"timing\.control_rate_hz must be a finite number"),
    (VALID + "[timing]\nrate = 1.0\n", r"timing: unknown key\(s\) rate"),
    (VALID + "[model]\nmass = 1.0\n", r"model: unknown field\(s\) mass \(VehicleModel fields: "),
    (VALID + "[model]\nmass_kg = -1.0\n", r"model: VehicleModel\.mass_kg must be a finite number > 0"),
    (VALID + "[actuation]\ntorque_scale_n_m = [1.0, 2.0]\n", r"actuation\.torque_scale_n_m must be three numbers"),
    (VALID + "[actuation]\ntorque_scale_n_m = [1.0, 0.0, 1.0]\n", r"actuation\.torque_scale_n_m must be > 0"),
    (VALID + '[actuation]\ntorque_scale_n_m = [1.0, "a", 1.0]\n', r"actuation\.torque_scale_n_m\[1\] must be a finite"),
    (VALID + '[controller]\nname = "lqr"\n', r"controller\.name must be one of"),
    (VALID + "[controller.gains.itsmc3.z]\nalpha = 1.5\n", r"controller\.gains\.itsmc3: gains\.z: Itsmc3Gains\.alpha"),
    (VALID.replace("z = [", "roll = ["), r"reference\.z is required"),
    (VALID + 'yawn = [{kind = "hold"}]\n', r"reference: unknown channel\(s\) yawn"),
    (VALID.replace('value = 1.0', 'value = "high"'), r"reference\.z\[0\]\.value must be a finite number"),
])
def test_errors_name_the_file_and_field(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(MissionFileError, match=message) as info:
        load(path)
    assert str(info.value).startswith(str(path))


def test_unreadable_file_is_named(tmp_path):
    with pytest.raises(MissionFileError, match=r"missing\.toml: cannot read mission file"):
        load(tmp_path / "missing.toml")


def test_from_mapping_names_its_source():
    with pytest.raises(MissionFileError, match=r"^<doc>: reference\.z is required"):
        from_mapping({"name": "a"}, "<doc>")
