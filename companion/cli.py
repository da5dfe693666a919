"""``companion``: fly a mission file on a PX4 or ArduPilot autopilot over MAVLink.

    companion --connect ENDPOINT --mission FILE [--controller NAME]
              [--autopilot auto|px4|ardupilot] [--rate HZ] [--sysid N] [--compid N]
              [--stale-s S] [--max-replaced SHARE] [--heartbeat-timeout S]
              [--ready-timeout S] [--liftoff-timeout S]
              [--signing-key FILE] [--signing-link-id N]
              [--trace FILE] [--zenoh-connect ENDPOINT]... [--zenoh-listen ENDPOINT]...
              [--zenoh-config FILE] [--no-telemetry] [--busy-poll] [--cpu N] [-v]

ENDPOINT: udpin:HOST:PORT (default udpin:127.0.0.1:14540), udpout:HOST:PORT,
tcp:HOST:PORT, serial:DEVICE[:BAUD].

--signing-key FILE: MAVLink 2 signing with the 32-byte key in FILE (32 raw bytes, or
64 hexadecimal characters): every frame sent is signed; unsigned frames (except
HEARTBEAT and RADIO_STATUS, never acted upon), frames signed with another key and
replayed frames are refused and counted.

Exit status:
  0   the mission was flown, the vehicle landed and disarmed, at most --max-replaced
      of its ticks were replaced by the safe command and at most that share levelled
      by the tilt limit (one summary line on stdout, "completed");
  1   the mission failed or was aborted (autopilot not ready in time, a command
      refused, no lift-off, state lost or frozen, the flight envelope left, another controller
      on the vehicle, the autopilot restarted, ...);
  2   bad arguments, mission file (also a mission outside its [envelope]), key file
      or endpoint (also a host that does not resolve);
  3   the mission was flown and landed but is not a clean success: more than
      --max-replaced of its ticks were replaced or levelled by the tilt limit (summary
      on stdout, "flown but not clean", reason on stderr);
  128+N stopped by signal N (SIGINT 130, SIGTERM 143) after landing.
Whenever the status is not 0, stderr holds one line, ``companion: REASON``; log
messages go to stderr too, only when asked: -v for warnings and progress (what
the autopilot is not ready with yet, lift-off, replaced ticks), -vv for debugging.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from companion.control.flight import CONTROLLER_NAMES
from companion.errors import CompanionError, FlightAborted, InputError
from companion.loop import DEFAULT_MAX_REPLACED_SHARE, CompanionConfig, FlightReport, StopRequest, fly
from companion.mission_file import load
from companion.session import SessionTimeouts
from companion.telemetry import NullTelemetry, TelemetrySink
from mavwire import signing
from mavwire.errors import WireError, WireInputError

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_DEGRADED = 0, 1, 2, 3


def _number(ok: Callable[[float], bool], what: str) -> Callable[[str], float]:
    """An argparse type: a float for which ``ok`` holds, else an error saying ``what`` it must be."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{what}, got {text}")
        return v
    return parse


_positive_rate = _number(lambda v: 0.0 < v <= 10000.0, "rate must be in (0, 10000] Hz")
_seconds = _number(lambda v: 0.0 < v < 1e6, "time must be a number of seconds > 0")
_share = _number(lambda v: 0.0 <= v <= 1.0, "share must be in [0, 1]")


