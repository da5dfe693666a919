"""The processes of one full-stack run: started, watched, always stopped (runtime).

Each child runs in its own session (process group) with stdout and stderr in a
log file, so a run can be stopped as a whole and a failure reported with the
process's name, exit code and the last lines of its log.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)


class Stopped(RuntimeError):
    """The run was asked to stop (a signal, or another run failed)."""


class ProcessFailed(RuntimeError):
    """A child process exited with an error (or did not do what was awaited in time)."""

    def __init__(self, name: str, returncode: int | None, log_tail: str, reason: str = "") -> None:
        self.name = name
        self.returncode = returncode
        self.log_tail = log_tail
        what = reason or (f"exited with code {returncode}" if returncode is not None else "did not finish")
        super().__init__(f"{name} {what}; last lines of its log:\n{log_tail}")


@dataclass
class Child:
    name: str
    popen: subprocess.Popen
    log_path: Path
    expect_exit: bool

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:])


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 free at this moment (UDP by default, ``socket.SOCK_STREAM`` for TCP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ProcessGroup:
    """Children of one run; use as a context manager so they are stopped whatever happens."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.children: dict[str, Child] = {}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, name: str, argv: Sequence[str], expect_exit: bool = False,
              env: Mapping[str, str] | None = None) -> Child:
        """Start ``argv`` as ``name``; ``expect_exit``: it ends by itself (and must end with 0)."""
        path = self.run_dir / f"{name}.log"
        with open(path, "w", encoding="utf-8") as out:
            popen = subprocess.Popen(list(argv), stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env=None if env is None else {**os.environ, **env})
        child = Child(name, popen, path, expect_exit)
        self.children[name] = child
        log.debug("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return child

    def check(self) -> None:
        """Raise :class:`ProcessFailed` if any child has exited with an error, or exited when it should not."""
        for c in self.children.values():
            rc = c.popen.poll()
            if rc is not None and (rc != 0 or not c.expect_exit):
                raise ProcessFailed(c.name, rc, c.tail(), "" if rc != 0 else "exited unexpectedly")

    def wait_for_log(self, name: str, text: str, timeout_s: float) -> None:
        """Wait until ``text`` appears in ``name``'s log, watching every child meanwhile."""
        c = self.children[name]
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.check()
            try:
                if text in c.log_path.read_text(encoding="utf-8", errors="replace"):
                    return
            except OSError:
                pass
            time.sleep(0.02)
        raise ProcessFailed(name, c.popen.poll(), c.tail(), f"did not report {text!r} within {timeout_s:g} s")

    def wait(self, name: str, timeout_s: float, stop: threading.Event | None = None) -> int:
        """Wait for ``name`` to exit (watching the others); its exit code must be 0.

        Raises :class:`Stopped` as soon as ``stop`` is set.
        """
        c = self.children[name]
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if stop is not None and stop.is_set():
                raise Stopped(f"stopped while waiting for {name}")
            rc = c.popen.poll()
            if rc is not None:
                if rc != 0:
                    raise ProcessFailed(name, rc, c.tail())
                return rc
            for other in self.children.values():
                orc = other.popen.poll()
                if other is not c and orc is not None and (orc != 0 or not other.expect_exit):
                    raise ProcessFailed(other.name, orc, other.tail(), "" if orc != 0 else "exited unexpectedly")
            time.sleep(0.02)
        raise ProcessFailed(name, None, c.tail(), f"did not finish within {timeout_s:g} s")

    def stop(self, name: str, grace_s: float = 5.0) -> int | None:
        """SIGTERM ``name``'s process group, SIGKILL it after ``grace_s``; returns its exit code."""
        c = self.children[name]
        p = c.popen
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM for %.0f s; killing it", name, grace_s)
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        return p.returncode

    def stop_all(self, grace_s: float = 5.0) -> None:
        for name in reversed(list(self.children)):
            self.stop(name, grace_s)
