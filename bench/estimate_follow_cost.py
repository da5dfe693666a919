"""What following the estimate's roll error costs, from a full-stack run's telemetry.

A sitl-path run records the companion's steps (the estimate it flew on) and the plant's
truth in ``runs/<scenario>-<controller>/telemetry.mcap``. Their difference is the
estimate's error ``n`` in that flight. A vehicle that followed ``n`` through a critically
damped low-pass of order 2 or 3 at corner ``w`` would leave ``n - LP(n)`` in the estimate's
error and need the torque ``I_xx d^2 LP(n) / dt^2``. This prints, per corner and order,
the largest ``|n - LP(n)|`` over the last 20 % of the mission and the total variation of
that torque from the step on (the paper-roll-step window)::

    python bench/estimate_follow_cost.py results/runs/paper-roll-step-itsmc3/telemetry.mcap
        [--corners 8,12,20,30,40] [--ixx 7.5e-3] [--from 8] [--tail-from 16]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from mcap.reader import make_reader


def roll_error(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(mission time of each step [s], estimate minus truth of roll at it [rad])."""
    truth_ms: list[int] = []
    truth_roll: list[float] = []
    steps: list[tuple[int, float, float]] = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/uav/1/plant/truth", "/uav/1/companion/step"]):
            d = json.loads(message.data)
            if channel.topic.endswith("truth"):
                truth_ms.append(d["t_boot_ms"])
                truth_roll.append(d["euler_rad"][0])
            else:
                steps.append((d["t_boot_ms"], d["t_mission_s"], d["state"]["roll_rad"]))
    if not steps or not truth_ms:
        raise ValueError(f"{path}: no companion steps or no plant truth recorded")
    order = np.argsort(truth_ms)
    tb = np.array([s[0] for s in steps], dtype=float)
    truth = np.interp(tb, np.array(truth_ms, dtype=float)[order], np.array(truth_roll)[order])
    return np.array([s[1] for s in steps]), np.array([s[2] for s in steps]) - truth


def low_pass(t: np.ndarray, x: np.ndarray, corner_rad_s: float, order: int) -> np.ndarray:
    """``order`` first-order stages at ``corner_rad_s`` in cascade, exact for held samples."""
    y = x.copy()
    for _ in range(order):
        out = np.empty_like(y)
        out[0] = y[0]
        for k in range(1, len(y)):
            a = 1.0 - math.exp(-corner_rad_s * (t[k] - t[k - 1]))
            out[k] = out[k - 1] + a * (y[k] - out[k - 1])
        y = out
    return y


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("telemetry", help="telemetry.mcap of a sitl-path run")
    ap.add_argument("--corners", default="8,12,20,30,40", help="corners w [rad/s], comma-separated")
    ap.add_argument("--ixx", type=float, default=7.5e-3, help="roll inertia [kg m^2]")
    ap.add_argument("--from", dest="from_s", type=float, default=8.0, help="TV from this mission time [s]")
    ap.add_argument("--tail-from", type=float, default=16.0, help="residual max from this mission time [s]")
    a = ap.parse_args()
    t, n = roll_error(a.telemetry)
    print(f"{len(t)} steps; estimate's roll error: std {n.std() * 1e3:.2f} mrad")
    for w in (float(c) for c in a.corners.split(",")):
        for order in (2, 3):
            f = low_pass(t, n, w, order)
            acc = np.gradient(np.gradient(f, t), t)
            tv = a.ixx * float(np.sum(np.abs(np.diff(acc[t >= a.from_s]))))
            res = float(np.max(np.abs((n - f)[t >= a.tail_from])))
            print(f"w {w:5.1f} rad/s, order {order}: left in the estimate {res * 1e3:.2f} mrad, torque TV {tv:.2f} N m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