def _mav_id(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 255:
        raise argparse.ArgumentTypeError(f"MAVLink id must be in 1..255, got {text!r}")
    return int(text)


def _link_id(text: str) -> int:
    if not text.isdigit() or not 0 <= int(text) <= 255:
        raise argparse.ArgumentTypeError(f"link id must be in 0..255, got {text!r}")
    return int(text)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="udpin:127.0.0.1:14540", metavar="ENDPOINT",
                   help="MAVLink endpoint of the autopilot (default %(default)s)")
    p.add_argument("--mission", required=True, type=Path, metavar="FILE", help="scenario / mission file (TOML)")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, help="controller (default: the mission file's)")
    p.add_argument("--autopilot", choices=("auto", "px4", "ardupilot"), default="auto",
                   help="autopilot family (default: detect from its HEARTBEAT)")
    p.add_argument("--rate", type=_positive_rate, metavar="HZ",
                   help="control rate (default: the mission file's timing.control_rate_hz, 250 Hz)")
    p.add_argument("--sysid", type=_mav_id, default=1, help="own MAVLink system id (default %(default)s)")
    p.add_argument("--compid", type=_mav_id, default=191, help="own MAVLink component id (default %(default)s)")
    p.add_argument("--stale-s", type=_seconds, metavar="S",
                   help="a tick whose newest LOCAL_POSITION_NED is further than this from its ATTITUDE's "
                        "time_boot_ms is replaced by hover, and a state exactly unchanged this long in the air "
                        "(frozen) is held at levelled hover, landing after 1 s (default: the mission file's "
                        "timing.stale_s, 0.1)")
    p.add_argument("--max-replaced", type=_share, default=DEFAULT_MAX_REPLACED_SHARE, metavar="SHARE",
                   help="largest share of replaced mission ticks for exit status 0 (default %(default)s)")
    p.add_argument("--heartbeat-timeout", type=_seconds, default=SessionTimeouts.heartbeat_wait_s, metavar="S",
                   help="wait this long for the autopilot's first HEARTBEAT (default %(default)s)")
    p.add_argument("--ready-timeout", type=_seconds, default=SessionTimeouts.ready_timeout_s, metavar="S",
                   help="wait this long for a position and the autopilot's readiness (default %(default)s)")
    p.add_argument("--liftoff-timeout", type=_seconds, default=CompanionConfig.liftoff_timeout_s, metavar="S",
                   help="after arming, wait this long for lift-off (default %(default)s)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing key file: 32 raw bytes or 64 hex characters (default: unsigned)")
    p.add_argument("--signing-link-id", type=_link_id, default=0, metavar="N",
                   help="link id of the signed frames, 0..255 (default %(default)s)")
    p.add_argument("--trace", type=Path, metavar="FILE", help="write every step sample as one JSON line")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="Zenoh configuration file")
    p.add_argument("--no-telemetry", action="store_true", help="publish no telemetry")
    p.add_argument("--busy-poll", action="store_true",
                   help="poll the link without sleeping: lower, steadier reaction latency for one busy CPU core")
    p.add_argument("--cpu", type=int, metavar="N",
                   help="run the control loop's thread on CPU N only (Linux); against sitl-plant in lockstep, the "
                        "CPU of its --cpu: each tick then changes hands without waking another CPU")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log warnings and progress to stderr (-vv: debug); by default only errors")
    return p


def make_sink(args: argparse.Namespace) -> TelemetrySink:
    """The telemetry sink the options ask for: ZenohTelemetry when available, else NullTelemetry."""
    if args.no_telemetry:
        return NullTelemetry()
    from companion import telemetry

    zenoh_cls = getattr(telemetry, "ZenohTelemetry", None)
    if zenoh_cls is None:
        log.warning("Zenoh telemetry is not available in this installation: telemetry off")
        return NullTelemetry()
    # Telemetry that cannot start is an error, never silently off (e.g. the default port taken):
    # --no-telemetry flies without it.
    try:
        return zenoh_cls(sysid=args.sysid, connect=args.zenoh_connect, listen=args.zenoh_listen,
                         config_file=str(args.zenoh_config) if args.zenoh_config else None)
    except Exception as exc:
        raise InputError(f"cannot start Zenoh telemetry: {exc}; --no-telemetry flies without it") from None


