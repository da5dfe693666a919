"""The "sitl" path: a scenario flown through the whole stack, one process each (runtime).

Per run, on loopback with free ports:

1. ``mission analyze`` and ``mission record`` listen on their own Zenoh TCP
   endpoints (embedded peers, no router, multicast scouting off);
2. ``sitl-plant --clock lockstep --profile P`` simulates the scenario's true
   vehicle (nominal parameters with the uncertainty, as SIM_* parameters) in the
   scenario's wind, and publishes its true state to both subscribers. P is the
   scenario's ``[plant] profile`` unless the caller overrides it: ``px4`` (the
   default: PX4-like stream timing, ATTITUDE at about 211 Hz with gaps when 250 Hz is
   asked, and an estimator between the truth and what is reported) or ``ideal``
   (exact streams at the asked rate, the truth as the estimate);
3. ``companion`` flies the scenario's mission file (with the belief model written
   out, see :class:`mission.scenario.Scenario`) over MAVLink, publishing every
   control step to both subscribers, then lands.

The run's metrics are the analysis subscriber's, computed from telemetry alone:
those of the estimate (the companion's step samples, what the vehicle believed)
and those of the truth (the plant's truth samples at the same steps); the figure's
time series (the estimate) is read back from the recorder's MCAP log, which stays
in the run's folder. A process that fails stops the run with its name, exit code and
the last lines of its log; every process is stopped whatever happens.
"""

from __future__ import annotations

import json
import logging
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w
from mcap.reader import make_reader

from mission.inprocess import RunResult, Ticks
from mission.metrics import METRIC_NAMES, Metrics
from mission.processes import ProcessFailed, ProcessGroup, free_port
from mission.scenario import PLANT_PROFILES, Scenario
from mission.trace import Trace
from sitl_plant.parameters import BY_NAME, SIM_FIELDS, hover_thrust

log = logging.getLogger(__name__)

PLANT_PHYSICS_HZ = 1000.0
STARTUP_TIMEOUT_S = 60.0
MIN_REALTIME_FACTOR = 0.25
"""A run slower than this (simulated seconds per wall second) is taken as hung."""
STEP_TOPIC = "/uav/1/companion/step"
FAILSAFE_LANDING_TIMEOUT_S = 60.0
COMPANION_STOP_GRACE_S = 90.0
"""On a stop, how long the companion may take to land and exit before it is killed [s of wall time];
the plant runs until then."""
"""After the companion fails, how long the plant may take to land by its failsafe [s of wall time]."""


class SitlError(RuntimeError):
    """A full-stack run could not be set up or did not complete."""


def wind_cli_spec(spec: dict[str, Any]) -> str:
    """The ``sitl-plant --wind`` argument equivalent to a scenario's [wind] table."""
    if not spec:
        return "none"
    if "preset" in spec:
        return f"paper:{float(spec.get('amplitude', 0.5))!r}"
    order = {
        "constant": ["magnitude"],
        "sine": ["amplitude", "frequency_hz", "phase_rad", "offset"],
        "gust": ["magnitude", "start_s", "duration_s", "rise_s"],
        "turbulence": ["sigma", "tau_s"],
    }
    items = []
    for axis, sub in spec.items():
        names = order[sub["kind"]]
        defaults = {"phase_rad": 0.0, "offset": 0.0, "rise_s": 0.0}
        args = [repr(float(sub.get(n, defaults.get(n, 0.0)))) for n in names]
        items.append(f"{axis}={sub['kind']}:{':'.join(args)}")
    return ",".join(items)


def plant_params(scenario: Scenario) -> list[str]:
    """``--set`` arguments that make the plant simulate the scenario's true vehicle, configured as
    the vehicle is believed to be.

    The SIM_* parameters are the true vehicle (nominal with the uncertainty applied). MPC_THR_HOVER
    is what a user configures, so it comes from the nominal vehicle, the one the scenario believes
    in: left to the plant, it would be derived from the true mass, and the companion, which scales
    its thrust by it, would be handed the mass error it is meant to reject.
    """
    true = scenario.true_vehicle
    out = []
    for name, fld in SIM_FIELDS.items():
        out += ["--set", f"{name}={getattr(true, fld)!r}"]
    spec = BY_NAME["MPC_THR_HOVER"]
    believed = min(spec.hi, max(spec.lo, hover_thrust(scenario.vehicle)))
    out += ["--set", f"MPC_THR_HOVER={believed!r}"]
    return out


