"""The processes of a full-stack run: stopped in the order that lets the companion land, one
SIGTERM each, failures reported once, and the signal's exit status."""

from __future__ import annotations

import signal
import sys
import threading
import time

import pytest

from mission import cli, runner
from mission.processes import ProcessFailed, ProcessGroup, Stopped
from tests.sitl.fake_autopilot import wait_until

pytestmark = pytest.mark.sitl

CHILD = r'''
import signal, sys, time
name, events, land_s = sys.argv[1], sys.argv[2], float(sys.argv[3])
terms = 0
def note(what):
    with open(events, "a") as f:
        f.write(f"{name} {what}\n")
def on_term(n, f):
    global terms
    terms += 1
    note(f"sigterm {terms}")
signal.signal(signal.SIGTERM, on_term)
note("up")
while not terms:
    time.sleep(0.01)
time.sleep(land_s)   # the companion lands meanwhile
note(f"exit after {terms}")
sys.exit(128 + signal.SIGTERM)
'''


def events(path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def test_the_companion_is_stopped_first_and_lands_before_the_plant_stops(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    log = tmp_path / "events"
    with ProcessGroup(tmp_path) as group:
        group.start("analyze", [sys.executable, str(script), "analyze", str(log), "0"], expect_exit=True)
        group.start("companion", [sys.executable, str(script), "companion", str(log), "0.5"], expect_exit=True,
                    stop_first=True, stop_grace_s=10.0)
        group.start("plant", [sys.executable, str(script), "plant", str(log), "0"])
        wait_until(lambda: len(events(log)) == 3, what="every child to start")
        stopper = threading.Thread(target=group.stop_all)  # a second caller, as run_all's main thread
        stopper.start()
        group.stop_all()
        stopper.join(15.0)
    ev = [e for e in events(log) if not e.endswith(" up")]
    assert ev[:2] == ["companion sigterm 1", "companion exit after 1"], ev
    assert ev.index("plant sigterm 1") > ev.index("companion exit after 1")
    assert ev.index("analyze sigterm 1") > ev.index("plant sigterm 1")
    assert group.children["companion"].popen.returncode == 143


def test_hurry_sends_the_companion_its_second_sigterm(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    log = tmp_path / "events"
    with ProcessGroup(tmp_path) as group:
        group.start("companion", [sys.executable, str(script), "companion", str(log), "1.0"], expect_exit=True,
                    stop_first=True, stop_grace_s=10.0)
        wait_until(lambda: len(events(log)) == 1, what="the child to start")
        stopper = threading.Thread(target=group.stop_all)
        stopper.start()
        wait_until(lambda: "companion sigterm 1" in events(log), what="the first SIGTERM")
        group.hurry()
        stopper.join(15.0)
    assert "companion sigterm 2" in events(log)


def test_a_failure_names_the_process_once_and_prints_its_log_once():
    exc = ProcessFailed("companion", 1, "line 1\nline 2").with_note("the vehicle landed and disarmed")
    text = str(exc)
    assert text.startswith("companion exited with code 1; the vehicle landed and disarmed; last lines of its log:")
    assert text.count("companion") == 1 and text.count("line 1") == 1


def test_sigterm_stops_every_run_and_mission_exits_143(monkeypatch, capsys):
    started = threading.Event()

    def fly_sitl(scenario, controller, run_dir, on_group, stop, profile=None, cpu=None):
        started.set()
        while not stop.wait(0.01):
            pass
        raise Stopped("stopped while waiting for companion")

    monkeypatch.setattr(runner, "fly_sitl", fly_sitl)

    def kill_soon() -> None:
        if started.wait(10.0):  # never a stray signal into a later test of this process
            time.sleep(0.05)
            signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)

    threading.Thread(target=kill_soon, daemon=True).start()
    assert cli.main(["run", "paper-z-step", "--path", "sitl", "--jobs", "1"]) == 143
    assert "every process of every run was stopped" in capsys.readouterr().err


def test_sigterm_stops_a_full_stack_sweep_with_its_flight_and_mission_exits_143(monkeypatch, capsys, tmp_path):
    from mission import sitl

    flights: list[str] = []
    started = threading.Event()

    def fly_sitl(scenario, controller, run_dir, on_group=None, stop=None, profile=None, cpu=None):
        flights.append(run_dir.name)
        started.set()
        assert stop is not None  # the sweep hands its stop to the flight, which stops its processes
        while not stop.wait(0.01):
            pass
        raise Stopped("stopped while waiting for companion")

    monkeypatch.setattr(sitl, "fly_sitl", fly_sitl)

    def kill_soon() -> None:
        started.wait(10.0)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)

    handler_before = signal.getsignal(signal.SIGTERM)
    threading.Thread(target=kill_soon, daemon=True).start()
    code = cli.main(["sweep", "paper-z-step", "--draws", "3", "--path", "sitl", "--controller", "itsmc3",
                     "--out", str(tmp_path / "sweep")])
    assert code == 143
    assert flights == ["draw-0-itsmc3"]  # no draw starts after the signal
    assert "sweep stopped" in capsys.readouterr().err
    assert not (tmp_path / "sweep" / "sweep.json").exists()
    assert signal.getsignal(signal.SIGTERM) == handler_before  # the sweep's handler is gone again


PARENT = r'''
import sys, time
from pathlib import Path
from mission.processes import ProcessGroup
run_dir = Path(sys.argv[1])
group = ProcessGroup(run_dir)
child = group.start("plant", [sys.executable, "-c", "import time; time.sleep(120)"])
(run_dir / "child.pid").write_text(str(child.popen.pid))
time.sleep(120)
'''


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_runner_killed_outright_leaves_no_child_behind(tmp_path):
    import subprocess

    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(tmp_path)])
    try:
        pid_file = tmp_path / "child.pid"
        wait_until(lambda: pid_file.exists() and pid_file.read_text() != "", 30.0, "the child to start")
        child = int(pid_file.read_text())
        assert _alive(child)
        parent.kill()  # SIGKILL: the runner cannot stop anything itself
        parent.wait(10)
        wait_until(lambda: not _alive(child), timeout_s=10.0, what="the orphaned child to be stopped")
    finally:
        parent.kill()
        parent.wait(10)
