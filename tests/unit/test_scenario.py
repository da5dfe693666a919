"""Scenario files: the bundled ones load; broken ones fail naming the file and field."""

import pytest

from mission.scenario import PAPER_SCENARIOS, ScenarioError, bundled, find, load

VALID = """
name = "x"
[reference]
z = [{kind = "step", value = 1.0}]
"""


def test_bundled_paper_scenarios_load():
    names = {load(p).name for p in bundled()}
    assert set(PAPER_SCENARIOS) <= names
    s = find("paper-roll-step")
    assert s.primary_channel == "roll"
    assert s.references["roll"].at(s.timing.warmup_s).x == -0.3
    assert s.wind_spec == {"preset": "paper"}


@pytest.mark.parametrize(
    "text, message",
    [
        ("name = ", r"not valid TOML"),
        ("speed = 3\n" + VALID, r"unknown key\(s\) speed"),
        (VALID.replace('"x"', '"bad name"'), r"name must be a string of letters"),
        (VALID + "[timing]\nduration_s = -1.0\n", r"timing\.duration_s must be > 0"),
        (VALID + "[timing]\ncontrol_rate_hz = 300.0\n", r"whole multiple of timing\.control_rate_hz"),
        (VALID + "[vehicle]\nmass_kg = 0.0\n", r"vehicle\.mass_kg must be > 0"),
        (VALID + "[vehicle]\nmotor_tau_s = 0.0002\n", r"vehicle: motor_tau_s \(0\.0002 s\) must be at least the physics step"),
        (VALID + "[uncertainty]\nmotor_tau_s = -0.96\n", r"vehicle with uncertainty: motor_tau_s .* at least the physics step"),
        (VALID + "[vehicle]\nmass = 1.0\n", r"vehicle: .*unexpected keyword argument 'mass'"),
        (VALID + "[uncertainty]\nmass_kg = 2.0\n", r"uncertainty: .*fraction in \(-1, 1\)"),
        (VALID + '[wind]\npreset = "storm"\n', r"wind\.preset must be 'paper'"),
        (VALID + '[wind.z]\nkind = "sine"\namplitude = 1.0\n', r"wind\.z: sine needs frequency_hz"),
        (VALID + '[controller]\nname = "lqr"\n', r"controller\.name must be one of"),
        (VALID + "[controller.gains.itsmc3.z]\nalpha = 1.5\n",
         r"controller\.gains\.itsmc3: gains\.z: Itsmc3Gains\.alpha must be in"),
        (VALID + "[controller.gains.itsmc3.z]\nk7 = 1.5\n", r"gains\.z: unknown gain\(s\) k7"),
        (VALID.replace("z = [", "roll = ["), r"reference\.z is required"),
        (VALID + 'yawn = [{kind = "hold"}]\n', r"reference: unknown channel\(s\) yawn"),
        (VALID.replace('"step"', '"leap"'), r"reference\.z\[0\]\.kind must be one of"),
        (VALID + '[plant]\nprofile = "sih"\n', r"plant\.profile must be one of 'px4', 'ideal', got 'sih'"),
        (VALID + "[plant]\nprofile = 4\n", r"plant\.profile must be one of 'px4', 'ideal', got 4"),
        (VALID + '[plant]\nprofiles = "px4"\n', r"plant: unknown key\(s\) profiles \(known: profile\)"),
        ('plant = "px4"\n' + VALID, r"\[plant\] must be a table"),
    ],
)
def test_broken_scenario_names_file_and_field(tmp_path, text, message):
    path = tmp_path / "broken.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message) as info:
        load(path)
    assert str(path) in str(info.value)


def test_missing_file_and_unknown_name():
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load("/nonexistent/x.toml")
    with pytest.raises(ScenarioError, match=r"no such scenario file or bundled scenario \(bundled: .*paper-z-step"):
        find("paper-z-stepp")


def test_companion_defaults_describe_the_nominal_simulated_vehicle():
    """A companion flown without a [model] believes the vehicle the plant simulates by default."""
    import dataclasses

    from companion.control.flight import VehicleModel
    from companion.mission_file import DEFAULT_TORQUE_SCALE_N_M
    from mission.scenario import model_from_params
    from sitl_plant.airframe import QuadParams
    from sitl_plant.allocation import torque_scale_n_m

    derived = dataclasses.asdict(model_from_params(QuadParams()))
    for name, value in dataclasses.asdict(VehicleModel()).items():
        assert value == pytest.approx(derived[name], rel=2e-3), name
    assert DEFAULT_TORQUE_SCALE_N_M == pytest.approx(torque_scale_n_m(QuadParams()), rel=2e-3)


def test_the_plant_profile_defaults_to_px4_and_stays_out_of_the_companions_mission(tmp_path):
    assert find("paper-z-step").plant_profile == "px4"
    path = tmp_path / "ideal.toml"
    path.write_text(VALID + '[plant]\nprofile = "ideal"\n')
    s = load(path)
    assert s.plant_profile == "ideal"
    assert "plant" not in s.companion_doc  # the companion's mission file has no such table


def test_faults_are_validated_and_stay_out_of_the_companions_mission(tmp_path):
    path = tmp_path / "faulty.toml"
    path.write_text(VALID + '[faults]\nplant = ["link=api,dir=out,loss=0.1", "rotor=2,efficiency=0.8,start_s=3"]\n')
    s = load(path)
    assert s.plant_faults == ("link=api,dir=out,loss=0.1", "rotor=2,efficiency=0.8,start_s=3")
    assert "faults" not in s.companion_doc
    for bad, message in (('plant = ["link=api,loss=2"]', r"loss must be in \[0, 1\]"),
                         ('plant = ["link=api,delay_ms=20"]', "cannot be delayed, jittered or reordered in lockstep"),
                         ('plant = "link=api"', "must be a list of strings"),
                         ('links = []', "unknown key")):
        path.write_text(VALID + f"[faults]\n{bad}\n")
        with pytest.raises(ScenarioError, match=message):
            load(path)
