"""Sweeps: distributions, the namespace, seeds, draws, criteria and a deterministic sweep.json."""

from __future__ import annotations

import io

import numpy as np
import pytest

from mission import cli, sweep, sweep_run
from mission.scenario import ScenarioError, find, from_mapping

SHORT = {
    "name": "short-roll",
    "primary_channel": "roll",
    "timing": {"warmup_s": 0.5, "duration_s": 1.0},
    "wind": {"preset": "paper"},
    "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 1.0}],
                  "roll": [{"kind": "step", "at_s": 0.5, "value": 0.1}]},
}


def _scenario(sweep_table: dict | None = None, **changes: object) -> object:
    doc = {**SHORT, **changes}
    if sweep_table is not None:
        doc["sweep"] = sweep_table
    return from_mapping(doc, "short.toml")


@pytest.mark.parametrize("text, kind, args", [
    ("uniform(-0.3, 0.3)", "uniform", (-0.3, 0.3)),
    ("normal(0,0.1)", "normal", (0.0, 0.1)),
    (" loguniform(1e-3, 1e-1) ", "loguniform", (1e-3, 1e-1)),
    ("choice(200, 250, 500)", "choice", (200.0, 250.0, 500.0)),
])
def test_distributions_parse(text: str, kind: str, args: tuple) -> None:
    d = sweep.parse_distribution(text, "here")
    assert (d.kind, d.args) == (kind, args)


@pytest.mark.parametrize("text, message", [
    ("uniform(0.3, -0.3)", "a < b"),
    ("uniform(1)", "takes 2 numbers"),
    ("normal(0, -1)", "sigma >= 0"),
    ("loguniform(0, 1)", "0 < a < b"),
    ("choice()", "at least one value"),
    ("gauss(0, 1)", "unknown distribution 'gauss'"),
    ("uniform(a, b)", "must be numbers"),
    ("uniform(0, inf)", "finite"),
    ("0.3", "is not a distribution"),
    (0.3, "must be a string"),
])
def test_bad_distributions_name_the_field(text: object, message: str) -> None:
    with pytest.raises(sweep.SweepError, match=message) as info:
        sweep.parse_distribution(text, "sweep.vary.mass_kg")
    assert "sweep.vary.mass_kg" in str(info.value)


def test_samples_stay_in_their_support() -> None:
    rng = np.random.default_rng(1)
    u = [sweep.parse_distribution("uniform(-0.3, 0.3)", "x").sample(rng) for _ in range(200)]
    lu = [sweep.parse_distribution("loguniform(0.01, 1)", "x").sample(rng) for _ in range(200)]
    ch = {sweep.parse_distribution("choice(1, 2, 3)", "x").sample(rng) for _ in range(200)}
    assert -0.3 <= min(u) and max(u) < 0.3
    assert 0.01 <= min(lu) and max(lu) <= 1.0 and min(lu) < 0.05
    assert ch == {1.0, 2.0, 3.0}


def test_the_namespace() -> None:
    for name in ("mass_kg", "motor_tau_s", "wind.amplitude", "wind.z.frequency_hz", "timing.control_rate_hz",
                 "control.latency_s"):
        sweep.check_name(name, "x")
    for name in ("mass", "wind.speed", "wind.up.amplitude", "timing.duration_s"):
        with pytest.raises(sweep.SweepError, match=f"--vary {name}: unknown name"):
            sweep.parse_vary_option(f"{name}=uniform(0, 1)")
    with pytest.raises(sweep.SweepError, match="expected NAME=DIST"):
        sweep.parse_vary_option("uniform(0, 1)")


def test_sweep_table_is_validated_naming_the_field() -> None:
    with pytest.raises(ScenarioError, match=r"short.toml: sweep: unknown key\(s\) runs"):
        sweep.spec_from(_scenario({"runs": 3}))
    with pytest.raises(ScenarioError, match=r"sweep.vary.mass_kg: uniform\(a, b\) needs a < b"):
        sweep.spec_from(_scenario({"vary": {"mass_kg": "uniform(1, 0)"}}))
    with pytest.raises(ScenarioError, match="sweep.vary.wind.gusty: unknown name"):
        sweep.spec_from(_scenario({"vary": {"wind": {"gusty": "uniform(0, 1)"}}}))
    with pytest.raises(ScenarioError, match="sweep.criteria.z.peak: unknown criterion"):
        sweep.spec_from(_scenario({"criteria": {"z.peak": 1.0}}))
    with pytest.raises(ScenarioError, match="sweep.criteria.ss_abs_max must be a finite number"):
        sweep.spec_from(_scenario({"criteria": {"ss_abs_max": "small"}}))
    with pytest.raises(ScenarioError, match="sweep.draws"):
        sweep.spec_from(_scenario({"draws": 0}))
    with pytest.raises(ScenarioError, match="sweep.controllers"):
        sweep.spec_from(_scenario({"controllers": ["lqr"]}))


