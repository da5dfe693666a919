"""``--cpu N`` pins the plant's simulation loop and the companion's control loop, and only them:
their telemetry and Zenoh threads may run on any CPU; a runner gives each run in flight its own."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavwire import cpu
from tests.sitl.fake_autopilot import free_port

pytestmark = [pytest.mark.sitl, pytest.mark.skipif(not cpu.allowed_cpus(), reason="needs sched_setaffinity")]

MISSION = 'name = "m"\n[timing]\nduration_s = 1.0\n[reference]\nz = [{ kind = "step", value = 1.0 }]\n'


def allowed_list(pid: int, tid: int) -> str:
    """A thread's Cpus_allowed_list, as the kernel reports it ("0", "0-1")."""
    for line in Path(f"/proc/{pid}/task/{tid}/status").read_text().splitlines():
        if line.startswith("Cpus_allowed_list:"):
            return line.split(":", 1)[1].strip()
    raise AssertionError(f"no Cpus_allowed_list for thread {tid} of {pid}")


def wait_for_main_thread_on(proc: subprocess.Popen, want: str, deadline_s: float = 30.0) -> dict[int, str]:
    """Every thread's Cpus_allowed_list once the main thread's is ``want``."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        assert proc.poll() is None, f"exited with {proc.returncode}"
        if allowed_list(proc.pid, proc.pid) == want:
            return {int(t): allowed_list(proc.pid, int(t)) for t in os.listdir(f"/proc/{proc.pid}/task")}
        time.sleep(0.02)
    raise AssertionError(f"the main thread never ran on CPU {want} only")


@pytest.mark.parametrize("program", ["sitl_plant", "companion"])
def test_cpu_pins_the_loop_thread_and_no_other(program, tmp_path):
    cpus = cpu.allowed_cpus()
    want = cpus[-1]
    everything = allowed_list(os.getpid(), os.getpid())
    port = free_port()
    if program == "sitl_plant":
        argv = ["--mavlink", f"udpout:127.0.0.1:{port}", "--zenoh-truth"]
    else:
        (tmp_path / "m.toml").write_text(MISSION)
        argv = ["--connect", f"udpin:127.0.0.1:{port}", "--mission", str(tmp_path / "m.toml"),
                "--heartbeat-timeout", "60"]
    proc = subprocess.Popen([sys.executable, "-m", program, *argv, "--cpu", str(want)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        threads = wait_for_main_thread_on(proc, str(want))
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    others = [v for tid, v in threads.items() if tid != proc.pid]
    assert others  # Zenoh's threads, the telemetry publisher
    if len(cpus) > 1:
        assert all(v == everything for v in others), threads


def test_the_runner_gives_each_run_in_flight_a_cpu_of_its_own(tmp_path, monkeypatch):
    from mission import runner
    from mission.scenario import find

    seen: list[int | None] = []

    def fake_fly_sitl(scenario, controller, run_dir, on_group, stop, profile=None, cpu=None):
        seen.append(cpu)
        raise RuntimeError("not flown")

    monkeypatch.setattr(runner, "fly_sitl", fake_fly_sitl)
    jobs = [runner.Job(find("paper-z-step"), "itsmc3", "sitl")]
    with pytest.raises(runner.RunFailed):
        runner.run_all(jobs, tmp_path, workers=1, out=io.StringIO())
    assert seen == [cpu.allowed_cpus()[0]]
