"""``sitl-plant``: a MAVLink flight-controller emulator that behaves like PX4 SITL."""

from __future__ import annotations

import argparse
import logging
import re
import signal
import sys
from collections.abc import Sequence

import numpy as np

from mavwire.cpu import check_cpu
from mavwire.errors import LinkError, TelemetryError
from mavwire.link import parse_endpoint
from mavwire.signing import load_key
from sitl_plant.airframe import ParameterError
from sitl_plant.disturbance import DisturbanceError, parse_wind_spec
from sitl_plant.faults import parse_fault
from sitl_plant.parameters import load_param_file, parse_assignment
from sitl_plant.server import PROFILES, Plant, PlantConfig

log = logging.getLogger(__name__)

DEFAULT_ENDPOINTS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sitl-plant",
        description="Simulate the paper's quadrotor behind an emulated PX4 autopilot that speaks MAVLink 2. "
                    "See docs/protocol.md for the behaviour outside tools can rely on.",
    )
    p.add_argument("--mavlink", action="append", metavar="ENDPOINT",
                   help="a MAVLink link, udpout:HOST:PORT (send there) or udpin:HOST:PORT (listen there); repeat "
                        "for several. The first is the API link (PX4's onboard stream set, the lockstep link); the "
                        f"others get the GCS stream set. Default: {' and '.join(DEFAULT_ENDPOINTS)}")
    p.add_argument("--clock", default="realtime", metavar="realtime|lockstep|speedup:N",
                   help="realtime (default): simulated time follows the wall clock; speedup:N: N times faster; "
                        "lockstep: advance to the next state only once the API link's setpoint has answered it")
    p.add_argument("--lockstep-timeout", type=float, default=2.0, metavar="S",
                   help="lockstep: wall seconds to wait for a setpoint before running on in realtime (default 2)")
    p.add_argument("--lockstep-spin", type=float, default=0.0, metavar="S",
                   help="lockstep: poll the API link up to S wall seconds without sleeping before blocking; "
                        "faster on dedicated cores, wasteful when the machine is oversubscribed (default 0)")
    p.add_argument("--cpu", type=int, metavar="N",
                   help="run the simulation loop's thread on CPU N only (Linux); in lockstep, give the companion's "
                        "loop the same CPU: each tick then changes hands without waking another CPU")
    p.add_argument("--params", metavar="FILE", help="a file of NAME VALUE lines applied at boot")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at boot (after --params); repeatable, e.g. --set SIM_MASS=0.7")
    p.add_argument("--wind", default="none", metavar="SPEC",
                   help="the wind: 'paper' or 'paper:AMP' for the paper's AMP*sin(pi t) on altitude and roll "
                        "(sets SIM_WIND_AMP, SIM_WIND_FREQ, SIM_WIND_AXES), or AXIS=KIND:ARGS,... with axes "
                        "x y z roll pitch yaw and kinds constant:MAG, sine:AMP:FREQ_HZ[:PHASE[:OFFSET]], "
                        "gust:MAG:START_S:DURATION_S[:RISE_S], turbulence:SIGMA:TAU_S. Off by default. The wind "
                        "clock starts when the vehicle arms")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of every random draw (turbulence; px4 profile: stream timing and estimator error); "
                        "default 0")
    p.add_argument("--profile", default="px4", metavar="px4|ideal",
                   help="realism profile: px4 (default) sends PX4 SITL's default streams with its timing and an "
                        "estimate with EKF2's error; ideal sends exact stream grids and the truth "
                        "(see docs/protocol.md)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1); the component id is 1")
    p.add_argument("--zenoh-truth", action="store_true",
                   help="publish the true state on Zenoh, key uav/<sysid>/plant/truth, once per API tick")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (e.g. tcp/127.0.0.1:7447); repeatable")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on; repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 configuration file")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault (repeatable): link=api|gcs|all|N[,dir=in|out|both][,loss=P][,dup=P]"
                        "[,reorder=P][,delay_ms=D][,jitter_ms=J][,outage=START_S:DURATION_S][,seed=N] or "
                        "sensor=position[,mode=frozen|bias|noise][,start_s=S][,duration_s=S][,bias_m=X:Y:Z]"
                        "[,sigma_m=S][,seed=N]; simulated time, seeded by --seed (docs/protocol.md, Faults)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="sign every frame with the MAVLink 2 key in FILE (32 raw bytes or 64 hex digits) and refuse "
                        "unsigned frames other than HEARTBEAT and RADIO_STATUS, forged and replayed ones "
                        "(docs/protocol.md, Signing); a key set by SETUP_SIGNING is stored back in FILE. Off by default: "
                        "then anyone who can reach a link may command")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    return p


