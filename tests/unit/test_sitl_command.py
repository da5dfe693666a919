"""The sitl path's plant command and the --profile choice (no process started)."""

from __future__ import annotations

import pytest

from mission import cli, runner
from mission.scenario import from_mapping
from mission.sitl import SitlError, plant_command
from sitl_plant import cli as plant_cli

DOC = {"name": "hop", "seed": 4, "wind": {"preset": "paper"},
       "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 1.0}]}}


def _profile_of(cmd: list[str]) -> str:
    assert cmd.count("--profile") == 1
    return cmd[cmd.index("--profile") + 1]


def test_the_plant_flies_the_profile_asked_for_in_lockstep_with_its_truth_on_zenoh():
    s = from_mapping(DOC)
    cmd = plant_command(s, 14600, "px4", ["--zenoh-connect", "tcp/127.0.0.1:7000"])
    assert cmd[1:3] == ["-m", "sitl_plant"] and _profile_of(cmd) == "px4"
    assert _profile_of(plant_command(s, 14600, "ideal", [])) == "ideal"
    # Everything else is a command line the plant takes.
    options = {o for a in plant_cli._parser()._actions for o in a.option_strings}
    args = cmd[3:]
    if "--profile" not in options:  # a plant that predates its realism profiles
        i = args.index("--profile")
        args = args[:i] + args[i + 2:]
    ns = plant_cli._parser().parse_args(args)
    assert ns.clock == "lockstep" and ns.seed == 4 and ns.zenoh_truth and ns.mavlink == ["udpout:127.0.0.1:14600"]
    if "--profile" in options:
        assert ns.profile == "px4"
    with pytest.raises(SitlError, match="plant profile must be one of px4, ideal, got 'sih'"):
        plant_command(s, 14600, "sih", [])


@pytest.fixture
def jobs(monkeypatch):
    """The jobs ``mission`` would fly (nothing flown, nothing written)."""
    seen = []
    monkeypatch.setattr(runner, "run_all", lambda jobs, *a: seen.extend(jobs) or [])  # cli imports it when it runs
    monkeypatch.setattr(cli, "write_outputs", lambda *a: None)
    return seen


def test_mission_flies_the_scenarios_profile_unless_told_otherwise(jobs, tmp_path):
    ideal = tmp_path / "ideal.toml"
    ideal.write_text('name = "calm"\n[reference]\nz = [{kind = "step", value = 1.0}]\n[plant]\nprofile = "ideal"\n')
    assert cli.main(["run", "paper-z-step", str(ideal), "--controller", "itsmc3", "--out", str(tmp_path)]) == 0
    assert {(j.scenario.name, j.path, j.profile) for j in jobs} == {
        ("paper-z-step", "sitl", "px4"), ("calm", "sitl", "ideal"),
        ("paper-z-step", "ideal", None), ("calm", "ideal", None)}
    assert [j.label for j in jobs if j.path == "sitl"] == ["paper-z-step itsmc3 (sitl, px4 profile)",
                                                           "calm itsmc3 (sitl, ideal profile)"]
    jobs.clear()
    assert cli.main(["paper", "--path", "sitl", "--profile", "ideal", "--scenarios", "paper-z-step",
                     "--controllers", "itsmc3", "--out", str(tmp_path)]) == 0
    assert [(j.path, j.profile) for j in jobs] == [("sitl", "ideal")]


def test_an_unknown_profile_is_refused(jobs, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["paper", "--profile", "sih"])
    assert info.value.code == 2 and "--profile: invalid choice: 'sih'" in capsys.readouterr().err
    assert not jobs


def _sets(cmd: list[str]) -> dict[str, float]:
    """The plant's ``--set NAME=VALUE`` settings of a command line (the last of each name)."""
    return {cmd[i + 1].split("=")[0]: float(cmd[i + 1].split("=")[1]) for i, a in enumerate(cmd) if a == "--set"}


def test_the_hover_thrust_is_configured_from_the_believed_vehicle_not_the_true_one():
    from sitl_plant.parameters import ParamTable

    heavy = from_mapping({**DOC, "uncertainty": {"mass_kg": 0.3}})
    nominal = from_mapping(DOC)
    sets = _sets(plant_command(heavy, 14600, "px4", []))
    assert sets["SIM_MASS"] == pytest.approx(1.3 * nominal.vehicle.mass_kg)
    # The plant, given these settings in this order, holds the nominal vehicle's hover thrust ...
    table = ParamTable()
    for i, a in enumerate(cmd := plant_command(heavy, 14600, "px4", [])):
        if a == "--set":
            name, value = cmd[i + 1].split("=")
            table.set(name, float(value))
    assert table["MPC_THR_HOVER"] == pytest.approx(sets["MPC_THR_HOVER"])
    assert table["MPC_THR_HOVER"] == pytest.approx(ParamTable()["MPC_THR_HOVER"])
    # ... while the heavier vehicle it simulates needs 30 % more.
    assert table.vehicle().mass_kg == pytest.approx(1.3 * nominal.vehicle.mass_kg)
    assert sets["MPC_THR_HOVER"] == pytest.approx(_sets(plant_command(nominal, 14600, "px4", []))["MPC_THR_HOVER"])


def test_the_scenarios_faults_reach_the_plant_command():
    s = from_mapping({**DOC, "faults": {"plant": ["link=api,dir=out,loss=0.1", "rotor=1,efficiency=0.9"]}})
    ns = plant_cli._parser().parse_args(plant_command(s, 14600, "px4", [])[3:])
    assert ns.fault == ["link=api,dir=out,loss=0.1", "rotor=1,efficiency=0.9"]
    assert plant_cli.build_config(ns).faults
