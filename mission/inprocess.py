"""The "ideal" path: a scenario flown in one process, no MAVLink.

The controller reads the exact state (paper frame) at the control rate and its
U1..U4 are applied directly to the rigid body for one control period (zero-order
hold), as in the paper's own simulation: no rotor lag, speed limits, autopilot or
quantisation. The plant is the scenario's true vehicle (nominal parameters with
the uncertainty applied) in the scenario's wind, which starts blowing at mission
time 0, when the armed vehicle begins the flight from the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control import flight
from mission.metrics import Metrics
from mission.scenario import Scenario, Timing
from mission.trace import Trace
from sitl_plant import dynamics as dyn
from sitl_plant.vehicle import Vehicle


@dataclass(frozen=True)
class Ticks:
    """The control steps of a run's measured window."""

    samples: int
    """Step samples in the window (on the sitl path: as received from telemetry)."""
    replaced: int | None
    """Ticks of the mission on which the companion sent its safe command instead of the controller's
    (the companion's own count when it reports one); None: not reported, unknown."""
    complete: bool
    """Every step the companion flew in the window was received."""


@dataclass
class RunResult:
    """One flight's results.

    ``metrics_estimate`` are the metrics of what the vehicle believed (the state the
    controller was given); ``metrics_truth`` those of the true state at the same
    steps, against the same reference (None when the truth was not available). On
    the ideal path the controller reads the exact state, so the two are the same
    object (:attr:`estimate_is_truth`). ``trace`` is the estimate. ``profile`` is the
    plant's realism profile on the sitl path (``sitl-plant --profile``), None on the
    ideal path.
    """

    scenario: str
    controller: str
    path: str
    trace: Trace
    metrics_estimate: dict[str, Metrics]
    metrics_truth: dict[str, Metrics] | None
    warmup_s: float
    ticks: Ticks
    profile: str | None = None

    @property
    def estimate_is_truth(self) -> bool:
        """True where the controller read the exact state, so both sets of metrics are one."""
        return self.path == "ideal"


def measure(v: Vehicle) -> flight.VehicleState:
    """The exact state of ``v`` as the controller's measurement."""
    x = v.x
    roll, pitch, yaw = v.euler_rad
    return flight.VehicleState(x[dyn.Z], x[dyn.VZ], roll, pitch, yaw, x[dyn.P], x[dyn.Q], x[dyn.R])


def latency_steps(timing: Timing, latency_s: float) -> int:
    """Whole physics steps of a control latency of ``latency_s`` [s], in [0, one control period].

    Raises ValueError naming the bounds otherwise.
    """
    steps = round(latency_s * timing.physics_rate_hz)
    if not (math.isfinite(latency_s) and latency_s >= 0.0 and steps <= timing.physics_per_control):
        raise ValueError(f"control latency must be in [0, {1.0 / timing.control_rate_hz:g}] s "
                         f"(one control period), got {latency_s!r}")
    return steps


def fly_ideal(scenario: Scenario, controller: str | None = None, latency_s: float = 0.0) -> RunResult:
    """Fly ``scenario`` with ``controller`` (default: the scenario's) in process.

    ``latency_s`` [s] (rounded to whole physics steps, at most one control period):
    each command takes effect that long after the measurement it was computed from;
    the previous command (none before the first: zero wrench) is held until then.
    """
    name = controller or scenario.controller
    timing = scenario.timing
    n_late = latency_steps(timing, latency_s)
    rng = np.random.default_rng(scenario.seed)
    vehicle = Vehicle(scenario.true_vehicle, scenario.make_wind(rng), dt_s=1.0 / timing.physics_rate_hz)
    gains = scenario.gains(name)
    model = scenario.model
    state = flight.initial_state(gains)
    refs = [scenario.references[c] for c in flight.CHANNELS]
    n_sub = timing.physics_per_control
    dt_c = n_sub / timing.physics_rate_hz
    n_ctrl = round(timing.total_s / dt_c)
    trace = Trace()
    applied = (0.0, 0.0, 0.0, 0.0)
    for k in range(n_ctrl):
        t = k * dt_c
        meas = measure(vehicle)
        ref = flight.FlightReference(*(r.at(t) for r in refs))
        cmd, state = flight.step(gains, model, state, meas, ref, dt_c if k else 0.0)
        trace.append(
            t,
            {"z": meas.z_m, "roll": meas.roll_rad, "pitch": meas.pitch_rad, "yaw": meas.yaw_rad},
            {"z": ref.z.x, "roll": ref.roll.x, "pitch": ref.pitch.x, "yaw": ref.yaw.x},
            cmd.u,
            vehicle.rotor_energy_j,
        )
        for j in range(n_sub):
            vehicle.step_wrench(applied if j < n_late else cmd.u)
        applied = cmd.u
    m = trace.metrics(timing.warmup_s, timing.total_s, rotor_energy_end_j=vehicle.rotor_energy_j)
    i0, i1 = trace.window(timing.warmup_s, timing.total_s)
    return RunResult(scenario.name, name, "ideal", trace, m, m, timing.warmup_s, Ticks(i1 - i0, 0, True))
