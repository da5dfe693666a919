"""What Zenoh telemetry costs the control loop: per-step latency with it off and on.

A synthetic companion loop runs at 250 Hz and 1 kHz: a stand-in for the plant (its
own process) sends a datagram per tick stamped with its send time; the loop wakes on
it, runs the real controller step (companion.control.flight, four channels), builds
the full step sample of companion.telemetry, sends a setpoint datagram back and then
hands the sample to the telemetry sink, as the companion's loop does. Two figures
per step: *latency*, from the tick's stamp to the setpoint sent (CLOCK_MONOTONIC,
shared by the processes), i.e. what the vehicle sees, wake-up included; and *busy*,
the loop thread's time from waking to being ready for the next tick (telemetry
hand-off included).

Configurations, interleaved in rounds so that drift in the machine's load spreads
over all of them:

    off      NullTelemetry
    off-b    NullTelemetry again: the spread between off and off-b is the noise floor
    none     ZenohTelemetry, nobody subscribed
    fast     ZenohTelemetry, a subscriber process decoding every sample
    slow     ZenohTelemetry, a subscriber process whose callback sleeps 20 ms per sample
             in Zenoh's receiving thread; a burst of samples sent first fills the
             socket buffers, so the link is backed up into the publisher (its
             thread blocked in put(), its queue filling, then dropping) throughout

Requirement: with telemetry on and a slow or absent subscriber, the latency's
p50/p90/p99 stay within 10 % of telemetry off. The max is printed but is the OS's.
On a shared machine the figures move with the other load: use several rounds.

    python bench/telemetry_overhead.py [--seconds 1.5] [--rounds 10] [--rates 250,1000]
"""

from __future__ import annotations

import argparse
import logging
import math
import socket
import struct
import subprocess
import sys
import time

from companion.control import flight
from companion.control.common import Reference
from companion.telemetry import NullTelemetry, TelemetrySink, ZenohTelemetry

TICKER = r"""
import socket, struct, sys, time
rate, port, seconds = float(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
period = 1.0 / rate
n = int(seconds * rate)
t0 = time.perf_counter() + 0.05
for k in range(n + 1):
    left = t0 + k * period - time.perf_counter()
    if left > 0:
        time.sleep(left)
    s.sendto(struct.pack("<qq", k if k < n else -1, time.perf_counter_ns()), ("127.0.0.1", port))
"""

SUBSCRIBER = r"""
import json, sys, time, zenoh
endpoint, mode = sys.argv[1], sys.argv[2]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
count = 0
def slow(sample):
    time.sleep(0.02)
with zenoh.open(conf) as session:
    if mode == "slow":  # run in Zenoh's receiving thread, so the sleep holds the link
        sub = session.declare_subscriber("uav/**", zenoh.handlers.Callback(slow, indirect=False))
    else:
        sub = session.declare_subscriber("uav/**", zenoh.handlers.FifoChannel(1 << 15))
    token = session.liveliness().declare_token("uav/monitor/bench-%s/%s" % (mode, session.info.zid()))
    if mode == "slow":
        sys.stdin.read()
    else:
        import threading
        threading.Thread(target=lambda: (sys.stdin.read(), sub.undeclare()), daemon=True).start()
        for sample in sub:
            json.loads(sample.payload.to_bytes())
            count += 1
print(count, flush=True)
"""

CONFIGS = ("off", "off-b", "none", "fast", "slow")
PREFILL = 12000
"""Samples sent ahead of the slow subscriber's run (~20 MB, more than the socket buffers)."""


def step_sample(seq: int, rate: float, meas: flight.VehicleState, ref: flight.FlightReference,
                cmd: flight.FlightCommand) -> dict:
    """The step sample of companion.telemetry's schema."""
    t_boot_ms = 1000 + round(1000 * seq / rate)
    return {
        "seq": seq, "t_boot_ms": t_boot_ms, "t_mission_s": seq / rate, "phase": "mission",
        "state": {"x_m": 0.0, "y_m": 0.0, "z_m": meas.z_m, "vz_m_s": meas.vz_m_s, "roll_rad": meas.roll_rad,
                  "pitch_rad": meas.pitch_rad, "yaw_rad": meas.yaw_rad, "p_rad_s": meas.p_rad_s,
                  "q_rad_s": meas.q_rad_s, "r_rad_s": meas.r_rad_s},
        "ref": {c: [r.x, r.x_dot, r.x_ddot] for c, r in zip(flight.CHANNELS, ref)},
        "channels": {c: {"e": ch.e, "s": ch.s, "s_dot": ch.s_dot, "xi": ch.xi, "omega": ch.omega, "u": ch.u,
                         "u_unsat": ch.u_unsat} for c, ch in zip(flight.CHANNELS, cmd.channels)},
        "u": list(cmd.u),
        "setpoint": {"time_boot_ms": t_boot_ms, "type_mask": 128, "thrust": cmd.u[0] / 12.75,
                     "rates_frd_rad_s": [meas.p_rad_s, -meas.q_rad_s, -meas.r_rad_s]},
        "timing": {"dt_s": 1.0 / rate, "latency_us": 100.0},
    }


