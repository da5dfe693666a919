"""Running a sweep (runtime): batches in process or on Dask, progress, sweep.json and report.md.

The ideal path flies batches of draws with the compiled kernel of
:mod:`mission.batch` (every controller on each batch); the sitl path flies each
draw and controller through the full stack (:func:`mission.sitl.fly_sitl`). The
work is a list of tasks, each a pure function of the scenario document, the sweep
and the draw indices it covers, so it runs the same here (in a pool of processes),
on a local Dask cluster (``workers``, on 127.0.0.1, dashboard off) or on any Dask scheduler
(``scheduler``): results are put in draw order and reduced in that order, and the
same seed gives byte-identical sweep.json whichever ran it.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing
import os
import shlex
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Protocol

from mission.batch import fly_ideal_batch
from mission.metrics import METRIC_NAMES
from mission.processes import Stopped
from mission.scenario import Scenario, from_mapping
from mission.sweep import (
    SweepError,
    SweepSpec,
    draw_parameters,
    draw_scenario,
    flight_seed,
    judge,
    metrics_document,
    sweep_document,
)
from mission.trace import METRIC_CHANNELS

log = logging.getLogger(__name__)

IDEAL_BATCH = 20
"""Draws per ideal-path task (every controller flies each)."""
REPORT_METRICS = ("ss_abs_max", "settling_time_s", "control_tv", "energy")
WORST_SHOWN = 5

_STOP = threading.Event()
"""Set by SIGINT or SIGTERM while a full-stack sweep runs in this process: the flight in
progress stops with every process it started (companions land first), and no other starts."""


def ideal_task(doc: dict[str, Any], source: str, spec: SweepSpec, indices: Sequence[int]) -> list[tuple[int, dict]]:
    """Fly draws ``indices`` of ``spec`` on the ideal path with every controller of the sweep.

    Returns per draw ``(index, {controller: metrics document})``.
    """
    base = from_mapping(doc, source)
    drawn = [draw_scenario(base, spec, k) for k in indices]
    scenarios = [d[0] for d in drawn]
    latencies = [d[2] for d in drawn]
    per_c = {c: fly_ideal_batch(scenarios, c, latencies) for c in spec.controllers}
    return [(k, {c: {"metrics": metrics_document(per_c[c][i])} for c in spec.controllers})
            for i, k in enumerate(indices)]


def sitl_task(doc: dict[str, Any], source: str, spec: SweepSpec, index: int, controller: str, profile: str | None,
              run_root: str) -> list[tuple[int, dict]]:
    """Fly draw ``index`` with ``controller`` through the full stack (logs under ``run_root``).

    A run that fails (a process exits non-zero, the companion ends the flight) is recorded
    with no metrics and its ``error`` (the first line of the failure), so the draw fails.
    """
    from mission.sitl import fly_sitl

    base = from_mapping(doc, source)
    drawn, params, latency = draw_scenario(base, spec, index)
    if latency:
        raise SweepError("control.latency_s can be varied on the ideal path only")
    run_dir = Path(run_root) / f"draw-{index}-{controller}"
    if _STOP.is_set():
        raise Stopped("stopped before it started")
    try:
        res = fly_sitl(drawn, controller, run_dir, stop=_STOP, profile=profile)
    except Stopped:
        raise
    except Exception as exc:  # a failed flight is a failed draw, not a failed sweep
        log.warning("draw %d, %s: the full-stack run failed: %s", index, controller, exc)
        none = {ch: dict.fromkeys(METRIC_NAMES) for ch in METRIC_CHANNELS}
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return [(index, {controller: {"metrics": none, "metrics_estimate": none, "error": first}})]
    truth = res.metrics_truth or res.metrics_estimate
    return [(index, {controller: {"metrics": metrics_document(truth),
                                  "metrics_estimate": metrics_document(res.metrics_estimate)}})]


class TextOut(Protocol):
    """Where progress lines go: a text stream, or anything with its ``write`` and ``flush``."""

    def write(self, s: str, /) -> int: ...

    def flush(self) -> None: ...


class Progress:
    """Draws done, rate and time left, at most once a second (and at the end)."""

    def __init__(self, total: int, out: TextOut, label: str) -> None:
        self.total = total
        self.out = out
        self.label = label
        self.start = time.monotonic()
        self.last = 0.0
        self.done = 0

    def add(self, draws: int) -> None:
        """``draws`` more draws have every controller's result."""
        self.done += draws
        now = time.monotonic()
        if now - self.last < 1.0 and self.done < self.total:
            return
        self.last = now
        elapsed = now - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        print(f"{self.label}: {self.done}/{self.total} draws, {rate:.1f} draws/s, {elapsed:.0f} s elapsed, "
              f"~{eta:.0f} s left", file=self.out, flush=True)


Task = tuple[Callable[..., list[tuple[int, dict]]], tuple]


