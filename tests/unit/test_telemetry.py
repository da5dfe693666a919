"""Telemetry keys, encoding and session configuration (no sessions opened)."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest

from mavwire import schema
from mavwire import zenoh_session as zs
from mavwire.errors import TelemetryError
from sitl_plant import telemetry as plant_tm
from sitl_plant.airframe import QuadParams
from sitl_plant.disturbance import paper_wind
from sitl_plant.vehicle import Vehicle


def test_floats_survive_the_json_encoding_exactly():
    rng = random.Random(3)
    values = [rng.uniform(-1e3, 1e3) for _ in range(500)] + [1e-300, 5e-324, 1.7976931348623157e308, -0.0]
    payload, replaced = zs.encode({"v": values})
    assert not replaced
    assert json.loads(payload)["v"] == values


def test_non_finite_values_become_null_and_numpy_scalars_plain_numbers():
    payload, replaced = zs.encode({"a": [1.0, math.nan], "b": {"c": math.inf}, "n": np.float32(0.5), "i": np.int64(7)})
    assert replaced
    assert json.loads(payload) == {"a": [1.0, None], "b": {"c": None}, "n": 0.5, "i": 7}
    with pytest.raises(TypeError):
        zs.encode({"x": object()})


def test_nulls_are_not_counted_as_replaced_and_what_the_fast_encoder_cannot_hold_still_encodes():
    payload, replaced = zs.encode({"setpoint": None, "u": [1.0, None], "mode": "null"})
    assert not replaced and json.loads(payload) == {"setpoint": None, "u": [1.0, None], "mode": "null"}
    payload, replaced = zs.encode({"setpoint": None, "z": math.nan})
    assert replaced and json.loads(payload) == {"setpoint": None, "z": None}
    big = {"seq": 2 ** 70, 3: "an integer key"}  # beyond orjson: 64-bit integers, string keys
    payload, replaced = zs.encode(big)
    assert not replaced and json.loads(payload) == {"seq": 2 ** 70, "3": "an integer key"}


def test_keys_and_their_parsing():
    assert schema.step_key(3) == "uav/3/companion/step"
    assert schema.event_key(3) == "uav/3/companion/event"
    assert schema.truth_key(3) == "uav/3/plant/truth"
    assert schema.metrics_key(3) == "uav/3/analysis/metrics"
    assert schema.snapshot_key(3) == "uav/3/dashboard/snapshot"
    assert schema.parse_key("uav/12/plant/truth") == (12, "plant/truth")
    for bad in ("uav/x/companion/step", "uav/1/companion/steps", "uav/1/companion", "other/1/companion/step",
                "uav/1/dashboard/snapshot", "uav/1/companion/step/extra"):
        assert schema.parse_key(bad) is None, bad


def _conf(conf) -> dict:
    return {k: json.loads(conf.get_json(k)) for k in ("mode", "connect/endpoints", "listen/endpoints",
                                                       "scouting/multicast/enabled")}


def test_default_sessions_are_loopback_peers_without_multicast():
    assert _conf(zs.session_config(default_listen=[schema.COMPANION_ENDPOINT])) == {
        "mode": "peer", "connect/endpoints": [], "listen/endpoints": ["tcp/127.0.0.1:7447"],
        "scouting/multicast/enabled": False}
    assert _conf(plant_tm.session_config()) == {
        "mode": "peer", "connect/endpoints": ["tcp/127.0.0.1:7447"], "listen/endpoints": ["tcp/127.0.0.1:7448"],
        "scouting/multicast/enabled": False}


def test_given_endpoints_replace_the_defaults_and_one_connect_alone_means_client():
    for build in (lambda c, listen: zs.session_config(c, listen, default_listen=["tcp/127.0.0.1:7447"]),
                  lambda c, listen: plant_tm.session_config(c, listen)):
        assert _conf(build(["tcp/10.0.0.2:7447"], [])) == {
            "mode": "client", "connect/endpoints": ["tcp/10.0.0.2:7447"], "listen/endpoints": [],
            "scouting/multicast/enabled": False}
        got = _conf(build(["tcp/10.0.0.2:7447"], ["tcp/0.0.0.0:7450"]))
        assert got["mode"] == "peer" and got["listen/endpoints"] == ["tcp/0.0.0.0:7450"]
        got = _conf(build(["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"], []))  # one link to each subscriber
        assert got["mode"] == "peer" and got["listen/endpoints"] == []


def test_a_config_file_is_the_base_and_endpoints_override_it(tmp_path):
    f = tmp_path / "zenoh.json5"
    f.write_text('{mode: "client", connect: {endpoints: ["tcp/192.168.1.5:7447"]}, '
                 'scouting: {multicast: {enabled: false}}}')
    assert _conf(zs.session_config(config_file=str(f), default_listen=["tcp/127.0.0.1:7447"]))["connect/endpoints"] \
        == ["tcp/192.168.1.5:7447"]
    got = _conf(zs.session_config(["tcp/127.0.0.1:9000"], config_file=str(f)))
    assert got["mode"] == "client" and got["connect/endpoints"] == ["tcp/127.0.0.1:9000"]
    assert _conf(plant_tm.session_config(config_file=str(f)))["connect/endpoints"] == ["tcp/192.168.1.5:7447"]


def test_bad_configuration_is_one_clear_error(tmp_path):
    with pytest.raises(TelemetryError, match=r"zenoh connect endpoints \['bogus'\]: Endpoints must be") as e:
        zs.session_config(["bogus"])
    assert "\n" not in str(e.value) and "/root/" not in str(e.value)
    with pytest.raises(TelemetryError, match="No such file"):
        zs.session_config(config_file=str(tmp_path / "missing.json5"))
    (tmp_path / "bad.json5").write_text("{mode: ")
    with pytest.raises(TelemetryError, match="bad.json5"):
        zs.session_config(config_file=str(tmp_path / "bad.json5"))
    with pytest.raises(TelemetryError, match="Endpoints must be"):
        plant_tm.session_config(listen=["nope"])


def test_truth_samples_from_plain_values_and_from_the_vehicle():
    s = plant_tm.truth_sample(1234, (1, 2, 3), (0, 0, 0.5), (0.1, 0, 0), (0, 0, 0), (600, 601, 602, 603), 12.5,
                              (0, 0, 0.5, 0.5, 0, 0), True, "OFFBOARD")
    assert s == {"t_boot_ms": 1234, "position_m": [1.0, 2.0, 3.0], "velocity_m_s": [0.0, 0.0, 0.5],
                 "euler_rad": [0.1, 0.0, 0.0], "rates_rad_s": [0.0, 0.0, 0.0],
                 "rotors_rad_s": [600.0, 601.0, 602.0, 603.0], "rotor_energy_j": 12.5,
                 "wind": [0.0, 0.0, 0.5, 0.5, 0.0, 0.0], "armed": True, "mode": "OFFBOARD"}
    assert all(type(v) is float for v in s["position_m"])
    v = Vehicle(QuadParams(), paper_wind(), wind_start_s=None)
    assert plant_tm.truth_from_vehicle(v, 0, False, "AUTO_LOITER")["wind"] == [0.0] * 6
    v = Vehicle(QuadParams(), paper_wind(), wind_start_s=0.0)
    v.run((0.0,) * 4, 0.5)
    s = plant_tm.truth_from_vehicle(v, 500, True, "OFFBOARD")
    assert s["wind"][2] == pytest.approx(0.5 * math.sin(math.pi * 0.5)) and s["wind"][3] == s["wind"][2]
    assert s["rotor_energy_j"] == v.rotor_energy_j and s["position_m"] == list(v.position_m)


def test_schemas_describe_every_documented_field():
    assert set(schema.STEP_SCHEMA["properties"]) == {"seq", "t_boot_ms", "t_mission_s", "phase", "state", "ref",
                                                 "channels", "u", "setpoint", "timing"}
    assert set(schema.STEP_SCHEMA["properties"]["state"]["properties"]) == set(schema.STATE_FIELDS)
    assert set(schema.TRUTH_SCHEMA["properties"]) == set(plant_tm.truth_sample(
        0, (0,) * 3, (0,) * 3, (0,) * 3, (0,) * 3, (0,) * 4, 0, (0,) * 6, False, "")) | {"seq"}
    assert {"seq", "t_boot_ms", "kind", "detail", "last_step_seq"} <= set(schema.EVENT_SCHEMA["properties"])


def test_a_config_file_that_sets_only_security_keeps_the_loopback_defaults(tmp_path):
    f = tmp_path / "tls.json5"
    f.write_text('{transport: {link: {tls: {root_ca_certificate: "ca.pem", enable_mtls: true}}}}')
    for got in (_conf(zs.session_config(config_file=str(f), default_listen=[schema.COMPANION_ENDPOINT])),
                _conf(plant_tm.session_config(config_file=str(f)))):
        assert got["mode"] == "peer" and got["scouting/multicast/enabled"] is False
        assert got["listen/endpoints"] in (["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7448"])
    conf = zs.session_config(["tls/127.0.0.1:7447"], config_file=str(f))
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("mode")) == "client"
