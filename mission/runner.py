"""Many runs, in parallel, with progress; the first failure stops them all (runtime).

Ideal-path runs are pure computation and go to a process pool (at idle priority while full-stack
runs fly beside them, so that they use only the CPU time the lockstep runs leave); full-stack runs
are mostly waiting on their child processes and go to a thread pool, each with
its own :class:`~mission.processes.ProcessGroup`. Whatever happens (a failed
process, SIGINT/SIGTERM, an exception), every child of every run is stopped
before :func:`run_all` returns or raises: the companions first, each given time
to land its vehicle, then the plants and the subscribers
(:class:`~mission.processes.ProcessGroup`). A second SIGINT/SIGTERM makes the
companions stop at once. :class:`~mission.processes.Stopped` carries the signal.
"""

from __future__ import annotations

import functools
import logging
import os
import signal
import threading
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, ThreadPoolExecutor, wait
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mavwire import cpu
from mission import forkserver
from mission.inprocess import RunResult, fly_ideal
from mission.processes import ProcessGroup, Stopped
from mission.scenario import Scenario, load
from mission.sitl import fly_sitl

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    scenario: Scenario
    controller: str
    path: str
    """``ideal`` or ``sitl``."""
    profile: str | None = None
    """sitl: the plant's realism profile (None: the scenario's ``[plant] profile``); unused on ideal."""

    @property
    def label(self) -> str:
        if self.path == "sitl":
            profile = self.profile or self.scenario.plant_profile
            return f"{self.scenario.name} {self.controller} (sitl, {profile} profile)"
        return f"{self.scenario.name} {self.controller} ({self.path})"


class RunFailed(RuntimeError):
    """A run failed; the message names the run and, for a process, its name, exit code and log."""


def _idle_priority() -> None:
    """Run this process only when a CPU has nothing else to do (SCHED_IDLE; else nice 19)."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


def _report_ideal(progress: _Progress, job: Job, future: Future[RunResult]) -> None:
    if not future.cancelled() and future.exception() is None:
        progress.finished(job)


def _fly_ideal(source: str, controller: str) -> RunResult:
    return fly_ideal(load(source), controller)


class _Progress:
    def __init__(self, total: int, out: IO[str]) -> None:
        self.total = total
        self.done = 0
        self.out = out
        self.start = time.monotonic()
        self.lock = threading.Lock()

    def started(self, job: Job) -> None:
        with self.lock:
            print(f"[{self.done + 1}/{self.total}] {job.label}: flying", file=self.out, flush=True)

    def finished(self, job: Job, wall_s: float | None = None) -> None:
        """Report ``job`` done (``wall_s``: how long it took, when known)."""
        with self.lock:
            self.done += 1
            elapsed = time.monotonic() - self.start
            left = elapsed / self.done * (self.total - self.done)
            took = ""
            if wall_s:
                took = f" in {wall_s:.1f} s ({job.scenario.timing.total_s / wall_s:.1f}x real time)"
            print(f"[{self.done}/{self.total}] {job.label}: done{took}; {elapsed:.0f} s elapsed, ~{left:.0f} s left",
                  file=self.out, flush=True)


def run_all(jobs: Sequence[Job], out_dir: Path, workers: int, out: IO[str]) -> list[RunResult]:
    """Fly every job; full-stack runs keep their logs, trace and MCAP in ``out_dir/runs/``."""
    progress = _Progress(len(jobs), out)
    stop = threading.Event()
    groups: set[ProcessGroup] = set()
    groups_lock = threading.Lock()

    def track(group: ProcessGroup | None, holder: list[ProcessGroup]) -> None:
        with groups_lock:
            if group is None:
                for g in holder:
                    groups.discard(g)
            else:
                holder.append(group)
                groups.add(group)

    # Each full-stack run in flight has a CPU of its own for its plant's and companion's loops
    # (as many as there are CPUs; runs beyond that are not pinned).
    free_cpus = cpu.allowed_cpus()
    cpus_lock = threading.Lock()

    def sitl_job(job: Job) -> RunResult:
        if stop.is_set():
            raise Stopped("stopped before it started")
        progress.started(job)
        t0 = time.monotonic()
        holder: list[ProcessGroup] = []
        run_dir = out_dir / "runs" / f"{job.scenario.name}-{job.controller}"
        with cpus_lock:
            mine = free_cpus.pop(0) if free_cpus else None
        try:
            res = fly_sitl(job.scenario, job.controller, run_dir, lambda g: track(g, holder), stop,
                           profile=job.profile, cpu=mine)
        except Stopped:
            raise
        except Exception as exc:
            raise RunFailed(f"{job.label} failed: {exc}\n(logs in {run_dir})") from exc
        finally:
            if mine is not None:
                with cpus_lock:
                    free_cpus.append(mine)
        progress.finished(job, time.monotonic() - t0)
        return res

    signals: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        signals.append(signum)
        if len(signals) == 1:
            log.warning("signal %d: stopping every run (companions land first; again to stop them at once)", signum)
            stop.set()
            return
        log.warning("signal %d again: companions stop commanding at once", signum)
        with groups_lock:
            live = list(groups)
        for g in live:
            g.hurry()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    results: list[RunResult] = []
    try:
        ideal = [j for j in jobs if j.path == "ideal"]
        sitl = [j for j in jobs if j.path == "sitl"]
        if sitl and forkserver.enabled():
            forkserver.default().prepare()  # it imports the programs meanwhile
        with ExitStack() as stack:
            ideal_futures: list[tuple[Job, Future[RunResult]]] = []
            if ideal:
                # Beside full-stack runs, the ideal path's computation runs at idle priority: it
                # takes the CPU time the lockstep runs leave (each waits on its other half a
                # tick at a time), never the time they would run.
                pool = stack.enter_context(ProcessPoolExecutor(
                    max_workers=max(1, workers), initializer=_idle_priority if sitl else None))
                ideal_futures = [(j, pool.submit(_fly_ideal, j.scenario.source, j.controller)) for j in ideal]
                if not sitl:
                    for j, f in ideal_futures:
                        results.append(f.result())
                        progress.finished(j)
            sitl_results: list[RunResult] = []
            if sitl:
                with ThreadPoolExecutor(max_workers=max(1, workers)) as threads:
                    futures: list[Future[RunResult]] = [threads.submit(sitl_job, j) for j in sitl]
                    for j, f in ideal_futures:
                        f.add_done_callback(functools.partial(_report_ideal, progress, j))
                    everything: list[Future[RunResult]] = futures + [f for _, f in ideal_futures]
                    done, pending = wait(everything, return_when=FIRST_EXCEPTION)
                    failed = next((f for f in done if f.exception() is not None), None)
                    if failed is not None or stop.is_set():
                        stop.set()
                        for f in pending:
                            f.cancel()
                        wait([f for f in pending if f in futures])
                        _stop_groups(groups, groups_lock)
                        exc = failed.exception() if failed is not None else None
                        if exc is not None and not isinstance(exc, Stopped):
                            raise exc
                        raise Stopped("stopped by a signal", signals[0] if signals else 0)
                    results += [f.result() for _, f in ideal_futures]
                    sitl_results = [f.result() for f in futures]
            results += sitl_results
    finally:
        stop.set()
        _stop_groups(groups, groups_lock)
        for s, h in previous.items():
            signal.signal(s, h)
    return results


def _stop_groups(groups: set[ProcessGroup], lock: threading.Lock) -> None:
    with lock:
        live = list(groups)
    for g in live:
        g.stop_all()
