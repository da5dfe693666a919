"""``mission``: scenarios, the paper's experiments and the runner.

    mission list                         the bundled scenarios
    mission paper [--path both|sitl|ideal] [--profile px4|ideal] [--out DIR]
    mission run FILE... [--path both|sitl|ideal] [--profile px4|ideal] [--controller NAME] [--out DIR]
                         [--draw K [--seed S] [--vary NAME=DIST]...]
    mission sweep FILE --draws N [--controller NAME]... [--vary NAME=DIST]... [--criterion NAME=BOUND]...
                       [--path ideal|sitl] [--profile px4|ideal] [--seed S] [--out DIR]
                       [--jobs N | --workers N | --scheduler tcp://HOST:PORT]
    mission tune FILE [--controller NAME] [--draws N] [--quantile Q] [--tv-budget R] [--out DIR]
    mission analyze [--sysid N] [--out FILE.json] [--until-mission-end] [--timeout S] [ZENOH]
    mission record --out FILE.mcap [--until-mission-end] [--timeout S] [ZENOH]
    mission dashboard [--host 127.0.0.1] [--port 8765] [--web-port 8766] [--snapshot FILE.png] [--sysid N] [ZENOH]
    mission snapshot --out FILE.png [--sysid N] [--timeout S] [ZENOH]

ZENOH: --zenoh-connect ENDPOINT, --zenoh-listen ENDPOINT (repeatable), --zenoh-config FILE.json5
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from companion.control.flight import CONTROLLER_NAMES
from mission.names import PAPER_SCENARIOS, PLANT_PROFILES

if TYPE_CHECKING:  # loaded where used, so that the Zenoh subcommands start without numpy and the scenarios
    from mission import sweep
    from mission.inprocess import RunResult
    from mission.scenario import Scenario

log = logging.getLogger(__name__)

TELEMETRY_COMMANDS = ("analyze", "record", "dashboard", "snapshot")
"""The subcommands on Zenoh's side, which need none of the flight code."""


def write_outputs(results: Sequence[RunResult], scenarios: Sequence[Scenario], out_dir: Path, workers: int = 1) -> None:
    """Print the tables and checks; write results.json, the figures (``workers`` drawn at once) and report.md."""
    from mission import report

    out_dir.mkdir(parents=True, exist_ok=True)
    primary = {s.name: s.primary_channel for s in scenarios}
    print(report.console_tables(results, primary))
    checks = report.checks_table(results, primary)
    if len(checks) > 1:
        print("Headline checks of the corrected 3-ITSMC (itsmc3)")
        print(report.format_text_table(checks))
        print()
    report.write_results(results, out_dir)
    figures = report.write_figures(results, primary, out_dir, workers)
    (out_dir / "report.md").write_text(report.markdown_report(results, primary, figures) + "\n", encoding="utf-8")
    print(f"wrote {out_dir / 'results.json'}, {out_dir / 'report.md'} and {len(figures)} figures")


def _split(text: str | None, allowed: Sequence[str], what: str) -> list[str]:
    from mission.scenario import ScenarioError

    if not text:
        return list(allowed)
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if bad:
        raise ScenarioError(f"unknown {what} {', '.join(bad)} (known: {', '.join(allowed)})")
    return items


def _profile(args: argparse.Namespace, scenario: Scenario, path: str) -> str | None:
    """The plant profile a job flies: ``--profile``, else the scenario's; None on the ideal path."""
    return (args.profile or scenario.plant_profile) if path == "sitl" else None