def _tasks(scenario: Scenario, spec: SweepSpec, path: str, profile: str | None, run_root: Path) -> list[Task]:
    """(function, arguments) per task."""
    doc, src = scenario.doc, scenario.source
    if path == "ideal":
        idx = list(range(spec.draws))
        return [(ideal_task, (doc, src, spec, idx[i:i + IDEAL_BATCH])) for i in range(0, len(idx), IDEAL_BATCH)]
    return [(sitl_task, (doc, src, spec, k, c, profile, str(run_root))) for k in range(spec.draws)
            for c in spec.controllers]


def _run_local(tasks: Sequence[Task], jobs: int) -> Iterable[list[tuple[int, dict]]]:
    """The tasks in this process (``jobs`` 1 or a single task), else in ``jobs`` spawned processes."""
    if jobs <= 1 or len(tasks) <= 1:
        for fn, args in tasks:
            yield fn(*args)
        return
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=multiprocessing.get_context("spawn")) \
            as pool:
        for fut in as_completed([pool.submit(fn, *args) for fn, args in tasks]):
            yield fut.result()


def _run_dask(tasks: Sequence[Task], workers: int | None, scheduler: str | None) -> Iterable[list[tuple[int, dict]]]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("--workers and --scheduler need Dask: pip install 'itsmc-sitl[sweep]'") from None
    if not log.isEnabledFor(logging.DEBUG):  # Dask's own progress lines only with -v
        logging.getLogger("distributed").setLevel(logging.WARNING)
    cluster = None
    if scheduler is None:
        # Loopback only; no dashboard (the scheduler's plain HTTP routes on a free loopback port).
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               protocol="tcp", dashboard_address=None,
                               silence_logs=logging.WARNING if log.isEnabledFor(logging.DEBUG) else logging.CRITICAL,
                               scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"})
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        for fut in as_completed([client.submit(fn, *args, pure=False) for fn, args in tasks]):
            yield fut.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextmanager
def _stopped_by_signals(active: bool) -> Iterator[None]:
    """While ``active`` (and in the main thread), SIGINT and SIGTERM set :data:`_STOP`; a
    :class:`Stopped` raised inside then carries the signal's number."""
    if not active or threading.current_thread() is not threading.main_thread():
        yield
        return
    signals: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        if not signals:
            log.warning("signal %d: stopping the sweep (the flight in progress lands first)", signum)
        signals.append(signum)
        _STOP.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    except Stopped as exc:
        raise Stopped("stopped by a signal", signals[0] if signals else exc.signum) from exc
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _STOP.clear()