def _summary(report: FlightReport) -> str:
    lat = report.latency_percentiles_us()
    c = report.counters
    replaced = ", ".join(f"{n} {why}" for why, n in sorted(report.replaced.items())) or "none"
    link = report.link
    signing = link.get("signing")
    refused = (f", signing refused {signing['unsigned']} unsigned / {signing['bad_signature']} bad signature / "
               f"{signing['replayed']} replayed" if signing else "")
    return (f"mission {report.mission} {'completed' if report.clean else 'flown but not clean'} with "
            f"{report.controller} on {report.autopilot}: "
            f"{report.steps} steps, latency p50 {lat['p50']:.0f} us p99 {lat['p99']:.0f} us, "
            f"replaced {report.replaced_ticks} of {report.ticks} ticks ({100.0 * report.replaced_share:.2f} %: "
            f"{replaced}), tilt-limited {report.tilt_limited}, missing {report.missing_ticks} ticks, "
            f"link lost {link.get('lost', 0)} of {link.get('received', 0) + link.get('lost', 0)} frames "
            f"({100.0 * link.get('loss_share', 0.0):.1f} %), dropped {link.get('foreign_datagrams', 0)} from other "
            f"addresses{refused}, dropped {c.out_of_order_attitude + c.out_of_order_position} out of order / "
            f"{report.bad_frames} bad frames, lift-off {report.liftoff_s:.2f} s after arming"
            + "".join(f"\nWARNING vehicle model: {w}" for w in report.model_warnings)
            + _identified(report)
            + (f"\nERROR {report.params_not_restored}" if report.params_not_restored else ""))


def _identified(report: FlightReport) -> str:
    """One line per identified value the flight adopted."""
    lines = []
    for t_s, what, old, new in report.identified.get("adoptions", []):
        lines.append(f"\nidentified at t = {t_s:.1f} s: {what} {old:.3g} -> {new:.3g}")
    return "".join(lines)


def _reason(text: str) -> None:
    """The one line on stderr that says why the companion stopped."""
    print("companion: " + " ".join(text.split()), file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the companion; returns the exit status (see the module doc)."""
    args = _parser().parse_args(argv)
    level = (logging.ERROR, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="companion: %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    stop = StopRequest()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            name = signal.Signals(signum).name
            # mypy cannot type a lambda with a default argument (python/mypy#15459)
            previous[signum] = signal.signal(signum, lambda n, _f, name=name: stop.request(name, n))  # type: ignore[misc]
    sink: TelemetrySink = NullTelemetry()
    try:
        mission = load(args.mission)
        key = signing.load_key(args.signing_key) if args.signing_key else None
        sink = make_sink(args)
        config = CompanionConfig(endpoint=args.connect, autopilot=args.autopilot, sysid=args.sysid,
                                 compid=args.compid, controller=args.controller, rate_hz=args.rate,
                                 trace_path=args.trace, busy_poll=args.busy_poll, cpu=args.cpu, stale_s=args.stale_s,
                                 max_replaced_share=args.max_replaced, liftoff_timeout_s=args.liftoff_timeout,
                                 signing_key=key, signing_link_id=args.signing_link_id,
                                 timeouts=replace(SessionTimeouts(), ready_timeout_s=args.ready_timeout,
                                                  heartbeat_wait_s=args.heartbeat_timeout))
        report = fly(mission, config, sink, stop)
    except (InputError, WireInputError) as exc:
        _reason(str(exc))
        return EXIT_INPUT
    except FlightAborted as exc:
        _reason(exc.reason)
        return 128 + stop.signum if stop.count and stop.signum else EXIT_FAILED
    except (CompanionError, WireError) as exc:
        _reason(str(exc))
        return EXIT_FAILED
    finally:
        sink.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    print(_summary(report))
    if not report.clean:
        if report.replaced_share > report.max_replaced_share:
            _reason(f"not a clean flight: {report.replaced_ticks} of {report.ticks} mission ticks "
                    f"({100.0 * report.replaced_share:.2f} %) were replaced by the safe command, more than "
                    f"--max-replaced {report.max_replaced_share:g}")
        else:
            _reason(f"not a clean flight: the tilt limit levelled {report.tilt_limited} of {report.ticks} mission "
                    f"ticks ({100.0 * report.tilt_limited_share:.2f} %), more than --max-replaced "
                    f"{report.max_replaced_share:g}")
        return EXIT_DEGRADED
    return EXIT_OK


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
