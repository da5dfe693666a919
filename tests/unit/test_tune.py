"""mission tune: a coordinate search over log-gains on the in-process path (small cases)."""

from __future__ import annotations

import tomllib

import pytest

from mission import cli, tune
from mission.scenario import from_mapping

# A short altitude hold in a strong, fast wind, flown with a k2 far below the bound
# k2 beta_min > L of docs/controller-derivation.md: what the search has to repair.
DOC = {
    "name": "weak-hold",
    "primary_channel": "z",
    "timing": {"duration_s": 3.0},
    "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 1.0}]},
    "controller": {"gains": {"itsmc3": {"z": {"k1": 1.0, "k2": 0.5, "k3": 0.5}}}},
}
SET = tune.UncertaintySet(mass=0.2, inertia=0.0, wind_amplitude=(1.0, 1.0), wind_frequency_hz=(1.0, 1.0))


def _tune(**kw):
    return tune.tune(DOC, "weak-hold", "itsmc3", draws=2, quantile=1.0, tv_budget=0.05, seed=3, uncertainty=SET,
                     max_evals=kw.pop("max_evals", 8), **kw)


def test_the_search_lowers_the_worst_error_within_the_tv_budget_and_writes_a_loadable_snippet(tmp_path):
    r = _tune()
    assert r.channel == "z" and r.evaluations <= 8 and r.history[0] == r.start
    assert r.best.error < 0.5 * r.start.error
    assert r.best.tv_ratio <= 0.05
    assert set(r.best.gains) == {"c2", "k1", "k2", "k3"}
    # Every candidate stayed within a factor 4 of the start.
    for ev in r.history:
        for name, v in ev.gains.items():
            assert r.start.gains[name] / 4.0 - 1e-12 <= v <= r.start.gains[name] * 4.0 + 1e-12
    # The snippet plugs into the scenario file and gives back the best gains.
    path = tune.write(r, tmp_path)
    snippet = tomllib.loads(path.read_text())
    assert snippet == {"controller": {"gains": {"itsmc3": {"z": r.best.gains}}}}
    merged = {**DOC, "controller": snippet["controller"]}
    z = from_mapping(merged).gains("itsmc3").z
    assert {n: getattr(z, n) for n in r.best.gains} == r.best.gains
    assert (tmp_path / "tune.json").is_file()
    # Same seed, same draws, same answer.
    assert _tune().best == r.best


@pytest.mark.parametrize("kw, message", [
    ({"draws": 0}, r"--draws must be an integer >= 1, got 0"),
    ({"quantile": 0.0}, r"--quantile must be in \(0, 1\], got 0\.0"),
    ({"tv_budget": -1.0}, r"--tv-budget must be a number > 0"),
    ({"controller": "lqr"}, r"--controller must be one of"),
])
def test_bad_options_are_refused_naming_the_option(kw, message):
    args = {"controller": "itsmc3", "draws": 2, "quantile": 1.0, "tv_budget": 0.05} | kw
    with pytest.raises(tune.TuneError, match=message):
        tune.tune(DOC, "weak-hold", args["controller"], args["draws"], args["quantile"], args["tv_budget"])


def test_a_bad_uncertainty_set_and_range_are_refused():
    with pytest.raises(tune.TuneError, match=r"uncertainty mass must be a fraction in \[0, 1\), got 1\.5"):
        tune.UncertaintySet(mass=1.5)
    with pytest.raises(tune.TuneError, match=r"uncertainty wind_frequency_hz must be a range LO:HI"):
        tune.UncertaintySet(wind_frequency_hz=(1.0, 0.5))
    with pytest.raises(tune.TuneError, match=r"--wind-amplitude must be LO:HI, got 'a:b'"):
        tune.parse_range("a:b", "--wind-amplitude")


def test_the_command_line_reports_a_bad_option_with_exit_2(capsys):
    assert cli.main(["tune", "paper-z-step", "--quantile", "2"]) == 2
    assert "--quantile must be in (0, 1], got 2.0" in capsys.readouterr().err