def run_sweep(scenario: Scenario, spec: SweepSpec, path: str = "ideal", profile: str | None = None,
              out_dir: Path = Path("sweep"), workers: int | None = None, scheduler: str | None = None,
              progress_out: IO[str] | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Fly the sweep and return the sweep.json document (not written).

    Without ``workers`` or ``scheduler`` it runs here: the ideal path's batches in ``jobs``
    processes (default: the cores), the sitl path's runs one after the other; there, SIGINT
    or SIGTERM stops the flight in progress with its processes and raises :class:`Stopped`.
    """
    if path not in ("ideal", "sitl"):
        raise SweepError(f"--path must be ideal or sitl, got {path!r}")
    if path == "sitl" and "control.latency_s" in spec.vary:
        raise SweepError("control.latency_s can be varied on the ideal path only")
    # Every draw must be valid before anything flies (errors name the draw and field).
    for k in range(spec.draws):
        draw_scenario(scenario, spec, k)
    tasks = _tasks(scenario, spec, path, profile if path == "sitl" else None, (out_dir / "runs").resolve())
    progress = Progress(spec.draws, progress_out or _NullOut(), f"sweep {scenario.name} ({path})")
    results: dict[int, dict[str, dict]] = {k: {} for k in range(spec.draws)}
    local = workers is None and scheduler is None
    if local:
        local_jobs = (jobs or os.cpu_count() or 1) if path == "ideal" else 1
        stream = _run_local(tasks, local_jobs)
    else:
        stream = _run_dask(tasks, workers, scheduler)
    n_c = len(spec.controllers)
    with _stopped_by_signals(local and path == "sitl"):
        for part in stream:
            complete = 0
            for k, per_c in part:
                before = len(results[k])
                results[k].update(per_c)
                complete += before < n_c <= len(results[k])
            progress.add(complete)
    draws = []
    for k in range(spec.draws):
        controllers = {}
        for c in spec.controllers:
            entry = results[k][c]
            failed = judge(entry["metrics"], spec.criteria)
            controllers[c] = {"success": not failed, "failed": failed, **entry}
        draws.append({"index": k, "seed": flight_seed(spec.seed, k), "parameters": draw_parameters(spec, k),
                      "controllers": controllers})
    return sweep_document(scenario, spec, path, profile if path == "sitl" else None, draws)


class _NullOut:
    def write(self, s: str) -> int:
        return len(s)

    def flush(self) -> None:
        return None


def dumps(doc: dict[str, Any]) -> str:
    """sweep.json's text: deterministic (insertion order, repr floats, no NaN)."""
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


# ----------------------------------------------------------------------------- report
def refly_command(source: str, doc: dict[str, Any], draw: int, controller: str,
                  cli_vary: Sequence[str]) -> str:
    """The command that reflies ``draw`` alone (the ``--vary`` options given on the sweep's command line)."""
    args = ["mission", "run", source, "--path", doc["path"], "--controller", controller, "--draw", str(draw),
            "--seed", str(doc["seed"])]
    if doc.get("plant_profile"):
        args += ["--profile", doc["plant_profile"]]
    for v in cli_vary:
        args += ["--vary", v]
    return shlex.join(args)


def _worst(doc: dict[str, Any], controller: str, n: int) -> list[dict[str, Any]]:
    primary = doc["primary_channel"]

    def badness(d: dict[str, Any]) -> tuple[int, float]:
        v = d["controllers"][controller]["metrics"][primary]["ss_abs_max"]
        return (1, math.inf) if v is None else (0, v)

    return sorted(doc["results"], key=lambda d: (badness(d), -d["index"]), reverse=True)[:n]


def write_report(doc: dict[str, Any], out_dir: Path, source: str, cli_vary: Sequence[str] = ()) -> list[str]:
    """report.md and its figures in ``out_dir``; returns the figure file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    primary = doc["primary_channel"]
    controllers = doc["controllers"]
    figures = []
    for metric in REPORT_METRICS:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for c in controllers:
            vals = sorted(v for d in doc["results"] if (v := d["controllers"][c]["metrics"][primary][metric]) is not None)
            if vals:
                y = [(i + 1) / len(doc["results"]) for i in range(len(vals))]
                ax.step(vals, y, where="post", label=c)
        ax.set_xlabel(f"{primary} {metric}")
        ax.set_ylabel("fraction of draws")
        if metric != "settling_time_s":
            ax.set_xscale("log")
        for key, bound in doc["criteria"].items():
            if key == f"{primary}.{metric}":
                ax.axvline(bound, color="k", linestyle="--", linewidth=0.8, label=f"criterion {bound:g}")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        ax.set_title(f"{doc['scenario']}: CDF of {metric} ({doc['draws']} draws, {doc['path']} path)", fontsize=9)
        name = f"cdf_{metric}.png"
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        figures.append(name)
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    rates = [doc["summary"][c]["success_rate"] * 100.0 for c in controllers]
    ax.bar(controllers, rates)
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 100)
    against = ", ".join(f"{k} <= {v:g}" for k, v in doc["criteria"].items()) or "finite metrics"
    ax.set_title(f"{doc['scenario']}: success against {against}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / "success.png", dpi=110)
    plt.close(fig)
    figures.append("success.png")

    lines = [f"# Sweep of {doc['scenario']} ({doc['path']} path)", "",
             f"{doc['draws']} draws, seed {doc['seed']}, controllers {', '.join(controllers)}.", "",
             "Varied: " + (", ".join(f"`{k} = {v}`" for k, v in doc["vary"].items()) or "nothing") + ".", "",
             "Success: finite metrics on both channels"
             + "".join(f", `{k} <= {v:g}`" for k, v in doc["criteria"].items()) + ".", "",
             "| controller | success | median ss_abs_max | median settling [s] | median control TV | median energy |",
             "|---|---|---|---|---|---|"]
    for c in controllers:
        s = doc["summary"][c]
        med = s[f"median_{primary}"]
        lines.append(f"| {c} | {s['successes']}/{doc['draws']} ({s['success_rate'] * 100:.1f} %) | "
                     + " | ".join(_fmt(med[m]) for m in ("ss_abs_max", "settling_time_s", "control_tv", "energy"))
                     + " |")
    lines += ["", "![success](success.png)", ""]
    for metric in REPORT_METRICS:
        lines += [f"![{metric}](cdf_{metric}.png)", ""]
    lines += ["## Worst draws", "", f"By {primary} ss_abs_max; each line's command reflies the draw alone.", ""]
    for c in controllers:
        lines += [f"### {c}", "", "| draw | ss_abs_max | parameters | refly |", "|---|---|---|---|"]
        for d in _worst(doc, c, WORST_SHOWN):
            params = ", ".join(f"{k}={v:.4g}" for k, v in d["parameters"].items())
            lines.append(f"| {d['index']} | {_fmt(d['controllers'][c]['metrics'][primary]['ss_abs_max'])} | {params} | "
                         f"`{refly_command(source, doc, d['index'], c, cli_vary)}` |")
        lines.append("")
    (out_dir / "report.md").write_text("\n".join(lines), encoding="utf-8")
    return figures


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def write_outputs(doc: dict[str, Any], out_dir: Path, source: str, cli_vary: Sequence[str] = ()) -> Path:
    """sweep.json and report.md (with figures) in ``out_dir``; returns sweep.json's path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "sweep.json"
    path.write_text(dumps(doc), encoding="utf-8")
    write_report(doc, out_dir, source, cli_vary)
    return path
