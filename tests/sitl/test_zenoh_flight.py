"""Zenoh telemetry end to end: a synthetic lockstep flight and subscriber processes.

Run as a script (``python -m tests.sitl.test_zenoh_flight publish ...``) this module is
the publishing side: it flies a scenario in process (``--seconds``, the real controller on the
rigid body, as the ideal path does), publishes every control step through
``ZenohTelemetry`` and the plant's truth through ``PlantTelemetry``, and paces each
step with a UDP round trip to a stand-in for the plant, as a lockstep run waits for
the plant's next state. It writes the in-process metrics of its own Trace and its
publisher statistics to ``--out``. The tests start it and the ``mission analyze`` /
``mission record`` commands as separate processes on loopback ports.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.sitl.zenoh_router import ROUTER

ROOT = Path(__file__).resolve().parents[2]
MISSION = [sys.executable, "-c", "from mission.cli import entry; entry()"]
WARMUP_S = 8.0
"""Of the synthetic flight, the climb before the measured window [s] (paper-roll-step's roll step is at 8 s)."""
FLIGHT_S = 12.0
"""The synthetic flights' length [s of simulated time]: the climb and 4 s of the roll step's response,
so every metric of the window is compared. Delivery over a whole 60 s lockstep flight at 250 Hz and
1 kHz, through the real plant and companion, is tests/sitl/test_mission_e2e.py's."""
PREFLIGHT_STEPS = 10
ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, addr = s.recvfrom(64)
    s.sendto(data, addr)
"""


# ---------------------------------------------------------------------------------
# The publishing side (script mode)
# ---------------------------------------------------------------------------------
def step_sample(seq, t_boot_ms, t_mission_s, phase, meas, ref, cmd, dt_s, latency_us):
    """A step sample in the documented schema."""
    from companion.control.flight import CHANNELS

    u1 = cmd.u[0]
    return {
        "seq": seq, "t_boot_ms": t_boot_ms, "t_mission_s": t_mission_s, "phase": phase,
        "state": {"x_m": 0.0, "y_m": 0.0, "z_m": meas.z_m, "vz_m_s": meas.vz_m_s, "roll_rad": meas.roll_rad,
                  "pitch_rad": meas.pitch_rad, "yaw_rad": meas.yaw_rad, "p_rad_s": meas.p_rad_s,
                  "q_rad_s": meas.q_rad_s, "r_rad_s": meas.r_rad_s},
        "ref": {c: [r.x, r.x_dot, r.x_ddot] for c, r in zip(CHANNELS, ref)},
        "channels": {c: {"e": ch.e, "s": ch.s, "s_dot": ch.s_dot, "xi": ch.xi, "omega": ch.omega, "u": ch.u,
                         "u_unsat": ch.u_unsat} for c, ch in zip(CHANNELS, cmd.channels)},
        "u": list(cmd.u),
        "setpoint": {"time_boot_ms": t_boot_ms, "type_mask": 128, "thrust": min(1.0, max(0.0, u1 / 12.75)),
                     "rates_frd_rad_s": [meas.p_rad_s, -meas.q_rad_s, -meas.r_rad_s]},
        "timing": {"dt_s": dt_s, "latency_us": latency_us},
    }


def _wait_monitors(sinks, roles, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(all(any(f"/{role}/" in k for k in sink.monitors(0.3)) for role in roles) for sink in sinks):
            return
    raise SystemExit(f"subscribers {roles} did not appear within {timeout_s} s")


def fly(scenario, tel, plant, pace, progress=0):
    """Fly ``scenario`` in process, publishing as it goes; returns (metrics, steps, step() durations).

    ``pace()`` is called once per control step where a lockstep companion waits for
    the plant's next state.
    """
    import numpy as np

    from companion.control import flight
    from mission.inprocess import measure
    from mission.trace import Trace
    from sitl_plant.telemetry import truth_from_vehicle
    from sitl_plant.vehicle import Vehicle

    timing = scenario.timing
    vehicle = Vehicle(scenario.true_vehicle, scenario.make_wind(np.random.default_rng(scenario.seed)), dt_s=1e-3)
    name = scenario.controller
    gains, model = scenario.gains(name), scenario.model
    state = flight.initial_state(gains)
    refs = [scenario.references[c] for c in flight.CHANNELS]
    n_sub = timing.physics_per_control
    dt_c = n_sub / timing.physics_rate_hz
    period_ms = round(dt_c * 1000)
    n_ctrl = round(timing.total_s / dt_c)
    boot0 = 1000
    trace = Trace()
    calls = []

    def publish(sample):
        a = time.perf_counter()
        tel.step(sample)
        calls.append(time.perf_counter() - a)

    hover = flight.FlightReference(*(r.at(0.0) for r in refs))
    for k in range(PREFLIGHT_STEPS):  # on the ground before the mission: no mission time yet
        meas = measure(vehicle)
        cmd, _ = flight.step(gains, model, flight.initial_state(gains), meas, hover, 0.0)
        publish(step_sample(k, boot0 - (PREFLIGHT_STEPS - k) * period_ms, None, "preflight", meas, hover, cmd,
                            dt_c, 0.0))
    tel.event("mission_start", boot0, "synthetic lockstep flight", scenario=scenario.name, controller=name,
              warmup_s=timing.warmup_s, duration_s=timing.duration_s, control_rate_hz=timing.control_rate_hz)
    for k in range(n_ctrl):
        t = k * dt_c
        t_boot = boot0 + k * period_ms
        meas = measure(vehicle)
        ref = flight.FlightReference(*(r.at(t) for r in refs))
        cmd, state = flight.step(gains, model, state, meas, ref, dt_c if k else 0.0)
        trace.append(t, {"z": meas.z_m, "roll": meas.roll_rad, "pitch": meas.pitch_rad, "yaw": meas.yaw_rad},
                     {"z": ref.z.x, "roll": ref.roll.x, "pitch": ref.pitch.x, "yaw": ref.yaw.x}, cmd.u,
                     vehicle.rotor_energy_j)
        plant.truth(truth_from_vehicle(vehicle, t_boot, True, "OFFBOARD"))
        pace()
        publish(step_sample(PREFLIGHT_STEPS + k, t_boot, t, "mission", meas, ref, cmd, dt_c, 120.0))
        if progress and (k + 1) % progress == 0:
            print(f"seq {PREFLIGHT_STEPS + k}", flush=True)
        for _ in range(n_sub):
            vehicle.step_wrench(cmd.u)
    t_end = boot0 + n_ctrl * period_ms
    plant.truth(truth_from_vehicle(vehicle, t_end, True, "OFFBOARD"))
    tel.event("mission_end", t_end, "window over")
    m = trace.metrics(timing.warmup_s, timing.total_s, rotor_energy_end_j=vehicle.rotor_energy_j)
    return m, PREFLIGHT_STEPS + n_ctrl, calls


def publish_main(argv):
    from companion.telemetry import ZenohTelemetry
    from mission.scenario import Timing, find
    from sitl_plant.telemetry import PlantTelemetry

    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, required=True)
    ap.add_argument("--seconds", type=float, default=FLIGHT_S)
    ap.add_argument("--tel-listen", action="append", default=[])
    ap.add_argument("--tel-connect", action="append", default=[])
    ap.add_argument("--plant-listen", action="append", default=[])
    ap.add_argument("--plant-connect", action="append", default=[])
    ap.add_argument("--wait", default="", help="comma list of subscriber roles to wait for before flying")
    ap.add_argument("--progress", type=int, default=0, help="print 'seq N' every N steps")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)

    timing = Timing(warmup_s=WARMUP_S, duration_s=args.seconds - WARMUP_S, control_rate_hz=args.rate,
                    physics_rate_hz=1000.0)
    scenario = dataclasses.replace(find("paper-roll-step"), timing=timing)
    tel = ZenohTelemetry(1, connect=args.tel_connect, listen=args.tel_listen)
    plant = PlantTelemetry(1, connect=args.plant_connect, listen=args.plant_listen)
    echo = subprocess.Popen([sys.executable, "-c", ECHO], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
    try:
        if args.wait:
            _wait_monitors((tel, plant), args.wait.split(","))
        echo_addr = ("127.0.0.1", int(echo.stdout.readline()))
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def pace():  # the setpoint goes out; the plant stand-in answers with the next state
            udp.sendto(b"s", echo_addr)
            udp.recv(64)

        print("flying", flush=True)
        m, steps, calls = fly(scenario, tel, plant, pace, args.progress)
    finally:
        echo.kill()
        echo.wait(5)
        tel.close(flush_timeout_s=20.0)
        plant.close(flush_timeout_s=20.0)
    calls.sort()
    doc = {"metrics": {c: m[c].as_dict() for c in m}, "steps": steps,
           "stats": dataclasses.asdict(tel.stats()), "truth_published": plant.published,
           "truth_dropped": plant.dropped,
           "step_call_us": {"p50": 1e6 * statistics.median(calls), "p99": 1e6 * calls[int(0.99 * len(calls))],
                            "max": 1e6 * calls[-1]}}
    args.out.write_text(json.dumps(doc), encoding="utf-8")
    print("done", flush=True)
    return 0


# ---------------------------------------------------------------------------------
# Harness
# ---------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tcp(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Proc:
    """A child process whose stdout lines are collected by a thread."""

    def __init__(self, args, name, tmp: Path):
        self.name = name
        self.err_path = tmp / f"{name}.stderr"
        self._err = self.err_path.open("w")
        self.p = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=self._err, text=True,
                                  env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_line(self, pattern: str, timeout_s: float) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for line in self.lines:
                    m = rx.search(line)
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or (self.p.poll() is not None and not self._cond.wait(0.2)):
                    raise AssertionError(f"{self.name}: no line matching {pattern!r}; stdout:\n"
                                         + "\n".join(self.lines) + "\nstderr:\n" + self.err_path.read_text())
                self._cond.wait(min(left, 0.5))

    def finish(self, timeout_s: float) -> int:
        try:
            rc = self.p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.name} still running after {timeout_s} s; stdout:\n" + "\n".join(self.lines)
                                 + "\nstderr:\n" + self.err_path.read_text()) from None
        assert rc == 0, f"{self.name} exited {rc}; stderr:\n{self.err_path.read_text()}"
        return rc

    def stop(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._err.close()


@pytest.fixture
def procs(tmp_path):
    started: list[Proc] = []

    def start(args, name):
        p = Proc(args, name, tmp_path)
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()


def publisher_args(rate, out, *, tel_listen=(), tel_connect=(), plant_listen=(), plant_connect=(), wait="",
                   seconds=FLIGHT_S, progress=0):
    args = [sys.executable, "-m", "tests.sitl.test_zenoh_flight", "publish", "--rate", str(rate),
            "--seconds", str(seconds), "--out", str(out), "--wait", wait, "--progress", str(progress)]
    for flag, eps in (("--tel-listen", tel_listen), ("--tel-connect", tel_connect),
                      ("--plant-listen", plant_listen), ("--plant-connect", plant_connect)):
        for ep in eps:
            args += [flag, ep]
    return args


def zenoh_args(connect=(), listen=()):
    out = []
    for ep in connect:
        out += ["--zenoh-connect", ep]
    for ep in listen:
        out += ["--zenoh-listen", ep]
    return out


def read_mcap_steps(path: Path):
    """(step seqs, message counts per topic, channel info) of an MCAP file, via mcap.reader."""
    from mcap.reader import make_reader

    seqs, counts, channels = [], {}, {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            channels[channel.topic] = (channel.message_encoding, schema.encoding, schema.name)
            if channel.topic == "/uav/1/companion/step":
                obj = json.loads(message.data)
                assert message.publish_time == obj["t_boot_ms"] * 1_000_000
                seqs.append(obj["seq"])
    return seqs, counts, channels


def assert_metrics_equal(analysis_run, inprocess):
    for ch, m in inprocess.items():
        got = analysis_run["metrics_estimate"][ch]
        for k, v in m.items():
            if v is None:
                assert got[k] is None, (ch, k)
            else:
                assert got[k] == pytest.approx(v, rel=0, abs=1e-9), (ch, k, got[k], v)


def fly_with_subscribers(procs, tmp_path, rate, sub_connect, pub_kw, wait="analyze,record"):
    """Analysis and recorder processes, then the flight; returns (analysis doc, publisher doc, mcap path)."""
    analysis_out, mcap_out, pub_out = tmp_path / "analysis.json", tmp_path / "flight.mcap", tmp_path / "pub.json"
    pub = procs(publisher_args(rate, pub_out, wait=wait, **pub_kw), "publisher")
    ana = procs(MISSION + ["analyze", "--out", str(analysis_out), "--until-mission-end", "--timeout", "80"]
                + zenoh_args(sub_connect), "analyze")
    rec = procs(MISSION + ["record", "--out", str(mcap_out), "--until-mission-end", "--timeout", "80"]
                + zenoh_args(sub_connect), "record")
    pub.finish(80)
    ana.finish(30)
    rec.finish(30)
    return json.loads(analysis_out.read_text()), json.loads(pub_out.read_text()), mcap_out


def check_complete(doc, pub, mcap_path):
    n = pub["steps"]
    assert pub["stats"]["dropped"] == 0 and pub["stats"]["published"] == n
    gaps = doc["gaps"]["step"]
    assert (gaps["received"], gaps["missing"], gaps["late_start"], gaps["last_seq"]) == (n, 0, False, n - 1)
    assert doc["gaps"]["event"]["missing"] == 0 and doc["samples"]["event"] == 2
    assert doc["gaps"]["truth"]["missing"] == 0 and doc["samples"]["truth"] == pub["truth_published"]
    assert doc["reason"] == "mission_end"
    assert all(v == 0 for v in doc["refused"].values()) and doc["other_sysid"] == 0
    (run,) = doc["runs"]
    assert run["window"]["complete"] and run["window"]["samples"] == run["window"]["expected"]
    assert_metrics_equal(run, pub["metrics"])
    assert run["metrics_estimate"]["z"]["rotor_energy_j"] is not None
    seqs, counts, channels = read_mcap_steps(mcap_path)
    assert seqs == list(range(n))
    assert counts["/uav/1/plant/truth"] == pub["truth_published"] and counts["/uav/1/companion/event"] == 2
    assert channels["/uav/1/companion/step"] == ("json", "jsonschema", "companion.step")
    check_recording_reanalysed(mcap_path, run)


def check_recording_reanalysed(mcap_path, run):
    """The recorded run, fed again to the (streaming) analysis, has the batch metrics of its Trace."""
    from mcap.reader import make_reader

    from mission.analysis import Analysis
    from mission.sitl import read_trace

    again = Analysis(1)
    with mcap_path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            again.feed(channel.metadata["zenoh_key"], message.data)
    (streamed,) = again.document(final=True)["runs"]
    t0 = run["warmup_s"]
    batch = read_trace(mcap_path).metrics(t0, t0 + run["duration_s"])
    for ch, m in batch.items():
        for k, v in m.as_dict().items():
            if k == "rotor_energy_j":  # the batch Trace of the recording has no truth
                continue
            got = streamed["metrics_estimate"][ch][k]
            assert (got is None and v is None) or got == pytest.approx(v, rel=1e-9, abs=1e-9), (ch, k, got, v)


# ---------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------
@pytest.mark.sitl
@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_every_sample_reaches_analysis_and_recorder_and_metrics_match(procs, tmp_path, rate):
    tel, plant = free_port(), free_port()
    doc, pub, mcap_path = fly_with_subscribers(
        procs, tmp_path, rate, [tcp(tel), tcp(plant)],
        {"tel_listen": [tcp(tel)], "plant_listen": [tcp(plant)], "plant_connect": [tcp(tel)]})
    assert pub["steps"] == PREFLIGHT_STEPS + round(FLIGHT_S * rate)
    check_complete(doc, pub, mcap_path)




@pytest.mark.sitl
def test_the_same_flight_through_a_router(procs, tmp_path):
    port = free_port()
    router = procs([sys.executable, "-c", ROUTER, str(port)], "router")
    router.wait_line("router up", 10)
    ep = [tcp(port)]
    doc, pub, mcap_path = fly_with_subscribers(procs, tmp_path, 250.0, ep, {"tel_connect": ep, "plant_connect": ep})
    check_complete(doc, pub, mcap_path)


if __name__ == "__main__":
    if sys.argv[1:2] == ["publish"]:
        sys.exit(publish_main(sys.argv[2:]))
    sys.exit(f"usage: python -m {__spec__.name if __spec__ else 'test_zenoh_flight'} publish ...")
