"""Reaction latency of the companion: ATTITUDE received -> SET_ATTITUDE_TARGET sent.

A scripted PX4-like autopilot (tests/sitl/fake_autopilot.py, in its own process)
streams ATTITUDE and LOCAL_POSITION_NED over loopback UDP at the control rate in
real time; the companion flies the paper's altitude step against it in this
process and the distribution of the latency it measured on every controller step
is printed (p50, p90, p99, max). Targets: p50 <= 100 us, p99 <= 500 us at 250 Hz
with telemetry on.

Runs: telemetry off, on with no subscriber, and on with a slow subscriber (a
separate process whose callback sleeps 5 ms per sample, so it can never keep up;
companion.telemetry's ZenohTelemetry on a loopback session), interleaved
over several rounds so that the machine's drift falls on all three alike, and
the medians over rounds are reported. Each with the autopilot sleeping between
messages (the companion's sendto then pays the kernel's wake-up of a process on
the same machine) or awake (polling, as a flight controller on its own processor
is), and the companion sleeping until data arrives (default) or busy-polling
(--busy-poll). ``--cpu N``: the scripted autopilot and the companion's control loop
on CPU N (a message and its answer then change hands on one CPU). A profile of the
hot path (decode, pairing, controller + actuation, encode) comes first.

    python bench/companion_latency.py [--seconds S] [--rounds N] [--rate HZ] [--controller NAME] [--cpu N]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import socket
import statistics
import subprocess
import sys
import time
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the scripted autopilot lives with the tests

from companion import telemetry  # noqa: E402
from companion.autopilots import PX4  # noqa: E402
from companion.control.flight import CONTROLLER_NAMES  # noqa: E402
from companion.loop import CompanionConfig, fly  # noqa: E402
from companion.mavlink_io import MavlinkCodec, mavlink  # noqa: E402
from companion.mission_file import Mission, from_mapping  # noqa: E402
from companion.tick import Counters, FlightComputer, StateAligner  # noqa: E402

P50_TARGET_US = 100.0
P99_TARGET_US = 500.0
"""The reaction latency's targets [us] at 250 Hz with telemetry on (the companion sleeping)."""


def _autopilot(conn, seconds: float, spin: bool, cpu_n: int | None) -> None:
    from tests.sitl.fake_autopilot import FakeAutopilot, wait_until

    if cpu_n is not None:
        os.sched_setaffinity(0, {cpu_n})  # the whole autopilot process, before its threads start

    with FakeAutopilot("px4", heartbeat_hz=1.0, land_time_ms=300, spin=spin) as fake:
        fake.position_ned = [0.0, 0.0, -5.0]
        conn.send(fake.companion_endpoint)
        wait_until(lambda: conn.poll(), seconds + 60.0, "the end of the flight")


def _mission(seconds: float, rate_hz: float) -> Mission:
    return from_mapping({"name": "latency", "timing": {"duration_s": seconds, "control_rate_hz": rate_hz},
                         "reference": {"z": [{"kind": "step", "at_s": 0.0, "value": 5.0}]}}, "<bench>")


def profile(mission: Mission, controller: str) -> None:
    """Mean cost of each hot-path stage, hot (back-to-back calls)."""
    n = 20000
    tx = mavlink.MAVLink(None, 1, 1)
    codec = MavlinkCodec(1, 191)
    att = tx.attitude_encode(1004, 0.01, 0.02, 0.03, 0.1, 0.2, 0.3).pack(tx)
    lpn = tx.local_position_ned_encode(1000, 0.1, 0.2, -1.0, 0.0, 0.0, -0.5).pack(tx)
    counters = Counters()
    aligner = StateAligner(counters, mission.timing.stale_s)
    aligner.position(codec.decode(lpn, True)[0])
    att_msg = codec.decode(att, True)[0]

    def align():
        aligner._last_attitude_ms = None  # the same message again, as if new
        return aligner.attitude(att_msg)

    params = dict(PX4.optional_params, MPC_THR_HOVER=0.32)
    computer = FlightComputer(mission, controller, 0.32, PX4.rate_loop(params, mission.torque_scale_n_m), counters)
    tick = align()
    stages = {
        "decode ATTITUDE": lambda: codec.decode(att, True),
        "predict LOCAL_POSITION_NED": align,
        "controller + actuation + safety": lambda: computer.step(tick, 1.0, 0.004, 0.004, False),
        "encode SET_ATTITUDE_TARGET": lambda: codec.set_attitude_target_rates(1000, 1, 1, (0.1, 0.2, 0.3), 0.5),
    }
    print(f"hot path ({controller}), mean of {n} calls:")
    total = 0.0
    for name, fn in stages.items():
        us = timeit.timeit(fn, number=n) / n * 1e6
        total += us
        print(f"  {name:34s} {us:6.1f} us")
    print(f"  {'total':34s} {total:6.1f} us  (+ one sendto)")


