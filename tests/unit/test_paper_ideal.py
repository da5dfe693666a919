"""The paper's experiments on the ideal path reach the numbers the core issue asks for."""

import json

import pytest

from mission import cli
from mission.inprocess import fly_ideal
from mission.scenario import PAPER_SCENARIOS, find


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in PAPER_SCENARIOS:
        s = find(name)
        for c in ("itsmc3", "smc"):
            out[name, c] = fly_ideal(s, c).metrics_estimate[s.primary_channel]
    return out


@pytest.mark.parametrize("name", ["paper-z-step", "paper-roll-step"])
def test_corrected_itsmc3_steady_state_beats_1e_4_under_wind(runs, name):
    assert runs[name, "itsmc3"].ss_abs_max <= 1e-4


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_corrected_itsmc3_chatters_at_most_5_percent_of_smc(runs, name):
    assert runs[name, "itsmc3"].control_tv <= 0.05 * runs[name, "smc"].control_tv


@pytest.mark.parametrize("name", ["paper-roll-step", "paper-roll-sine"])
def test_corrected_itsmc3_spends_less_control_energy_than_smc_in_roll(runs, name):
    assert runs[name, "itsmc3"].energy < runs[name, "smc"].energy


def test_mission_paper_ideal_writes_identical_results_twice(tmp_path, capsys):
    args = ["paper", "--path", "ideal", "--scenarios", "paper-z-step", "--controllers", "itsmc3,pid", "--jobs", "1"]
    assert cli.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "b")]) == 0
    a = (tmp_path / "a" / "results.json").read_bytes()
    assert a == (tmp_path / "b" / "results.json").read_bytes()
    doc = json.loads(a)
    assert {(r["controller"], r["channel"]) for r in doc["runs"]} == {
        ("itsmc3", "z"), ("itsmc3", "roll"), ("pid", "z"), ("pid", "roll")}
    for r in doc["runs"]:
        assert r["scenario"] == "paper-z-step" and r["path"] == "ideal" and r["plant_profile"] is None
        assert set(r["metrics_estimate"]) == {"rms", "ss_error", "ss_abs_max", "energy", "control_tv",
                                              "settling_time_s", "overshoot", "rotor_energy_j"}
        # The controller reads the exact state: the truth's metrics are the estimate's, and it says so.
        assert r["estimate_is_truth"] and r["metrics_truth"] == r["metrics_estimate"]
        assert r["ticks"] == {"samples": 2500, "replaced": 0, "complete": True}
    assert (tmp_path / "a" / "fig-paper-z-step-ideal.png").stat().st_size > 10_000
    report = (tmp_path / "a" / "report.md").read_text()
    assert "Table 1" in report and "1.2076" in report  # the paper's printed SMC RMS beside ours
    assert "Ours, ideal path (the controller reads the exact state: estimate = truth):" in report
    assert "Table 1. paper-z-step" in capsys.readouterr().out


def test_broken_scenario_fails_before_flying(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[reference]\nz = [{kind = "step"}]\n')
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "reference.z[0]: step needs value" in err
    assert not (tmp_path / "o").exists()
