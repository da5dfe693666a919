"""The processes of one full-stack run: started, watched, always stopped (runtime).

Each child runs in its own session (process group) with stdout and stderr in a
log file, so a run can be stopped as a whole and a failure reported with the
process's name, exit code and the last lines of its log. The stack's own programs
(``python -m sitl_plant``, ``companion``, ``mission``) are forked from
:mod:`mission.forkserver`, which has them imported, instead of starting a new
interpreter each (``MISSION_FORKSERVER=0``: they are not). A runner killed outright
(SIGKILL, a Dask worker torn down) leaves no plant or companion behind: on Linux a
child started here gets SIGTERM when the thread that started it dies
(``PR_SET_PDEATHSIG``), a forked one when the forkserver dies, which stops its
children when this process's end of its pipe closes; the companion still lands
on that SIGTERM.

Stopping order: children started with ``stop_first`` (the companion, which lands
the vehicle on SIGTERM and needs the plant meanwhile) are stopped first, each
given its own ``stop_grace_s`` to finish; then the others, last started first.
Each child gets one SIGTERM however many callers stop the group (a second one
would make the companion stop commanding at once); :meth:`ProcessGroup.hurry`
sends the second one on purpose.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mission import forkserver

log = logging.getLogger(__name__)

def _parent_death_hook() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child get SIGTERM when its parent dies (Linux), else None."""
    prctl = forkserver.prctl()
    if prctl is None:
        return None
    parent = os.getpid()

    def hook() -> None:  # in the child, between fork and exec: nothing that could take a lock
        prctl(forkserver.PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before the hook ran
            os._exit(1)

    return hook


class Stopped(RuntimeError):
    """The run was asked to stop (a signal, or another run failed); ``signum`` is the signal (0: none)."""

    def __init__(self, message: str, signum: int = 0) -> None:
        super().__init__(message)
        self.signum = signum


class ProcessFailed(RuntimeError):
    """A child process exited with an error (or did not do what was awaited in time)."""

    def __init__(self, name: str, returncode: int | None, log_tail: str, reason: str = "") -> None:
        self.name = name
        self.returncode = returncode
        self.log_tail = log_tail
        self.what = reason or (f"exited with code {returncode}" if returncode is not None else "did not finish")
        """What happened, without the name and the log (``exited with code 1``)."""
        super().__init__(f"{name} {self.what}; last lines of its log:\n{log_tail}")

    def with_note(self, note: str) -> ProcessFailed:
        """The same failure with ``note`` added to what happened (the log once, at the end)."""
        return ProcessFailed(self.name, self.returncode, self.log_tail, f"{self.what}; {note}")


@dataclass
class Child:
    name: str
    popen: subprocess.Popen | forkserver.ForkedProcess
    log_path: Path
    expect_exit: bool
    stop_first: bool = False
    stop_grace_s: float | None = None
    """SIGTERM to SIGKILL [s] for this child (None: the group's)."""
    terminated: bool = False
    """Whether it was sent SIGTERM already."""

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
        self._lock = threading.Lock()

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, name: str, argv: Sequence[str], expect_exit: bool = False,
              env: Mapping[str, str] | None = None, stop_first: bool = False,
              stop_grace_s: float | None = None) -> Child:
        """Start ``argv`` as ``name``; ``expect_exit``: it ends by itself (and must end with 0);
        ``stop_first`` and ``stop_grace_s``: see the module doc."""
        path = self.run_dir / f"{name}.log"
        argv = list(argv)
        popen: subprocess.Popen | forkserver.ForkedProcess
        if (env is None and len(argv) > 2 and argv[:2] == [sys.executable, "-m"] and argv[2] in forkserver.PROGRAMS
                and forkserver.enabled()):
            popen = forkserver.default().start(argv[2], argv[3:], path, session=True)
        else:
            with open(path, "w", encoding="utf-8") as out:
                popen = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True, env=None if env is None else {**os.environ, **env},
                                         preexec_fn=_parent_death_hook())
        child = Child(name, popen, path, expect_exit, stop_first, stop_grace_s)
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
        """SIGTERM ``name``'s process group (once), SIGKILL it after its ``stop_grace_s`` or
        ``grace_s``; returns its exit code."""
        c = self.children[name]
        p = c.popen
        grace_s = c.stop_grace_s if c.stop_grace_s is not None else grace_s
        if p.poll() is None:
            with self._lock:
                send, c.terminated = not c.terminated, True
            if send:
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
        """Stop every child: the ``stop_first`` ones, then the others, last started first."""
        names = list(reversed(list(self.children)))
        for name in [n for n in names if self.children[n].stop_first] + [n for n in names
                                                                           if not self.children[n].stop_first]:
            self.stop(name, grace_s)

    def hurry(self) -> None:
        """A second SIGTERM to the ``stop_first`` children already told to stop (the companion then
        stops commanding at once instead of landing)."""
        for c in list(self.children.values()):
            if c.stop_first and c.terminated and c.popen.poll() is None:
                try:
                    os.killpg(c.popen.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