def _port(text: str) -> int:
    """A TCP port 1..65535."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a port must be an integer 1..65535, got {text!r}") from None
    if not 1 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"a port must be 1..65535, got {n}")
    return n


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mission", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the bundled scenarios")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--path", choices=("both", "sitl", "ideal"), default="both",
                        help="sitl: through the full stack (sitl-plant in lockstep, companion, telemetry "
                             "subscribers; one process each on loopback); ideal: the controller's U1..U4 applied "
                             "directly to the dynamics, in process; both (default)")
        sp.add_argument("--profile", choices=PLANT_PROFILES,
                        help="the plant's realism profile on the sitl path (sitl-plant --profile): px4, PX4-like "
                             "stream timing and an estimator between the truth and what is reported; ideal, exact "
                             "streams and the truth as the estimate (default: each scenario's [plant] profile, "
                             "px4 unless it says otherwise)")
        sp.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
        sp.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="runs in parallel, and figures drawn at once (default: cores)")

    pp = sub.add_parser("paper", help="the paper's four experiments with every controller")
    common(pp)
    pp.add_argument("--controllers", help=f"comma list (default: all of {', '.join(CONTROLLER_NAMES)})")
    pp.add_argument("--scenarios", help=f"comma list (default: {', '.join(PAPER_SCENARIOS)})")
    rp = sub.add_parser("run", help="fly scenario files (or bundled scenario names)")
    common(rp)
    rp.add_argument("files", nargs="+", help="scenario TOML files or bundled names")
    rp.add_argument("--controller", choices=CONTROLLER_NAMES, help="override the scenario's controller")
    _add_draw_options(rp)
    _add_sweep_parser(sub)

    tp = sub.add_parser("tune", help="gains for a declared uncertainty set, searched on the in-process path")
    tp.add_argument("file", help="scenario TOML file or bundled name; its primary channel is tuned")
    tp.add_argument("--controller", choices=CONTROLLER_NAMES, default="itsmc3", help="controller (default itsmc3)")
    tp.add_argument("--draws", type=int, default=20, help="random draws of the uncertainty set (default 20)")
    tp.add_argument("--quantile", type=float, default=1.0,
                    help="the error judged: this quantile of the draws' last-20 %% max |e| (default 1: the worst)")
    tp.add_argument("--tv-budget", type=float, default=0.05,
                    help="largest median control TV, as a fraction of SMC's on the same draws (default 0.05)")
    tp.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    tp.add_argument("--mass", type=float, default=0.3, help="mass error, uniform in +-F (default 0.3)")
    tp.add_argument("--inertia", type=float, default=0.3, help="each inertia's error, uniform in +-F (default 0.3)")
    tp.add_argument("--wind-amplitude", default="0:1", metavar="LO:HI",
                    help="sine wind amplitude on altitude and roll, uniform (default 0:1)")
    tp.add_argument("--wind-frequency", default="0.25:1", metavar="LO:HI",
                    help="sine wind frequency [Hz], uniform (default 0.25:1)")
    tp.add_argument("--max-evals", type=int, default=60, help="candidates flown at most (default 60)")
    tp.add_argument("--out", type=Path, default=Path("results/tune"),
                    help="folder for gains.toml and tune.json (default results/tune)")

    def zenoh(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
        sp.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable)")
        sp.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 configuration file")

    def ending(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--until-mission-end", action="store_true", help="stop after the companion's mission_end")
        sp.add_argument("--timeout", type=float, metavar="S", help="stop after S seconds")

    ap = sub.add_parser("analyze", help="a run's metrics live from Zenoh telemetry")
    ap.add_argument("--sysid", type=int, default=1, help="vehicle to analyse (default 1)")
    ap.add_argument("--out", type=Path, help="write the final metrics, counts and gaps as JSON")
    ending(ap)
    zenoh(ap)
    recp = sub.add_parser("record", help="record every telemetry sample to MCAP")
    recp.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    ending(recp)
    zenoh(recp)
    dp = sub.add_parser("dashboard", help="live telemetry: a web page, a Foxglove WebSocket, PNG snapshots")
    dp.add_argument("--host", default="127.0.0.1", help="address of the page and the WebSocket (default 127.0.0.1)")
    dp.add_argument("--port", type=_port, default=8765, help="Foxglove WebSocket port (default 8765)")
    dp.add_argument("--web-port", type=_port, default=8766, help="web page port (default 8766)")
    dp.add_argument("--snapshot", type=Path, help="PNG file written on SIGUSR1")
    dp.add_argument("--sysid", type=int, default=1, help="vehicle of the SIGUSR1 snapshot (default 1)")
    dp.add_argument("--timeout", type=float, metavar="S", help="stop after S seconds")
    zenoh(dp)
    sp_ = sub.add_parser("snapshot", help="fetch a PNG of a running dashboard's plots")
    sp_.add_argument("--out", type=Path, required=True, help="PNG file to write")
    sp_.add_argument("--sysid", type=int, default=1, help="vehicle (default 1)")
    sp_.add_argument("--timeout", type=float, default=5.0, metavar="S", help="give up after S seconds (default 5)")
    zenoh(sp_)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    if args.command in TELEMETRY_COMMANDS:
        return _telemetry_command(args)
    return _flight_command(args)


def _flight_command(args: argparse.Namespace) -> int:
    """Dispatch of the subcommands that load scenarios and fly (or tune, or sweep) them."""
    from mission.processes import Stopped
    from mission.runner import Job, RunFailed, run_all
    from mission.scenario import ScenarioError, bundled, find, load

    try:
        if args.command == "list":
            for path in bundled():
                s = load(path)
                print(f"{s.name:18s} {s.primary_channel:5s} {s.timing.warmup_s:g}+{s.timing.duration_s:g} s  "
                      f"{s.description.splitlines()[0] if s.description else ''}")
            return 0
        if args.command == "tune":
            return _tune(args)
        if args.jobs < 1:
            raise ScenarioError("--jobs must be >= 1")
        paths = ("sitl", "ideal") if args.path == "both" else (args.path,)
        if args.command == "paper":
            scenarios = [find(n) for n in _split(args.scenarios, PAPER_SCENARIOS, "scenario")]
            controllers = _split(args.controllers, CONTROLLER_NAMES, "controller")
            jobs = [Job(s, c, p, _profile(args, s, p)) for p in paths for s in scenarios for c in controllers]
        elif args.command == "sweep":
            return _sweep_command(args)
        else:
            scenarios = [find(f) for f in args.files]
            if args.draw is not None:
                return _run_draw(args, scenarios, paths)
            if args.seed is not None or args.vary:
                raise ScenarioError("--seed and --vary choose a sweep's draw: they need --draw K")
            jobs = [Job(s, args.controller or s.controller, p, _profile(args, s, p)) for p in paths for s in scenarios]
        results = run_all(jobs, args.out, args.jobs, sys.stderr)
        write_outputs(results, scenarios, args.out, args.jobs)
        return 0
    except ScenarioError as exc:
        print(f"mission: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"mission: {exc}", file=sys.stderr)
        return 1
    except Stopped as exc:
        print("mission: stopped; every process of every run was stopped", file=sys.stderr)
        return 128 + (exc.signum or signal.SIGINT)


def _tune(args: argparse.Namespace) -> int:
    from mission import tune

    try:
        doc, source = tune.read_document(args.file)
        unc = tune.UncertaintySet(args.mass, args.inertia, tune.parse_range(args.wind_amplitude, "--wind-amplitude"),
                                  tune.parse_range(args.wind_frequency, "--wind-frequency"))
        result = tune.tune(doc, source, args.controller, args.draws, args.quantile, args.tv_budget, args.seed, unc,
                           args.max_evals, progress=lambda text: print(text, file=sys.stderr, flush=True))
    except tune.TuneError as exc:
        print(f"mission: {exc}", file=sys.stderr)
        return 2
    path = tune.write(result, args.out)
    s, b = result.start, result.best
    print(f"{result.controller} on {result.channel}, {args.draws} draws, quantile {args.quantile:g}: "
          f"error {s.error:.3g} -> {b.error:.3g}, TV {100 * s.tv_ratio:.2f} % -> {100 * b.tv_ratio:.2f} % of SMC's "
          f"(budget {100 * args.tv_budget:g} %), {result.evaluations} candidates")
    print(result.snippet(), end="")
    print(f"wrote {path} and {args.out / 'tune.json'}")
    return 0


def _add_draw_options(rp: argparse.ArgumentParser) -> None:
    """``mission run --draw K``: refly one draw of a sweep."""
    rp.add_argument("--draw", type=int, metavar="K",
                    help="fly draw K of the scenario's sweep (mission sweep) with exactly its parameters")
    rp.add_argument("--seed", type=int, metavar="S", help="with --draw: the sweep's seed (default: its [sweep] seed "
                                                          "or the scenario's)")
    rp.add_argument("--vary", action="append", default=[], metavar="NAME=DIST",
                    help="with --draw: the sweep's --vary options, as given to mission sweep")


def _add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    sw = sub.add_parser("sweep", help="Monte Carlo over vehicle, wind and timing; every controller on each draw",
                        description="Monte Carlo sweep of a scenario (see mission.sweep for the names and "
                                    "distributions). Writes sweep.json and report.md (with figures) to --out.")
    sw.add_argument("file", help="scenario TOML file or bundled name")
    sw.add_argument("--draws", type=int, metavar="N", help="number of draws (default: [sweep] draws, else 100)")
    sw.add_argument("--controller", action="append", choices=CONTROLLER_NAMES, metavar="NAME",
                    help=f"controller to fly on every draw (repeatable; default: [sweep] controllers, else all of "
                         f"{', '.join(CONTROLLER_NAMES)})")
    sw.add_argument("--vary", action="append", default=[], metavar="NAME=DIST",
                    help="vary NAME by DIST, e.g. mass_kg=uniform(-0.3,0.3), wind.amplitude=uniform(0,1), "
                         "timing.control_rate_hz=choice(200,250,500) (repeatable; over the file's [sweep.vary])")
    sw.add_argument("--criterion", action="append", default=[], metavar="NAME=BOUND",
                    help="success needs METRIC (primary channel) or CHANNEL.METRIC <= BOUND, e.g. ss_abs_max=5e-3 "
                         "(repeatable; over the file's [sweep.criteria])")
    sw.add_argument("--path", choices=("ideal", "sitl"), default="ideal",
                    help="ideal (default): batches in process, compiled; sitl: each draw through the full stack")
    sw.add_argument("--profile", choices=PLANT_PROFILES, help="the plant's realism profile on the sitl path")
    sw.add_argument("--seed", type=int, metavar="S", help="sweep seed (default: [sweep] seed, else the scenario's)")
    sw.add_argument("--out", type=Path, default=Path("sweep"), help="output folder (default: sweep)")
    sw.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="without --workers/--scheduler: processes for the ideal path's batches (default: cores)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="run on a local Dask cluster of N worker processes "
                                                                 "(127.0.0.1, no dashboard)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on the Dask cluster of this scheduler")


def _sweep_spec(args: argparse.Namespace, scenario: Scenario, draws: int | None,
                controllers: Sequence[str] | None, criteria: Sequence[str] = ()) -> sweep.SweepSpec:
    from mission import sweep

    vary = [sweep.parse_vary_option(v) for v in args.vary]
    crit = [sweep.parse_criterion_option(c, scenario.primary_channel) for c in criteria]
    return sweep.spec_from(scenario, draws, args.seed, controllers, vary, crit)


def _sweep_command(args: argparse.Namespace) -> int:
    from mission import sweep_run
    from mission.processes import Stopped
    from mission.scenario import ScenarioError, find

    if args.workers is not None and args.workers < 1:
        raise ScenarioError("--workers must be >= 1")
    scenario = find(args.file)
    spec = _sweep_spec(args, scenario, args.draws, args.controller, args.criterion)
    try:
        doc = sweep_run.run_sweep(scenario, spec, args.path, args.profile or scenario.plant_profile, args.out,
                                  args.workers, args.scheduler, sys.stderr, args.jobs)
    except Stopped as exc:
        print("mission: sweep stopped; the flight in progress and its processes were stopped", file=sys.stderr)
        return 128 + (exc.signum or signal.SIGINT)
    path = sweep_run.write_outputs(doc, args.out, args.file, args.vary)
    for c in spec.controllers:
        s = doc["summary"][c]
        print(f"{c:13s} success {s['successes']}/{spec.draws} ({s['success_rate'] * 100:.1f} %)")
    print(f"wrote {path} and {args.out / 'report.md'}")
    return 0


def _run_draw(args: argparse.Namespace, scenarios: Sequence[Scenario], paths: Sequence[str]) -> int:
    """``mission run FILE --draw K``: the draw's scenario on each path, as the sweep flew it."""
    import tomli_w

    from mission import sweep
    from mission.inprocess import fly_ideal
    from mission.runner import Job, run_all
    from mission.scenario import ScenarioError

    results: list[RunResult] = []
    drawn_all = []
    for s in scenarios:
        spec = _sweep_spec(args, s, None, None)
        drawn, params, latency = sweep.draw_scenario(s, spec, args.draw)
        drawn_all.append(drawn)
        args.out.mkdir(parents=True, exist_ok=True)
        doc_path = args.out / f"{s.name}-draw-{args.draw}.toml"
        doc, _ = sweep.draw_document(s, params, drawn.seed)
        doc_path.write_text(tomli_w.dumps(doc), encoding="utf-8")
        print(f"{s.name} draw {args.draw} (seed {spec.seed}): "
              + ", ".join(f"{k}={v:.6g}" for k, v in params.items()) + f"; its scenario: {doc_path}")
        controller = args.controller or s.controller
        if "sitl" in paths:
            if latency:
                raise ScenarioError("control.latency_s can be varied on the ideal path only")
            results += run_all([Job(drawn, controller, "sitl", _profile(args, drawn, "sitl"))], args.out, 1,
                               sys.stderr)
        if "ideal" in paths:
            results.append(fly_ideal(drawn, controller, latency))
    write_outputs(results, drawn_all, args.out)
    return 0


def _telemetry_command(args: argparse.Namespace) -> int:
    """Dispatch of the Zenoh subcommands (imported here: they load Zenoh, Foxglove, matplotlib)."""
    from mavwire.errors import TelemetryError
    from mission.analyze import options_from

    opts = options_from(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    try:
        if getattr(args, "timeout", None) is not None and args.timeout <= 0:
            raise TelemetryError("--timeout must be > 0")
        if args.command == "analyze":
            from mission import analyze
            return analyze.run(args.sysid, opts, args.out, args.until_mission_end, args.timeout)
        if args.command == "record":
            from mission import record
            return record.run(args.out, opts, args.until_mission_end, args.timeout)
        from mission import dashboard
        if args.command == "dashboard":
            return dashboard.run(opts, args.host, args.port, args.snapshot, args.sysid, args.timeout,
                                 web_port=args.web_port)
        return dashboard.fetch_snapshot(opts, args.sysid, args.out, args.timeout)
    except (TelemetryError, OSError) as exc:
        print(f"mission: {exc}", file=sys.stderr)
        return 2


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