def build_config(args: argparse.Namespace) -> PlantConfig:
    """Validate the command line into a :class:`PlantConfig` (raises ValueError subclasses)."""
    endpoints = [parse_endpoint(e, udp_only=True) for e in (args.mavlink or DEFAULT_ENDPOINTS)]
    m = re.fullmatch(r"realtime|lockstep|speedup:([0-9]*\.?[0-9]+)", args.clock)
    if not m:
        raise ValueError(f"--clock must be realtime, lockstep or speedup:N, got {args.clock!r}")
    speedup = float(m.group(1)) if m.group(1) else 1.0
    if speedup <= 0.0:
        raise ValueError("--clock speedup:N needs N > 0")
    if args.lockstep_timeout <= 0.0:
        raise ValueError("--lockstep-timeout must be > 0")
    if not 0.0 <= args.lockstep_spin <= 1.0:
        raise ValueError("--lockstep-spin must be in [0, 1] s")
    if args.cpu is not None:
        check_cpu(args.cpu)
    if args.profile not in PROFILES:
        raise ValueError(f"--profile must be {' or '.join(PROFILES)}, got {args.profile!r}")
    if not 1 <= args.sysid <= 250:
        raise ValueError("--sysid must be 1..250")
    params: dict[str, float] = {}
    if args.params:
        params.update(load_param_file(args.params))
    for item in args.set:
        name, value = parse_assignment(item, "--set")
        params[name] = value
    rng = np.random.default_rng(args.seed)
    wind_axes = {}
    head, _, amp = args.wind.partition(":")
    if head == "paper":
        try:
            params.setdefault("SIM_WIND_AMP", float(amp) if amp else 0.5)
        except ValueError:
            raise DisturbanceError(f"--wind paper:AMP needs a number, got {amp!r}") from None
        params.setdefault("SIM_WIND_FREQ", 0.5)
        params.setdefault("SIM_WIND_AXES", 12)
    else:
        wind_axes = dict(parse_wind_spec(args.wind, rng).axes)
    return PlantConfig(
        endpoints=endpoints,
        clock=args.clock.split(":")[0],
        speedup=speedup,
        lockstep_timeout_s=args.lockstep_timeout,
        lockstep_spin_s=args.lockstep_spin,
        cpu=args.cpu,
        sysid=args.sysid,
        params=params,
        wind_axes=wind_axes,
        seed=args.seed,
        profile=args.profile,
        faults=[parse_fault(f) for f in args.fault],
        signing_key=load_key(args.signing_key) if args.signing_key else None,
        signing_key_file=args.signing_key,
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        config = build_config(args)
        truth = None
        if args.zenoh_truth:
            from sitl_plant.telemetry import PlantTelemetry

            truth = PlantTelemetry(args.sysid, args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
        plant = Plant(config, truth_sink=truth.truth if truth else None)
    except (ValueError, LinkError, ParameterError, DisturbanceError) as exc:
        print(f"sitl-plant: {exc}", file=sys.stderr)
        return 2
    except TelemetryError as exc:  # the Zenoh session could not be configured or opened
        print(f"sitl-plant: cannot publish truth: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, frame: object) -> None:
        log.info("signal %d: shutting down", signum)
        plant.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        plant.run()
    finally:
        if truth is not None:
            truth.close()
    log.info("plant stopped at t=%.3f s; input %s; lockstep timeouts %d, superseded setpoints %d",
             plant.vehicle.t_s, plant.stats.as_dict(), plant.lockstep_timeouts, plant.lockstep_superseded)
    if plant.fault_counts():
        log.info("injected faults: %s", plant.fault_counts())
    return 0


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