def _await_failsafe_landing(group: ProcessGroup, stop: threading.Event | None) -> str:
    """With the companion gone, give the plant's failsafe time to land the vehicle; say how it ended."""
    plant = group.children["plant"]
    end = time.monotonic() + FAILSAFE_LANDING_TIMEOUT_S
    while time.monotonic() < end and not (stop is not None and stop.is_set()):
        text = plant.log_path.read_text(encoding="utf-8", errors="replace")
        if "Armed by" not in text:
            return "the vehicle was never armed"
        if "Disarmed by landing" in text:
            failsafe = "Failsafe activated" in text
            return ("the plant's failsafe landed and disarmed the vehicle" if failsafe
                    else "the vehicle landed and disarmed")
        if plant.popen.poll() is not None:
            return f"the plant exited too (code {plant.popen.returncode})"
        time.sleep(0.1)
    return f"the vehicle had not landed {FAILSAFE_LANDING_TIMEOUT_S:g} s after the companion stopped"


def plant_command(scenario: Scenario, api_port: int, profile: str, zenoh: list[str]) -> list[str]:
    """The ``sitl-plant`` command line of a run: lockstep, the API link to ``api_port``, the scenario's
    seed, wind and true vehicle, realism ``profile`` (one of PLANT_PROFILES), truth on Zenoh (``zenoh``:
    the endpoint options)."""
    if profile not in PLANT_PROFILES:
        raise SitlError(f"plant profile must be one of {', '.join(PLANT_PROFILES)}, got {profile!r}")
    return [sys.executable, "-m", "sitl_plant", "--clock", "lockstep", "--profile", profile,
            "--mavlink", f"udpout:127.0.0.1:{api_port}", "--seed", str(scenario.seed),
            "--wind", wind_cli_spec(scenario.wind_spec), *plant_params(scenario),
            *(a for f in scenario.plant_faults for a in ("--fault", f)), "--zenoh-truth", *zenoh]


def _channel_metrics(path: Path, doc: dict[str, Any] | None, what: str) -> dict[str, Metrics]:
    out = {}
    for ch in ("z", "roll"):
        m = (doc or {}).get(ch)
        if not isinstance(m, dict):
            raise SitlError(f"{path}: the analysis has no {what} metrics for channel {ch!r}")
        # A non-finite metric is null in the JSON, so None here even where Metrics declares float.
        out[ch] = Metrics(*(m.get(k) for k in METRIC_NAMES))  # type: ignore[arg-type]
    return out


def read_analysis(path: Path) -> tuple[dict[str, Metrics], dict[str, Metrics] | None, Ticks]:
    """The metrics of the estimate and of the truth (None if it had none) of the last run in the
    analysis file ``path`` (``mission analyze --out``), and its window's ticks."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    runs = doc.get("runs") or []
    if not runs:
        raise SitlError(f"{path}: the analysis saw no run")
    run = runs[-1]
    if run.get("metrics_estimate") is None:
        raise SitlError(f"{path}: the analysis has no metrics: {run.get('metrics_error')}")
    estimate = _channel_metrics(path, run["metrics_estimate"], "estimate")
    truth = None
    if run.get("metrics_truth") is not None:
        truth = _channel_metrics(path, run["metrics_truth"], "truth")
    else:
        log.warning("%s: no metrics of the truth: %s", path, run.get("truth_error"))
    window = run.get("window") or {}
    rep = run.get("replaced_ticks") or {}
    replaced = rep.get("reported") if rep.get("reported") is not None else rep.get("in_run")
    return estimate, truth, Ticks(int(window.get("samples") or 0), replaced, bool(window.get("complete")))


def read_trace(path: Path) -> Trace:
    """The run's control steps, as recorded in its MCAP telemetry log, as a :class:`Trace`."""
    trace = Trace()
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[STEP_TOPIC]):
            s = json.loads(message.data)
            if s.get("phase") != "mission" or s.get("t_mission_s") is None:
                continue
            st, ref = s["state"], s["ref"]
            trace.append(
                s["t_mission_s"],
                {"z": st["z_m"], "roll": st["roll_rad"], "pitch": st["pitch_rad"], "yaw": st["yaw_rad"]},
                {c: ref[c][0] for c in ("z", "roll", "pitch", "yaw")},
                tuple(s["u"]),
                None,
            )
    return trace


