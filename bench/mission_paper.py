"""How long the whole `mission paper` takes, and how fast each full-stack run flies.

Runs `python -m mission paper --out TMP` (both paths, every scenario and
controller, runs in parallel on the machine's cores) and prints the wall time of
the whole job (target: at most 40 s on 2 cores), then the distribution of the
per-run real-time factor (simulated seconds flown per wall second, start-up and
landing included) of the full-stack runs.

    python bench/mission_paper.py [--jobs N] [--repeats N]
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time

DONE = re.compile(r"\] (\S+) (\S+) \((sitl|ideal)(?:, \w+ profile)?\): done in ([0-9.]+) s \(([0-9.]+)x real time\)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, help="runs in parallel (default: mission's, the number of cores)")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    walls = []
    factors: list[float] = []
    run_walls: list[float] = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as out:
            cmd = [sys.executable, "-m", "mission", "paper", "--out", out]
            if args.jobs:
                cmd += ["--jobs", str(args.jobs)]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            walls.append(time.perf_counter() - t0)
            if done.returncode != 0:
                sys.exit(f"mission paper failed ({done.returncode}):\n{done.stderr[-2000:]}")
            for m in DONE.finditer(done.stderr):
                run_walls.append(float(m.group(4)))
                factors.append(float(m.group(5)))
    print(f"mission paper (both paths, 4 scenarios x 5 controllers), {args.repeats} run(s):")
    print(f"  wall s: min {min(walls):.1f}  median {statistics.median(walls):.1f}  max {max(walls):.1f}"
          "   (target <= 40 s on 2 cores)")
    if factors:
        factors.sort()
        run_walls.sort()
        print(f"  full-stack runs: {len(factors)}; wall per run s: min {run_walls[0]:.1f}  "
              f"median {statistics.median(run_walls):.1f}  max {run_walls[-1]:.1f}")
        print(f"  real-time factor per run (start-up and landing included): min {factors[0]:.1f}x  "
              f"median {statistics.median(factors):.1f}x  max {factors[-1]:.1f}x")


if __name__ == "__main__":
    main()