def test_file_and_command_line_merge() -> None:
    s = _scenario({"draws": 7, "seed": 4, "vary": {"mass_kg": "uniform(-0.1, 0.1)", "wind.amplitude": "uniform(0, 1)"},
                   "criteria": {"ss_abs_max": 5e-3, "z": {"overshoot": 0.02}}})
    spec = sweep.spec_from(s, vary=[sweep.parse_vary_option("mass_kg=normal(0, 0.2)")],
                           criteria=[sweep.parse_criterion_option("z.rms=1", "roll")])
    assert (spec.draws, spec.seed) == (7, 4)
    assert str(spec.vary["mass_kg"]) == "normal(0.0, 0.2)"
    assert spec.criteria == {"roll.ss_abs_max": 5e-3, "z.overshoot": 0.02, "z.rms": 1.0}
    assert sweep.spec_from(s, draws=3, seed=9, controllers=["pid"]).controllers == ("pid",)


def test_draw_seeds_are_per_draw_and_reproducible() -> None:
    spec = sweep.spec_from(_scenario({"vary": {"mass_kg": "uniform(-0.3, 0.3)", "wind.amplitude": "uniform(0, 1)"}}),
                           draws=10, seed=5)
    again = sweep.spec_from(_scenario({"vary": {"mass_kg": "uniform(-0.3, 0.3)", "wind.amplitude": "uniform(0, 1)"}}),
                            draws=1000, seed=5)
    assert sweep.draw_parameters(spec, 7) == sweep.draw_parameters(again, 7)
    assert sweep.draw_parameters(spec, 7) != sweep.draw_parameters(spec, 8)
    other = sweep.spec_from(_scenario({"vary": {"mass_kg": "uniform(-0.3, 0.3)"}}), seed=6)
    assert sweep.draw_parameters(other, 7)["mass_kg"] != sweep.draw_parameters(spec, 7)["mass_kg"]
    seeds = {sweep.flight_seed(5, k) for k in range(100)}
    assert len(seeds) == 100 and sweep.flight_seed(5, 3) == sweep.flight_seed(5, 3)
    with pytest.raises(sweep.SweepError, match="draw index"):
        sweep.draw_parameters(spec, -1)


def test_a_draw_document_applies_each_name() -> None:
    s = _scenario(uncertainty={"izz_kg_m2": 0.1})
    params = {"mass_kg": 0.2, "wind.amplitude": 0.9, "wind.z.frequency_hz": 1.0, "timing.control_rate_hz": 500.0,
              "control.latency_s": 0.001}
    doc, latency = sweep.draw_document(s, params, 42)
    assert latency == 0.001 and doc["seed"] == 42
    assert doc["uncertainty"] == {"izz_kg_m2": 0.1, "mass_kg": 0.2}
    assert doc["wind"]["z"] == {"kind": "sine", "amplitude": 0.9, "frequency_hz": 1.0}
    assert doc["wind"]["roll"] == {"kind": "sine", "amplitude": 0.9, "frequency_hz": 0.5}
    drawn = from_mapping(doc, "x")
    assert drawn.true_vehicle.mass_kg == pytest.approx(0.65 * 1.2)
    assert drawn.timing.control_rate_hz == 500.0
    with pytest.raises(sweep.SweepError, match="no yaw axis with amplitude"):
        sweep.draw_document(s, {"wind.yaw.amplitude": 1.0}, 1)
    with pytest.raises(sweep.SweepError, match="no axis of the \\[wind\\] has sigma"):
        sweep.draw_document(s, {"wind.sigma": 1.0}, 1)


def test_an_invalid_draw_names_the_draw() -> None:
    spec = sweep.spec_from(_scenario({"vary": {"mass_kg": "uniform(1.0, 2.0)"}}))
    with pytest.raises(sweep.SweepError, match=r"draw 0 with \{'mass_kg'.*uncertainty"):
        sweep.draw_scenario(_scenario(), spec, 0)


def test_criteria() -> None:
    ok = {"rms": 0.1, "ss_abs_max": 1e-3, "settling_time_s": None}
    m = {"z": dict(ok), "roll": dict(ok)}
    assert sweep.judge(m, {"roll.ss_abs_max": 5e-3}) == []
    assert sweep.judge(m, {"roll.ss_abs_max": 5e-4}) == ["roll.ss_abs_max"]
    assert sweep.judge(m, {"z.settling_time_s": 3.0}) == ["z.settling_time_s"]
    m["z"]["rms"] = None
    assert sweep.judge(m, {}) == ["finite"]


