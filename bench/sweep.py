"""How fast a Monte Carlo sweep flies: the batched ideal path against the per-run reference.

Sweeps an 18 s scenario (paper-roll-sine: 8 s climb + 10 s measured, control 250 Hz,
physics 1 kHz) over mass, inertia +-30 % and wind amplitude 0-1, frequency 0.25-1 Hz,
every controller on each draw, and prints:

* the per-run reference (:func:`mission.inprocess.fly_ideal`, plain Python): seconds per flight;
* the batched path (:mod:`mission.batch`, compiled): compile/cache-load time, wall time of the
  whole sweep, draws/s and flights/s, and the ratio to the reference;
* the wall time of the target size (1000 draws x 5 controllers; target <= 60 s on 2 cores),
  and (in process) the CPU time, which is what the wall time is on otherwise idle cores
  (on a shared machine the wall time mostly measures the other load).

    python bench/sweep.py [--draws 1000] [--workers N] [--reference-flights 5]

``--workers N`` runs the sweep on a local Dask cluster of N processes instead of the
in-process pool (``--jobs``, default the cores).

Where the time goes (``python -m cProfile``): in the per-run reference, of an 18 s
itsmc3 flight (2.65 s under the profiler) RK4 takes 40 % (``dynamics.derivative`` alone
0.51 s for its 72,000 calls), the wind's three samples per physics step 16 %, the
controller (``flight.step``, 4,500 calls) 22 %, the vehicle's step bookkeeping the rest.
In the batched path the compiled kernel is 80 % of a 100-draw sweep's time, the rest
imports, drawing and packing the draws; inside the kernel a flight costs about 5 ms of
CPU for the physics (the wind's sines about 0.6 ms of it) and the 3-ITSMC law's
fractional powers (three pow() per channel and control step) about 3 ms more than SMC's.
"""

from __future__ import annotations

import argparse
import io
import os
import time

from companion.control.flight import CONTROLLER_NAMES
from mission import sweep, sweep_run
from mission.batch import fly_ideal_batch
from mission.inprocess import fly_ideal
from mission.scenario import find

VARY = ("mass_kg=uniform(-0.3,0.3)", "ixx_kg_m2=uniform(-0.3,0.3)", "iyy_kg_m2=uniform(-0.3,0.3)",
        "izz_kg_m2=uniform(-0.3,0.3)", "wind.amplitude=uniform(0,1)", "wind.frequency_hz=uniform(0.25,1)")
TARGET_DRAWS = 1000
TARGET_WALL_S = 60.0


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the pool's processes)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=TARGET_DRAWS)
    ap.add_argument("--workers", type=int, help="local Dask cluster of N processes (default: a local process pool)")
    ap.add_argument("--jobs", type=int, help="processes of the local pool (default: cores)")
    ap.add_argument("--reference-flights", type=int, default=5, help="per-run reference flights to time")
    ap.add_argument("--scenario", default="paper-roll-sine")
    args = ap.parse_args()

    scenario = find(args.scenario)
    spec = sweep.spec_from(scenario, draws=args.draws, seed=1, controllers=list(CONTROLLER_NAMES),
                           vary=[sweep.parse_vary_option(v) for v in VARY])
    n_c = len(spec.controllers)
    sim_s = scenario.timing.total_s
    print(f"{scenario.name}: {sim_s:g} s flights, control {scenario.timing.control_rate_hz:g} Hz, physics "
          f"{scenario.timing.physics_rate_hz:g} Hz; {args.draws} draws x {n_c} controllers")

    t0 = time.perf_counter()
    fly_ideal_batch([scenario], "itsmc3")
    print(f"compile or cache load of the kernel: {time.perf_counter() - t0:.2f} s")

    drawn = [sweep.draw_scenario(scenario, spec, k) for k in range(args.reference_flights)]
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i, (s, _, latency) in enumerate(drawn):
        fly_ideal(s, spec.controllers[i % n_c], latency)
    per_run = (time.perf_counter() - t0) / max(1, len(drawn))
    per_run_cpu = (time.process_time() - c0) / max(1, len(drawn))
    print(f"per-run reference (fly_ideal): {per_run:.3f} s wall, {per_run_cpu:.3f} s CPU per flight "
          f"({sim_s / per_run_cpu:.0f}x real time)")

    progress = io.StringIO()
    t0 = time.perf_counter()
    c0 = _cpu_s()
    sweep_run.run_sweep(scenario, spec, workers=args.workers, progress_out=progress, jobs=args.jobs)
    wall = time.perf_counter() - t0
    cpu = _cpu_s() - c0
    flights = args.draws * n_c
    where = f"Dask LocalCluster, {args.workers} workers" if args.workers else \
        f"local pool of {args.jobs or os.cpu_count()} processes"
    print(f"batched sweep ({where}): {wall:.1f} s wall, {args.draws / wall:.1f} draws/s, {flights / wall:.1f} flights/s, "
          f"{wall / flights * 1e3:.2f} ms per flight")
    print(f"batched vs per-run: {per_run / (wall / flights):.0f}x faster per flight (wall)")
    if not args.workers:
        cores = os.cpu_count() or 1
        print(f"CPU time of this process and its pool: {cpu:.1f} s, {cpu / flights * 1e3:.2f} ms per flight, "
              f"{per_run_cpu / (cpu / flights):.0f}x less than per run; on {cores} otherwise idle cores the target "
              f"size takes {cpu / args.draws * TARGET_DRAWS / cores:.1f} s wall")
    target = wall / args.draws * TARGET_DRAWS
    print(f"{TARGET_DRAWS} draws x {n_c} controllers x {sim_s:g} s: {target:.1f} s wall "
          f"({'meets' if target <= TARGET_WALL_S else 'misses'} the {TARGET_WALL_S:g} s target)")


if __name__ == "__main__":
    main()
