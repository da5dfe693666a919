"""The forkserver starts the stack's programs as a new interpreter would: the same output, exit
codes and streams, its own session, an environment never older than the caller's, and nothing
left running when it ends."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mission import forkserver

pytestmark = [pytest.mark.sitl,
              pytest.mark.skipif(not forkserver.available(), reason="needs pidfds (Linux 5.3+)")]


@pytest.fixture
def server():
    s = forkserver.Forkserver()
    yield s
    s.close()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("program, argv", [("mission", ["run", "/nonexistent.toml"]),
                                           ("companion", ["--connect", "udpin:127.0.0.1:1"]),
                                           ("sitl_plant", ["--help"])])
def test_a_forked_program_writes_and_exits_as_a_new_interpreter_does(server, tmp_path, program, argv):
    new = subprocess.run([sys.executable, "-m", program, *argv], capture_output=True, text=True, timeout=60)
    out, err = tmp_path / "out", tmp_path / "err"
    forked = server.start(program, argv, out, err)
    assert forked.wait(timeout=60) == new.returncode
    assert forked.poll() == new.returncode and forked.returncode == new.returncode
    assert (out.read_text(), err.read_text()) == (new.stdout, new.stderr)
    assert new.stdout or new.stderr  # each of them says something


def test_stdout_and_stderr_share_one_file_and_a_session_of_its_own(server, tmp_path, monkeypatch):
    server.start("sitl_plant", ["--help"], None).wait(timeout=60)  # the server starts here
    monkeypatch.chdir(tmp_path)
    log = Path("log")  # relative to the caller's working directory of now
    p = server.start("sitl_plant", ["--mavlink", "udpout:127.0.0.1:9", "--clock", "realtime"], log, session=True)
    try:
        assert os.getpgid(p.pid) == p.pid and os.getsid(p.pid) == p.pid
        assert os.readlink(f"/proc/{p.pid}/cwd") == str(tmp_path)
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(timeout=0.3)
        os.killpg(p.pid, signal.SIGTERM)
        assert p.wait(timeout=30) == 0  # the plant's clean stop on SIGTERM
    finally:
        p.kill()
    assert "plant up" in log.read_text() and "plant stopped" in log.read_text()


def test_a_changed_environment_gets_a_new_server_and_the_old_one_keeps_its_children(server, tmp_path, monkeypatch):
    first = server.start("sitl_plant", ["--help"], None)
    assert first.wait(timeout=60) == 0
    pid = server.server_pid()
    running = server.start("sitl_plant", ["--mavlink", "udpout:127.0.0.1:9", "--clock", "realtime"], tmp_path / "log")
    assert server.server_pid() == pid  # the same environment: the same server
    monkeypatch.setenv("PYTEST_CURRENT_TEST", "another test")
    assert server.server_pid() == pid  # what pytest changes at every test is no other environment
    monkeypatch.setenv("MISSION_FORKSERVER_TEST", "1")
    assert server.server_pid() is None
    third = server.start("sitl_plant", ["--help"], tmp_path / "out")
    assert third.wait(timeout=60) == 0
    new = server.server_pid()
    assert new != pid and alive(pid)
    with open(f"/proc/{new}/environ", "rb") as f:
        assert b"MISSION_FORKSERVER_TEST=1" in f.read().split(b"\0")
    assert running.poll() is None  # the first server's child runs on
    running.terminate()
    assert running.wait(timeout=30) == 0
    monkeypatch.setenv("MISSION_FORKSERVER_TEST", "2")
    server.start("sitl_plant", ["--help"], None).wait(timeout=60)
    assert not alive(pid) and not alive(new)  # servers without children end when another starts


def test_closing_the_server_stops_what_it_still_runs(tmp_path):
    s = forkserver.Forkserver()
    p = s.start("sitl_plant", ["--mavlink", "udpout:127.0.0.1:9", "--clock", "realtime"], tmp_path / "log")
    fd = os.pidfd_open(p.pid)
    try:
        assert select.select([fd], [], [], 0.3)[0] == []  # running
        s.close()
        assert select.select([fd], [], [], 30.0)[0] == [fd]  # stopped with the server
    finally:
        os.close(fd)
    assert "plant stopped" in (tmp_path / "log").read_text()


def test_only_the_stacks_programs_and_the_switch_off(server, monkeypatch):
    with pytest.raises(ValueError, match="not 'python'"):
        server.start("python", ["-c", "pass"], None)
    monkeypatch.setenv("MISSION_FORKSERVER", "0")
    assert not forkserver.enabled()
    monkeypatch.setenv("MISSION_FORKSERVER", "1")
    assert forkserver.enabled()