def test_sweep_json_is_deterministic_and_complete() -> None:
    s = _scenario({"vary": {"mass_kg": "uniform(-0.3, 0.3)", "wind.amplitude": "uniform(0, 1)"},
                   "criteria": {"ss_abs_max": 5e-3}})
    spec = sweep.spec_from(s, draws=3, seed=2, controllers=["itsmc3", "smc"])
    out = io.StringIO()
    a = sweep_run.dumps(sweep_run.run_sweep(s, spec, progress_out=out))
    b = sweep_run.dumps(sweep_run.run_sweep(s, spec))
    assert a == b
    assert "3/3 draws" in out.getvalue() and "draws/s" in out.getvalue()
    doc = sweep_run.run_sweep(s, spec)
    assert [d["index"] for d in doc["results"]] == [0, 1, 2]
    d1 = doc["results"][1]
    assert d1["seed"] == sweep.flight_seed(2, 1) and set(d1["parameters"]) == {"mass_kg", "wind.amplitude"}
    for c in ("itsmc3", "smc"):
        entry = d1["controllers"][c]
        assert set(entry["metrics"]) == {"z", "roll"}
        assert entry["success"] == (entry["metrics"]["roll"]["ss_abs_max"] <= 5e-3)
    assert doc["summary"]["smc"]["successes"] == sum(d["controllers"]["smc"]["success"] for d in doc["results"])


def test_report_lists_worst_draws_with_their_refly_command(tmp_path) -> None:
    s = _scenario({"vary": {"mass_kg": "uniform(-0.3, 0.3)"}})
    spec = sweep.spec_from(s, draws=2, seed=1, controllers=["pid"])
    doc = sweep_run.run_sweep(s, spec)
    sweep_run.write_outputs(doc, tmp_path, "short.toml", ["wind.amplitude=uniform(0,1)"])
    text = (tmp_path / "report.md").read_text()
    assert "mission run short.toml --path ideal --controller pid --draw" in text
    assert "--seed 1 --vary 'wind.amplitude=uniform(0,1)'" in text
    assert (tmp_path / "cdf_ss_abs_max.png").stat().st_size > 0 and (tmp_path / "success.png").exists()


def test_cli_errors_exit_2_naming_the_option(capsys) -> None:
    assert cli.main(["sweep", "paper-z-step", "--draws", "2", "--vary", "mass=uniform(0,1)"]) == 2
    assert "--vary mass: unknown name" in capsys.readouterr().err
    assert cli.main(["sweep", "paper-z-step", "--draws", "2", "--criterion", "ss_abs_max=tiny"]) == 2
    assert "--criterion ss_abs_max must be a number" in capsys.readouterr().err


def test_bundled_scenarios_still_load_without_a_sweep_table() -> None:
    assert find("paper-z-step").sweep_spec == {}


def test_a_draw_reflown_alone_has_the_metrics_it_had_in_the_sweep(tmp_path) -> None:
    import json
    import math

    import tomli_w

    path = tmp_path / "short.toml"
    path.write_text(tomli_w.dumps({**SHORT, "sweep": {"vary": {"ixx_kg_m2": "uniform(-0.3, 0.3)"}}}))
    vary = ["--vary", "mass_kg=uniform(-0.3,0.3)", "--vary", "wind.amplitude=uniform(0,1)"]
    assert cli.main(["sweep", str(path), "--draws", "3", "--seed", "8", "--controller", "smc-bl", *vary,
                     "--out", str(tmp_path / "sw")]) == 0
    swept = json.loads((tmp_path / "sw" / "sweep.json").read_text())["results"][2]
    assert cli.main(["run", str(path), "--path", "ideal", "--controller", "smc-bl", "--draw", "2", "--seed", "8",
                     *vary, "--out", str(tmp_path / "re")]) == 0
    runs = {r["channel"]: r for r in json.loads((tmp_path / "re" / "results.json").read_text())["runs"]}
    for ch in ("z", "roll"):
        for name, want in swept["controllers"]["smc-bl"]["metrics"][ch].items():
            got = runs[ch]["metrics_truth"][name]
            assert (got is None and want is None) or math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12), (ch, name)
    drawn = (tmp_path / "re" / "short-roll-draw-2.toml").read_text()
    assert f"seed = {swept['seed']}" in drawn


def test_run_seed_and_vary_need_a_draw(capsys) -> None:
    assert cli.main(["run", "paper-z-step", "--path", "ideal", "--seed", "3"]) == 2
    assert "they need --draw K" in capsys.readouterr().err
