"""Memory of ``mission analyze`` over a long synthetic flight (in process, no sockets).

Feeds the analysis what a 600 s flight at 250 Hz publishes (a step and a truth
sample per tick, as JSON bytes, the events around them) and asks for the live
document once per second of flight, as ``mission analyze`` does. Prints the
process's resident memory (RSS) every minute of flight and the growth after the
first minute (target: <= 10 %)::

    python bench/analysis_memory.py [--duration 600] [--rate 250]
"""

from __future__ import annotations

import argparse
import json
import math
import time

from mission.analysis import Analysis


def rss_mb() -> float:
    """Resident memory of this process [MB] (Linux)."""
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def step_sample(seq: int, t_boot_ms: int, t: float, z: float, roll: float) -> dict:
    zero = {"e": 0.0, "s": 0.0, "s_dot": 0.0, "xi": 0.0, "omega": 0.0, "u": 0.0, "u_unsat": 0.0}
    return {"seq": seq, "t_boot_ms": t_boot_ms, "t_mission_s": t, "phase": "mission",
            "state": {"x_m": 0.0, "y_m": 0.0, "z_m": z, "vz_m_s": 0.0, "roll_rad": roll, "pitch_rad": 0.0,
                      "yaw_rad": 0.0, "p_rad_s": 0.0, "q_rad_s": 0.0, "r_rad_s": 0.0},
            "ref": {"z": [2.0, 0.0, 0.0], "roll": [0.1, 0.0, 0.0], "pitch": [0.0, 0.0, 0.0], "yaw": [0.0, 0.0, 0.0]},
            "channels": {c: dict(zero) for c in ("z", "roll", "pitch", "yaw")},
            "u": [6.4 + 0.1 * math.sin(t), 0.01 * math.cos(t), 0.0, 0.0],
            "setpoint": {"time_boot_ms": t_boot_ms, "type_mask": 128, "thrust": 0.5, "rates_frd_rad_s": [0, 0, 0]},
            "timing": {"dt_s": 0.004, "latency_us": 150.0}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=600.0, help="flight time [s] (default 600)")
    p.add_argument("--rate", type=float, default=250.0, help="control rate [Hz] (default 250)")
    args = p.parse_args()
    n = int(args.duration * args.rate)
    period_ms = 1000.0 / args.rate
    a = Analysis(1)
    boot0 = 10_000
    start = {"seq": 0, "t_boot_ms": boot0, "kind": "mission_start", "detail": "", "last_step_seq": None,
             "scenario": "bench", "controller": "itsmc3", "warmup_s": 5.0, "duration_s": args.duration - 10.0,
             "control_rate_hz": args.rate}
    a.feed("uav/1/companion/event", json.dumps(start).encode())
    base = rss_mb()
    print(f"RSS before the flight: {base:.1f} MB")
    marks: list[tuple[float, float]] = []
    wall0 = time.perf_counter()
    energy = 0.0
    per_second = int(args.rate)
    for k in range(n):
        t_boot = boot0 + round(k * period_ms)
        t = (t_boot - boot0) / 1000.0
        z = 2.0 * (1.0 - math.exp(-t)) + 0.01 * math.sin(13.0 * t)
        roll = 0.1 * (1.0 - math.exp(-3.0 * t))
        a.feed("uav/1/companion/step", json.dumps(step_sample(k, t_boot, t, z, roll)).encode())
        a.feed("uav/1/plant/truth", json.dumps({
            "seq": k, "t_boot_ms": t_boot, "position_m": [0.0, 0.0, z + 1e-3], "velocity_m_s": [0.0, 0.0, 0.0],
            "euler_rad": [roll, 0.0, 0.0], "rates_rad_s": [0.0, 0.0, 0.0], "rotors_rad_s": [400.0] * 4,
            "rotor_energy_j": energy, "wind": [0.0] * 6, "armed": True, "mode": "OFFBOARD"}).encode())
        energy += 0.4
        if k % per_second == per_second - 1:
            a.document(final=False)
        if k % (60 * per_second) == 60 * per_second - 1:
            marks.append((t, rss_mb()))
            print(f"t = {t:6.1f} s  RSS {marks[-1][1]:7.1f} MB  ({time.perf_counter() - wall0:5.1f} s wall)", flush=True)
    end = {"seq": 1, "t_boot_ms": boot0 + round(n * period_ms), "kind": "mission_end", "detail": "",
           "last_step_seq": n - 1}
    a.feed("uav/1/companion/event", json.dumps(end).encode())
    doc = a.document(final=True, reason="mission_end")
    (run,) = doc["runs"]
    print(f"final: {run['window']['samples']} samples in the window, complete {run['window']['complete']}, "
          f"z rms {run['metrics_estimate']['z']['rms']:.6g}; RSS {rss_mb():.1f} MB")
    if len(marks) >= 2:
        first, last = marks[0][1], marks[-1][1]
        print(f"growth after the first minute: {last - first:+.1f} MB ({100.0 * (last - first) / first:+.1f} %)")


if __name__ == "__main__":
    main()
