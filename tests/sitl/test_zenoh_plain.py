"""A subscriber with nothing but eclipse-zenoh and json decodes the documented keys."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.sitl.test_zenoh_flight import free_port, step_sample, tcp

# Written from the key/schema list of the README (mavwire/schema.py),
# run in a child process that imports nothing of this project.
PLAIN_SUBSCRIBER = r'''
import json, sys
import zenoh

conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps(sys.argv[1:]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')


def number(v):
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def integer(v):
    return isinstance(v, int) and not isinstance(v, bool)


def numbers(v, n):
    return isinstance(v, list) and len(v) == n and all(number(x) for x in v)


def check_step(d):
    assert integer(d["seq"]) and integer(d["t_boot_ms"]) and number(d["t_mission_s"])
    assert isinstance(d["phase"], str)
    assert set(d["state"]) == {"x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
                               "p_rad_s", "q_rad_s", "r_rad_s"}
    assert all(number(v) for v in d["state"].values())
    for ch in ("z", "roll", "pitch", "yaw"):
        assert numbers(d["ref"][ch], 3)
        c = d["channels"][ch]
        assert set(c) == {"e", "s", "s_dot", "xi", "omega", "u", "u_unsat"} and all(number(v) for v in c.values())
    assert numbers(d["u"], 4)
    sp = d["setpoint"]
    assert sp is None or (integer(sp["time_boot_ms"]) and integer(sp["type_mask"]) and number(sp["thrust"])
                          and numbers(sp["rates_frd_rad_s"], 3))
    assert number(d["timing"]["dt_s"]) and number(d["timing"]["latency_us"])


def check_event(d):
    assert integer(d["seq"]) and integer(d["t_boot_ms"]) and isinstance(d["kind"], str)
    assert isinstance(d["detail"], str) and (d["last_step_seq"] is None or integer(d["last_step_seq"]))
    if d["kind"] == "mission_start":
        assert isinstance(d["scenario"], str) and isinstance(d["controller"], str)
        assert all(number(d[k]) for k in ("warmup_s", "duration_s", "control_rate_hz"))


def check_truth(d):
    assert integer(d["seq"]) and integer(d["t_boot_ms"])
    for name, n in (("position_m", 3), ("velocity_m_s", 3), ("euler_rad", 3), ("rates_rad_s", 3),
                    ("rotors_rad_s", 4), ("wind", 6)):
        assert numbers(d[name], n), name
    assert number(d["rotor_energy_j"]) and isinstance(d["armed"], bool) and isinstance(d["mode"], str)


checks = {"companion/step": check_step, "companion/event": check_event, "plant/truth": check_truth}
seen = {}
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("uav/**", zenoh.handlers.FifoChannel(1024))
    print("subscribed", flush=True)
    for sample in sub:
        parts = str(sample.key_expr).split("/")
        topic = "/".join(parts[2:])
        assert parts[0] == "uav" and parts[1] == "1" and topic in checks, str(sample.key_expr)
        assert str(sample.encoding) == "application/json", str(sample.encoding)
        value = json.loads(sample.payload.to_bytes().decode("utf-8"))
        checks[topic](value)
        seen[topic] = sorted(value)
        if len(seen) == len(checks):
            break
project = {name.split(".")[0] for name in sys.modules} & {"companion", "sitl_plant", "mission", "tests"}
assert not project, project
print(json.dumps(seen), flush=True)
'''


@pytest.mark.sitl
def test_a_plain_zenoh_script_decodes_every_documented_key(tmp_path):
    from companion.control import flight
    from companion.control.common import Reference
    from companion.telemetry import ZenohTelemetry
    from sitl_plant.telemetry import PlantTelemetry, truth_sample

    tel_port, plant_port = free_port(), free_port()
    tel = ZenohTelemetry(1, listen=[tcp(tel_port)])
    plant = PlantTelemetry(1, listen=[tcp(plant_port)], connect=[tcp(tel_port)])
    gains = flight.FlightGains.default("itsmc3")
    meas = flight.VehicleState(4.9, 0.1, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
    ref = flight.FlightReference(Reference(5.0), Reference(0.0))
    cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, 0.004)
    script = subprocess.Popen([sys.executable, "-c", PLAIN_SUBSCRIBER, tcp(tel_port), tcp(plant_port)],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        k = 0
        while script.poll() is None and time.monotonic() < deadline:
            t_boot = 1000 + 4 * k
            tel.step(step_sample(k, t_boot, 0.004 * k, "mission", meas, ref, cmd, 0.004, 150.0))
            plant.truth(truth_sample(t_boot, (0, 0, 4.9), (0, 0, 0.1), (0.01, 0, 0), (0, 0, 0), (600.0,) * 4,
                                     12.5, (0, 0, 0.5, 0.5, 0, 0), True, "OFFBOARD"))
            if k % 10 == 0:
                tel.event("mission_start", t_boot, "plain-script check", scenario="paper-z-step",
                          controller="itsmc3", warmup_s=0.0, duration_s=10.0, control_rate_hz=250.0)
            k += 1
            try:
                script.wait(0.02)
            except subprocess.TimeoutExpired:
                pass
        out, err = script.communicate(timeout=10)
    finally:
        if script.poll() is None:
            script.kill()
            script.wait(5)
        tel.close()
        plant.close()
    assert script.returncode == 0, err
    seen = json.loads(out.splitlines()[-1])
    assert seen["companion/step"] == sorted(["seq", "t_boot_ms", "t_mission_s", "phase", "state", "ref", "channels",
                                             "u", "setpoint", "timing"])
    assert {"seq", "t_boot_ms", "kind", "detail", "last_step_seq", "scenario", "warmup_s"} <= set(
        seen["companion/event"])
    assert seen["plant/truth"] == sorted(["seq", "t_boot_ms", "position_m", "velocity_m_s", "euler_rad",
                                          "rates_rad_s", "rotors_rad_s", "rotor_energy_j", "wind", "armed", "mode"])
