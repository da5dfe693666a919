"""The runner's ideal-path runs take only the CPU time the full-stack runs beside them leave."""

from __future__ import annotations

import io
import os
import threading

import pytest

from mission import runner
from mission.scenario import find


def _policy_of_the_worker(source: str, controller: str) -> tuple[str, int]:
    """Stands in for an ideal run (in the pool's process): which controller, at which policy."""
    return controller, os.sched_getscheduler(0)


@pytest.mark.parametrize("beside_sitl", [True, False])
def test_ideal_runs_are_idle_priority_beside_full_stack_runs_and_normal_alone(tmp_path, monkeypatch, beside_sitl):
    monkeypatch.setattr(runner, "_fly_ideal", _policy_of_the_worker)  # the pool's processes are forked
    sitl_flown = threading.Event()

    def fake_fly_sitl(scenario, controller, run_dir, on_group, stop, profile=None, cpu=None):
        sitl_flown.set()
        return ("sitl", controller)

    monkeypatch.setattr(runner, "fly_sitl", fake_fly_sitl)
    scenario = find("paper-z-step")
    jobs = [runner.Job(scenario, "pid", "ideal"), runner.Job(scenario, "smc", "ideal")]
    if beside_sitl:
        jobs.append(runner.Job(scenario, "itsmc3", "sitl"))
    results = runner.run_all(jobs, tmp_path, workers=2, out=io.StringIO())
    expected = os.SCHED_IDLE if beside_sitl else os.sched_getscheduler(0)
    assert results[:2] == [("pid", expected), ("smc", expected)]  # ideal results first, in job order
    assert results[2:] == ([("sitl", "itsmc3")] if beside_sitl else [])
    assert sitl_flown.is_set() == beside_sitl


def _diverging(source: str, controller: str) -> None:
    raise ValueError(f"{controller} diverged")


def test_a_failing_ideal_run_beside_full_stack_runs_fails_the_whole_job(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "_fly_ideal", _diverging)
    monkeypatch.setattr(runner, "fly_sitl", lambda *a, **k: "flown")
    scenario = find("paper-z-step")
    jobs = [runner.Job(scenario, "pid", "ideal"), runner.Job(scenario, "itsmc3", "sitl")]
    with pytest.raises(ValueError, match="pid diverged"):
        runner.run_all(jobs, tmp_path, workers=2, out=io.StringIO())
