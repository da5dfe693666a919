"""Without [model] the companion says loudly when the autopilot's vehicle is not the default one."""

from __future__ import annotations

import logging

import pytest

pytestmark = pytest.mark.sitl


def test_no_model_and_contradicting_parameters_warn_in_the_log_telemetry_and_report(fake_autopilot, mission_file,
                                                                                   companion, caplog):
    caplog.set_level(logging.WARNING, logger="companion.loop")
    fake = fake_autopilot("px4")
    fake.params.update({"MPC_THR_HOVER": 0.6, "SIH_MASS": 3.0})
    flight = companion(mission_file(0.2), fake)
    report = flight.result()
    assert report.model_warnings == ["MPC_THR_HOVER=0.6 means full thrust is 1.67 x the weight, the model "
                                     "(0.65 kg, thrust_max_n 18.03 N) has 2.83", "SIH_MASS=3 kg, the model has mass_kg 0.65"]
    logged = [r.getMessage() for r in caplog.records if r.levelname == "WARNING" and "vehicle model" in r.getMessage()]
    assert any("SIH_MASS=3 kg" in m for m in logged)
    events = [e for e in flight.sink.events if e[0] == "vehicle_model"]
    assert events and "SIH_MASS=3 kg" in events[0][2]


def test_a_described_vehicle_is_not_second_guessed(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("px4")
    fake.params.update({"MPC_THR_HOVER": 0.6, "SIH_MASS": 3.0})
    report = companion(mission_file(0.2, extra="[model]\nmass_kg = 0.65"), fake).result()
    assert report.model_warnings == []


def test_ardupilot_frame_class_that_is_not_a_quad_warns(fake_autopilot, mission_file, companion):
    fake = fake_autopilot("ardupilot")
    fake.params["FRAME_CLASS"] = 2
    report = companion(mission_file(0.2), fake).result()
    assert report.model_warnings == ["FRAME_CLASS=2 (hexa), the model is a quadrotor"]


def test_the_cli_summary_carries_the_warning_whatever_the_log_level(fake_autopilot, tmp_path, capsys):
    from companion import cli

    fake = fake_autopilot("px4")
    fake.params["SIH_MASS"] = 3.0
    path = tmp_path / "m.toml"
    path.write_text('name = "cli"\n[timing]\nduration_s = 0.2\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n')
    assert cli.main(["--connect", fake.companion_endpoint, "--mission", str(path), "--no-telemetry"]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines()[1:] == ["WARNING vehicle model: SIH_MASS=3 kg, the model has mass_kg 0.65"] and err == ""