def _example() -> tuple[flight.VehicleState, flight.FlightReference, flight.FlightCommand]:
    gains = flight.FlightGains.default("itsmc3")
    meas = flight.VehicleState(4.9, 0.1, -0.3, 0.0, 0.0, 0.01, 0.0, 0.0)
    ref = flight.FlightReference(Reference(5.0), Reference(-0.3))
    cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, 0.001)
    return meas, ref, cmd


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_loop(rate: float, seconds: float, sink: TelemetrySink) -> tuple[list[float], list[float]]:
    """One run of the synthetic loop: per-step latency and busy time [us]."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    ticker = subprocess.Popen([sys.executable, "-c", TICKER, str(rate), str(sock.getsockname()[1]), str(seconds)])
    gains = flight.FlightGains.default("itsmc3")
    model = flight.VehicleModel()
    state = flight.initial_state(gains)
    ref = flight.FlightReference(Reference(5.0, 0.0, 0.0), Reference(-0.3))
    latency, busy = [], []
    try:
        while True:
            data, addr = sock.recvfrom(64)
            woke = time.perf_counter_ns()
            k, stamp_ns = struct.unpack("<qq", data)
            if k < 0:
                break
            z = 5.0 - 0.5 * math.exp(-k / rate)
            meas = flight.VehicleState(z, 0.1, -0.3 + 0.01 * math.sin(k / rate), 0.0, 0.0, 0.01, 0.0, 0.0)
            cmd, state = flight.step(gains, model, state, meas, ref, 1.0 / rate)
            sample = step_sample(k, rate, meas, ref, cmd)
            sock.sendto(b"setpoint", addr)
            sent = time.perf_counter_ns()
            sink.step(sample)
            latency.append((sent - stamp_ns) / 1000.0)
            busy.append((time.perf_counter_ns() - woke) / 1000.0)
    finally:
        ticker.wait(10)
        sock.close()
    skip = int(0.5 * rate)  # the first half second warms caches and links
    return latency[skip:], busy[skip:]


def percentile(sorted_v: list[float], q: float) -> float:
    return sorted_v[min(len(sorted_v) - 1, int(q * len(sorted_v)))]


def run_config(config: str, rate: float, seconds: float) -> tuple[list[float], list[float], str]:
    if config.startswith("off"):
        return (*run_loop(rate, seconds, NullTelemetry()), "")
    port = free_port()
    tel = ZenohTelemetry(1, listen=[f"tcp/127.0.0.1:{port}"])
    sub = None
    try:
        if config in ("fast", "slow"):
            sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, f"tcp/127.0.0.1:{port}", config],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 20
            while not any(f"bench-{config}" in m for m in tel.monitors(0.3)):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{config} subscriber did not appear")
        if config == "slow":
            burst = step_sample(0, rate, *_example())
            for _ in range(PREFILL):
                tel.step(dict(burst))
        latency, busy = run_loop(rate, seconds, tel)
    finally:
        tel.close(flush_timeout_s=1.0)
        received = ""
        if sub is not None:
            out, _ = sub.communicate("", timeout=30)
            received = out.strip()
    s = tel.stats()
    note = f"{s.published}/{s.handed} published, {s.dropped} dropped, queue max {s.queue_high_water}"
    if config == "fast":
        note += f", {received} received"
    return latency, busy, note


def table(name: str, values: dict[str, list[float]]) -> list[tuple[str, bool]]:
    """Print one distribution table; returns (config, within 10 % of off) for none/slow."""
    print(f"{name:8s} {'steps':>7s} {'p50':>7s} {'p90':>7s} {'p99':>7s} {'max':>8s}   vs off (p50 / p90 / p99)")
    qs = (0.5, 0.9, 0.99)
    ref = sorted(values["off"])
    verdict = []
    for c in CONFIGS:
        v = sorted(values[c])
        q = [percentile(v, p) for p in qs]
        ratio = [qi / percentile(ref, p) - 1.0 for qi, p in zip(q, qs)]
        rel = "" if c == "off" else " / ".join(f"{100 * r:+5.1f}%" for r in ratio)
        print(f"  {c:6s} {len(v):7d} {q[0]:7.1f} {q[1]:7.1f} {q[2]:7.1f} {v[-1]:8.1f}   {rel}")
        if c in ("none", "slow"):
            verdict.append((c, all(r <= 0.10 for r in ratio)))
    return verdict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=1.5, help="seconds per configuration and round")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--rates", default="250,1000")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the slow subscriber's unsent samples are counted below
    for rate in (float(r) for r in args.rates.split(",")):
        latency: dict[str, list[float]] = {c: [] for c in CONFIGS}
        busy: dict[str, list[float]] = {c: [] for c in CONFIGS}
        notes: dict[str, list[str]] = {c: [] for c in CONFIGS}
        for _ in range(args.rounds):
            for c in CONFIGS:
                lat, b, note = run_config(c, rate, args.seconds)
                latency[c] += lat
                busy[c] += b
                notes[c].append(note)
        print(f"\n{rate:g} Hz loop, {args.rounds} rounds x {args.seconds:g} s per configuration [us]")
        verdict = table("latency", latency)
        table("busy", busy)
        for c in CONFIGS[2:]:
            print(f"  {c}: " + "; ".join(notes[c]))
        print("requirement (latency p50/p90/p99 within 10 % of off, slow or absent subscriber): "
              + ", ".join(f"{c} {'met' if ok else 'NOT met'}" for c, ok in verdict))


if __name__ == "__main__":
    main()
