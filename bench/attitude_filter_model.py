"""The roll step on a model of the px4 profile's attitude loop, with and without the attitude filter.

In process, no sockets: the companion's controller (``companion.control.flight.step``)
flies the roll axis of a rigid body (``I_xx`` of the paper's quad) whose torque follows
the command through a first-order rotor lag (``--rotor-tau``, 20 ms) one control tick
late; ticks come 4 ms apart with 8 ms gaps (18 %), as PX4 streams ATTITUDE. The
reported angle is the truth plus the roll error of ``sitl_plant.estimator.PX4_SIH``
(second-order Gauss-Markov 16 mrad / 4 s, first-order 7 mrad / 2 s, white 0.05 mrad),
the reported rate the truth plus 2e-3 rad/s white noise. Prints, per controller and
filter and seed, the roll torque's TV over the 10 s after the -0.3 rad step and the
last-20 % max |e| of the estimate and of the truth::

    python bench/attitude_filter_model.py [--controllers itsmc3,smc] [--filters none,100:15:1]
        [--seeds 1,2,3] [--noise 1.0] [--rotor-tau 0.02]

A filter is ``gyro_cutoff:observer:damping`` (rad/s, rad/s, -; ``companion.control.filters``)
or ``none``. ``--noise 0`` flies the same loop without the estimate's error.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from companion.control import filters, flight
from companion.control.common import Reference
from sitl_plant.estimator import PX4_SIH

STEP_AT_S = 8.0
END_S = 18.0
TAIL_FROM_S = 16.0
PHYSICS_DT_S = 0.001
# 1/e time of a two-stage Gauss-Markov cascade in units of 1/a (sitl_plant.estimator).
_CASCADE2_1E = 2.146193220620582


def fly(controller: str, filt: filters.AttitudeFilter | None, seed: int, noise: float,
        rotor_tau_s: float) -> tuple[float, float, float]:
    """(roll TV [N m], last-20 % max |e| of the estimate [rad], of the truth [rad]) of one flight."""
    rng = np.random.default_rng(seed)
    gains = flight.FlightGains.default(controller, None, "px4")
    model = flight.VehicleModel()
    em = PX4_SIH
    state = flight.initial_state(gains)
    a2 = _CASCADE2_1E / em.tilt_corr_s
    s1 = em.tilt_std_rad / math.sqrt(0.5)
    x1 = s1 * rng.normal()
    x2 = 0.5 * x1 + 0.5 * s1 * rng.normal()
    ou = em.tilt_wander_std_rad * rng.normal()
    th = om = tq = t = 0.0
    pending = 0.0
    fs: filters.FilterState | None = None
    us: list[float] = []
    e_est: list[float] = []
    e_true: list[float] = []
    first = True
    while t < END_S:
        dt = 0.004 if rng.random() > 0.18 else 0.008
        for _ in range(round(dt / PHYSICS_DT_S)):
            tq += (pending - tq) * PHYSICS_DT_S / rotor_tau_s
            om += tq / model.ixx_kg_m2 * PHYSICS_DT_S
            th += om * PHYSICS_DT_S
        phi = math.exp(-a2 * dt)
        x1n = phi * x1 + s1 * math.sqrt(1.0 - phi * phi) * rng.normal()
        x2 = x1n + phi * ((x2 - x1n) + (x1 - x1n) * a2 * dt)
        x1 = x1n
        po = math.exp(-dt / em.tilt_wander_corr_s)
        ou = po * ou + em.tilt_wander_std_rad * math.sqrt(1.0 - po * po) * rng.normal()
        t += dt
        y = th + noise * (x2 + ou + em.attitude_white_rad * rng.normal())
        r = om + noise * em.rate_white_rad_s * rng.normal()
        if filt is None:
            y_law, r_law = y, r
        else:
            fs = filters.initial_state((y, 0.0, 0.0), (r, 0.0, 0.0)) if fs is None else \
                filters.step(filt, fs, (y, 0.0, 0.0), (r, 0.0, 0.0), dt)
            y_law, r_law = fs.angle_rad[0], filters.rate(fs)[0]
        ref = -0.3 if t >= STEP_AT_S else 0.0
        meas = flight.VehicleState(5.0, 0.0, y_law, 0.0, 0.0, r_law, 0.0, 0.0)
        cmd, state = flight.step(gains, model, state, meas, flight.FlightReference(Reference(5.0), Reference(ref)),
                                 0.0 if first else dt)
        first = False
        pending = cmd.u[1]
        if t >= STEP_AT_S:
            us.append(cmd.u[1])
            if t >= TAIL_FROM_S:
                e_est.append(abs(y - ref))
                e_true.append(abs(th - ref))
    tv = float(np.sum(np.abs(np.diff(us))))
    return tv, max(e_est), max(e_true)


def parse_filter(text: str) -> filters.AttitudeFilter | None:
    """``none`` or ``gyro_cutoff:observer:damping``."""
    if text == "none":
        return None
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"a filter is none or gyro_cutoff:observer:damping, got {text!r}")
    return filters.AttitudeFilter(*(float(p) for p in parts))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="itsmc3,smc")
    ap.add_argument("--filters", default="none,100:15:1")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--noise", type=float, default=1.0, help="scale of the estimate's error (0: none)")
    ap.add_argument("--rotor-tau", type=float, default=0.02, help="rotor lag time constant [s]")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    for ctrl in a.controllers.split(","):
        for spec in a.filters.split(","):
            f = parse_filter(spec)
            rows = [fly(ctrl, f, s, a.noise, a.rotor_tau) for s in seeds]
            cells = "  ".join(f"TV {tv:.2f} N m, est {e * 1e3:.2f} mrad, true {et * 1e3:.2f} mrad"
                              for tv, e, et in rows)
            print(f"{ctrl:8s} {spec:12s} {cells}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
