"""Disturbance models and their specifications."""

import math

import numpy as np
import pytest

from sitl_plant.disturbance import (
    DisturbanceError,
    StepGust,
    Turbulence,
    parse_wind_spec,
    wind_from_mapping,
)


def test_paper_preset_is_half_sine_at_half_hertz():
    w = wind_from_mapping({"preset": "paper"}, np.random.default_rng(0))
    for t in (0.1, 0.5, 1.3):
        a = w.accel(t)
        assert a[2] == pytest.approx(0.5 * math.sin(math.pi * t))
        assert a[3] == pytest.approx(0.5 * math.sin(math.pi * t))
        assert a[0] == a[1] == a[4] == a[5] == 0.0


def test_gust_ramps_with_one_minus_cosine():
    g = StepGust(magnitude=2.0, start_s=1.0, duration_s=2.0, rise_s=0.5)
    assert g.value(0.99) == 0.0
    assert g.value(1.25) == pytest.approx(1.0)
    assert g.value(2.0) == 2.0
    assert g.value(3.0) == 0.0


def test_turbulence_is_reproducible_from_its_seed_and_has_its_sigma():
    def series(seed):
        t = Turbulence(sigma=0.4, tau_s=0.2, rng=np.random.default_rng(seed))
        out = []
        for k in range(20000):
            out.append(t.value(k * 1e-3))
            t.advance(k * 1e-3, 1e-3)
        return np.array(out)

    a, b, c = series(5), series(5), series(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    longer = np.concatenate([series(s) for s in range(10)])
    assert longer.std() == pytest.approx(0.4, rel=0.1)


def test_cli_spec_parses_axes_and_rejects_garbage():
    rng = np.random.default_rng(0)
    w = parse_wind_spec("z=sine:0.5:0.5,roll=constant:0.1", rng)
    assert w.accel(0.5)[2] == pytest.approx(0.5)
    assert w.accel(0.0)[3] == pytest.approx(0.1)
    assert parse_wind_spec("paper:0.2", rng).accel(0.5)[2] == pytest.approx(0.2)
    assert parse_wind_spec("none", rng).is_calm
    with pytest.raises(DisturbanceError, match="unknown axis 'q'"):
        parse_wind_spec("q=constant:1", rng)
    with pytest.raises(DisturbanceError, match="must be numbers"):
        parse_wind_spec("z=sine:a:b", rng)
    with pytest.raises(DisturbanceError, match="kind must be one of"):
        parse_wind_spec("z=storm:1", rng)


def test_mapping_errors_name_the_field():
    rng = np.random.default_rng(0)
    with pytest.raises(DisturbanceError, match=r"wind\.z: sine needs frequency_hz"):
        wind_from_mapping({"z": {"kind": "sine", "amplitude": 1.0}}, rng)
    with pytest.raises(DisturbanceError, match=r"wind\.roll\.sigma must be a finite number"):
        wind_from_mapping({"roll": {"kind": "turbulence", "sigma": "x", "tau_s": 1.0}}, rng)
