"""How long a 10 s flight takes in process: physics at 1 kHz, control at 250 Hz.

Flies the paper's altitude step (10 s of simulated time, 3-ITSMC) on the ideal path
several times and prints the wall-clock distribution and the real-time factor, plus
the cost of one physics step and one control step. Target: under 1 s per 10 s flight
on one core.

    python bench/inprocess_flight.py [--repeats N] [--controller NAME]
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit

from companion.control import flight
from companion.control.common import Reference
from mission.inprocess import fly_ideal
from mission.scenario import find
from sitl_plant import dynamics as dyn
from sitl_plant.airframe import QuadParams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--controller", default="itsmc3", choices=flight.CONTROLLER_NAMES)
    args = ap.parse_args()

    scenario = find("paper-z-step")
    sim_s = scenario.timing.total_s
    fly_ideal(scenario, args.controller)  # warm-up (imports, caches)
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fly_ideal(scenario, args.controller)
        walls.append(time.perf_counter() - t0)
    walls.sort()
    med = statistics.median(walls)
    print(f"{sim_s:g} s flight ({scenario.name}, {args.controller}), physics {scenario.timing.physics_rate_hz:g} Hz, "
          f"control {scenario.timing.control_rate_hz:g} Hz, {args.repeats} runs")
    print(f"wall s: min {walls[0]:.3f}  median {med:.3f}  max {walls[-1]:.3f}   (target < 1.0)")
    print(f"real-time factor (median): {sim_s / med:.1f}x")

    p = QuadParams()
    x = dyn.initial_state((0.0, 0.0, 5.0), omega_rad_s=p.hover_omega_rad_s)
    u = (p.mass_kg * p.gravity_m_s2, 0.001, 0.0, 0.0)
    n = 20000
    phys = min(timeit.repeat(lambda: dyn.rk4_step(x, u, p, 1e-3, wrench=u), number=n, repeat=5)) / n
    gains = flight.FlightGains.default(args.controller)
    model = flight.VehicleModel()
    state = flight.initial_state(gains)
    meas = flight.VehicleState(4.9, 0.1, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
    ref = flight.FlightReference(Reference(5.0), Reference(0.0))
    ctrl = min(timeit.repeat(lambda: flight.step(gains, model, state, meas, ref, 0.004), number=n, repeat=5)) / n
    print(f"one RK4 physics step: {phys * 1e6:.1f} us; one control step (4 channels): {ctrl * 1e6:.1f} us")


if __name__ == "__main__":
    main()