SLOW_SUBSCRIBER = """
import signal, sys, threading, time, zenoh
conf = zenoh.Config()
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", '["tcp/127.0.0.1:%d"]' % int(sys.argv[1]))
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
with zenoh.open(conf) as session:
    sub = session.declare_subscriber("uav/**", lambda sample: time.sleep(0.005))
    token = session.liveliness().declare_token("uav/monitor/slow/" + str(session.info.zid()))
    stop.wait()
"""


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _slow_subscriber(sink: telemetry.ZenohTelemetry, port: int) -> subprocess.Popen:
    """A subscriber to uav/** that takes 5 ms per sample; returns once the publisher sees it."""
    proc = subprocess.Popen([sys.executable, "-c", SLOW_SUBSCRIBER, str(port)])
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if any("/slow/" in k for k in sink.monitors(0.5)):
            return proc
    proc.kill()
    raise SystemExit("the slow subscriber did not appear")


def _one(mission: Mission, controller: str, mode: str, busy: bool, spins: bool,
         cpu_n: int | None = None) -> dict[str, float]:
    """One run with telemetry ``off``, ``on`` (no subscriber) or with a ``slow sub``scriber."""
    port = _free_tcp_port()
    sink = telemetry.NullTelemetry() if mode == "off" else telemetry.ZenohTelemetry(
        sysid=1, listen=[f"tcp/127.0.0.1:{port}"])
    slow = _slow_subscriber(sink, port) if mode == "slow sub" else None
    try:
        return run(mission, controller, sink, busy, spins, cpu_n)
    finally:
        sink.close()
        if slow is not None:
            slow.terminate()
            slow.wait(timeout=10)


def run(mission: Mission, controller: str, sink: telemetry.TelemetrySink, busy_poll: bool,
        autopilot_spins: bool, cpu_n: int | None = None) -> dict[str, float]:
    """Fly ``mission`` against the scripted autopilot; the latency distribution [us], the step count and
    the companion's CPU per step [us] (this process: every thread, Zenoh's included; start-up and
    landing included)."""
    parent, child = mp.Pipe()
    proc = mp.get_context("spawn").Process(target=_autopilot, daemon=True,
                                           args=(child, mission.timing.total_s, autopilot_spins, cpu_n))
    proc.start()
    try:
        endpoint = parent.recv()
        config = CompanionConfig(endpoint=endpoint, controller=controller, busy_poll=busy_poll, cpu=cpu_n)
        cpu0 = time.process_time()
        report = fly(mission, config, sink)
        cpu_s = time.process_time() - cpu0
    finally:
        parent.send("done")
        proc.join(timeout=10.0)
        if proc.is_alive():
            proc.kill()
    lat = report.latency_percentiles_us()
    lat["steps"] = report.steps
    lat["cpu"] = 1e6 * cpu_s / max(1, report.steps)
    return lat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="mission duration per run (default 4)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of off / on / slow subscriber (default 5)")
    ap.add_argument("--rate", type=float, default=250.0, help="control rate (default 250 Hz)")
    ap.add_argument("--controller", default="itsmc3", choices=CONTROLLER_NAMES)
    ap.add_argument("--cpu", type=int, metavar="N",
                    help="the scripted autopilot and the companion's control loop (its --cpu) on CPU N")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # keep the table readable (stale-state warnings on a busy machine)
    mission = _mission(args.seconds, args.rate)
    profile(mission, args.controller)
    print(f"\nreaction latency at {args.rate:g} Hz, {args.rounds} interleaved rounds of {args.seconds:g} s per "
          "configuration; medians over the rounds (us):")
    print(f"  {'autopilot':9s} {'companion':10s} {'telemetry':9s} {'steps':>6s} {'p50':>7s} {'p90':>7s} {'p99':>7s} "
          f"{'max':>7s} {'cpu/step':>8s}")
    modes = ("off", "on", "slow sub")
    for spins, busy in ((False, False), (True, False), (True, True)):
        results: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
        for rnd in range(args.rounds):
            for mode in modes[rnd % 3:] + modes[:rnd % 3]:  # rotate the order, round by round
                results[mode].append(_one(mission, args.controller, mode, busy, spins, args.cpu))
        off = {k: statistics.median(r[k] for r in results["off"]) for k in ("p50", "p90", "p99", "max")}
        for mode in modes:
            med = {k: statistics.median(r[k] for r in results[mode]) for k in ("p50", "p90", "p99", "max", "cpu")}
            steps = sum(r["steps"] for r in results[mode])
            rel = "" if mode == "off" else "  vs off: " + " ".join(
                f"{k} {100.0 * (med[k] / off[k] - 1.0):+.0f}%" for k in ("p50", "p90", "p99"))
            met = mode != "off" and med["p50"] <= P50_TARGET_US and med["p99"] <= P99_TARGET_US
            print(f"  {'awake' if spins else 'sleeps':9s} {'busy-poll' if busy else 'sleeps':10s} "
                  f"{mode:9s} {steps:6d} {med['p50']:7.1f} {med['p90']:7.1f} {med['p99']:7.1f} "
                  f"{med['max']:7.1f} {med['cpu']:8.0f}{rel}{'  targets met' if met else ''}")
    print("autopilot 'sleeps': it waits in select() between messages, so the companion's sendto pays for waking")
    print("it (same machine); 'awake': it polls, as a flight controller on its own processor never needs waking.")
    print("cpu/step: the companion process's CPU time per controller step [us] (all its threads).")
    print(f"telemetry on = ZenohTelemetry on a loopback session; targets p50 <= {P50_TARGET_US:g} us, "
          f"p99 <= {P99_TARGET_US:g} us,")
    print("and with telemetry on (slow or absent subscriber) within 10 % of telemetry off.")


if __name__ == "__main__":
    main()