def fly_sitl(scenario: Scenario, controller: str, run_dir: Path,
             on_group: Callable[[ProcessGroup | None], None] | None = None,
             stop: threading.Event | None = None, zenoh_router: str | None = None,
             companion_trace: bool = False, profile: str | None = None, cpu: int | None = None) -> RunResult:
    """Fly ``scenario`` with ``controller`` through the full stack, logs and results in ``run_dir``.

    ``profile``: the plant's realism profile (``px4`` or ``ideal``), default the
    scenario's ``[plant] profile``.

    ``on_group`` is told the run's process group (and None when it is done), so a
    caller can stop it from another thread; ``stop`` aborts the run when set.
    ``zenoh_router`` (an endpoint such as ``tcp/127.0.0.1:7447``): every process
    reaches the others only through that router, instead of peer to peer.
    ``companion_trace``: the companion also writes its own samples to
    ``trace.jsonl`` (JSON lines), to compare with what telemetry delivered.
    ``cpu``: the CPU of both the plant's simulation loop and the companion's control loop
    (their ``--cpu``: a lockstep tick then changes hands on one CPU; see :mod:`mavwire.cpu`).
    """
    profile = profile or scenario.plant_profile
    if scenario.timing.physics_rate_hz != PLANT_PHYSICS_HZ:
        raise SitlError(f"{scenario.source}: timing.physics_rate_hz must be {PLANT_PHYSICS_HZ:g} on the sitl path "
                        "(the plant's physics rate)")
    run_dir.mkdir(parents=True, exist_ok=True)
    mission_path = run_dir / "mission.toml"
    mission_path.write_text(tomli_w.dumps(scenario.companion_doc), encoding="utf-8")
    api = free_port(socket.SOCK_DGRAM)
    z_analyze = free_port(socket.SOCK_STREAM)
    z_record = free_port(socket.SOCK_STREAM)
    listen_a, listen_r = f"tcp/127.0.0.1:{z_analyze}", f"tcp/127.0.0.1:{z_record}"
    if zenoh_router is None:
        sub_a, sub_r = ["--zenoh-listen", listen_a], ["--zenoh-listen", listen_r]
        # The publishers listen too (an ephemeral loopback port): each peer's gossip names the
        # others, and a session opening waits for the peers it hears of (Zenoh's scouting delay,
        # 500 ms) unless it can link to them at once; a peer without a listener it cannot reach.
        pub = ["--zenoh-connect", listen_a, "--zenoh-connect", listen_r, "--zenoh-listen", "tcp/127.0.0.1:0"]
    else:  # clients of the router, nothing else
        sub_a = sub_r = pub = ["--zenoh-connect", zenoh_router]
    trace_args = ["--trace", str(run_dir / "trace.jsonl")] if companion_trace else []
    pin = ["--cpu", str(cpu)] if cpu is not None else []
    plant = [*plant_command(scenario, api, profile, pub), *pin]
    budget_s = STARTUP_TIMEOUT_S + (scenario.timing.total_s + 30.0) / MIN_REALTIME_FACTOR
    py = sys.executable
    with ProcessGroup(run_dir) as group:
        if on_group:
            on_group(group)
        try:
            group.start("analyze", [py, "-m", "mission", "analyze", "--until-mission-end", "--out",
                                    str(run_dir / "metrics.json"), *sub_a, "--timeout", f"{budget_s:.0f}"],
                        expect_exit=True)
            group.start("record", [py, "-m", "mission", "record", "--until-mission-end", "--out",
                                   str(run_dir / "telemetry.mcap"), *sub_r, "--timeout", f"{budget_s:.0f}"],
                        expect_exit=True)
            group.wait_for_log("analyze", "analyzing", STARTUP_TIMEOUT_S)
            group.wait_for_log("record", "recording", STARTUP_TIMEOUT_S)
            # The companion first, so that it hears the plant's first HEARTBEAT.
            group.start("companion", [py, "-m", "companion", "--connect", f"udpin:127.0.0.1:{api}",
                                      "--mission", str(mission_path), "--controller", controller, "-v",
                                      "--heartbeat-timeout", f"{STARTUP_TIMEOUT_S:g}",
                                      *trace_args, *pin, *pub], expect_exit=True, stop_first=True,
                        stop_grace_s=COMPANION_STOP_GRACE_S)
            group.wait_for_log("companion", "waiting for an autopilot HEARTBEAT", STARTUP_TIMEOUT_S)
            group.start("plant", plant)
            try:
                group.wait("companion", budget_s, stop)
            except ProcessFailed as exc:
                if exc.name != "companion":
                    raise
                raise exc.with_note(_await_failsafe_landing(group, stop)) from None
            group.wait("analyze", 30.0, stop)
            group.wait("record", 30.0, stop)
        finally:
            if on_group:
                on_group(None)
    estimate, truth, ticks = read_analysis(run_dir / "metrics.json")
    trace = read_trace(run_dir / "telemetry.mcap")
    return RunResult(scenario.name, controller, "sitl", trace, estimate, truth, scenario.timing.warmup_s, ticks,
                     profile)

