"""Plants forked from one process that has ``sitl_plant`` imported and its kernels compiled.

Starting ``python -m sitl_plant`` costs about a CPU second before the first HEARTBEAT
(numba's import and its cached kernels); a test suite starts dozens. :class:`Zygote`
runs :func:`serve` in a new interpreter once, which imports the plant and then forks a fresh
plant process per request, each with its own command line, stderr file and state, so
nothing of one plant is reused by the next. :class:`ForkedPlant` offers the part of
``subprocess.Popen`` a :class:`~mavtest.plant.PlantProcess` uses; it learns of the exit
through a pidfd (Linux 5.3+) and asks the zygote, the parent, for the exit status.

Protocol on the zygote's stdin/stdout, one JSON object a line: ``{"start": [argv...],
"stderr": PATH}`` -> ``{"pid": N}``; ``{"reap": N}`` -> ``{"returncode": RC}`` (the
process must have exited). End of input: the zygote stops its plants still running and exits.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

_SERVE = "import sys; from mavtest.zygote import serve; sys.exit(serve())"


class Zygote:
    """The forking process, started on first use (thread-safe); ``close`` ends it."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()

    @staticmethod
    def available() -> bool:
        """Whether plants can be forked here (a pidfd per process: Linux 5.3+, Python 3.9+)."""
        return hasattr(os, "pidfd_open") and sys.platform.startswith("linux")

    def _ask(self, request: dict) -> dict:
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                self._proc = subprocess.Popen([sys.executable, "-c", _SERVE], stdin=subprocess.PIPE,
                                              stdout=subprocess.PIPE, text=True, bufsize=1)
            assert self._proc.stdin is not None and self._proc.stdout is not None  # opened as pipes
            self._proc.stdin.write(json.dumps(request) + "\n")
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError("the plant zygote exited")
        answer = json.loads(line)
        if "error" in answer:
            raise RuntimeError(f"the plant zygote: {answer['error']}")
        return answer

    def start(self, argv: Sequence[str], stderr: Path) -> ForkedPlant:
        """A plant process running ``sitl-plant argv``, its stderr to the file ``stderr``."""
        pid = self._ask({"start": list(argv), "stderr": str(stderr)})["pid"]
        return ForkedPlant(self, pid, list(argv))

    def reap(self, pid: int) -> int:
        return self._ask({"reap": pid})["returncode"]

    def close(self) -> None:
        with self._lock:
            if self._proc is not None:
                assert self._proc.stdin is not None and self._proc.stdout is not None  # opened as pipes
                self._proc.stdin.close()
                try:
                    self._proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
                    self._proc.wait()
                self._proc.stdout.close()
                self._proc = None


class ForkedPlant:
    """A plant forked by a :class:`Zygote`: ``poll``, ``wait``, ``terminate``, ``kill``,
    ``send_signal``, ``pid`` and ``returncode`` as ``subprocess.Popen`` has them."""

    def __init__(self, zygote: Zygote, pid: int, args: list[str]) -> None:
        self._zygote = zygote
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self._pidfd = os.pidfd_open(pid)

    def _exited(self, timeout: float) -> bool:
        ready, _, _ = select.select([self._pidfd], [], [], max(timeout, 0.0))
        return bool(ready)

    def poll(self) -> int | None:
        if self.returncode is None and self._exited(0.0):
            self._reap()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            limit = 1e9 if timeout is None else timeout
            if not self._exited(limit):
                raise subprocess.TimeoutExpired(self.args, limit)
            self._reap()
        assert self.returncode is not None  # reaped
        return self.returncode

    def _reap(self) -> None:
        self.returncode = self._zygote.reap(self.pid)
        os.close(self._pidfd)

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            signal.pidfd_send_signal(self._pidfd, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _child(argv: list[str], stderr: str) -> None:
    """In the forked child: become ``sitl-plant argv`` and never return."""
    code = 1
    try:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_RDWR)
        err = os.open(stderr, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(null, 0)
        os.dup2(null, 1)
        os.dup2(err, 2)
        os.close(null)
        os.close(err)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 (the process ends with os._exit)
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False, buffering=1)  # noqa: SIM115
        sys.argv = ["sitl-plant", *argv]
        from sitl_plant.cli import main

        code = main(argv)
    except SystemExit as exc:  # argparse's errors and --help
        code = exc.code if isinstance(exc.code, int) else 2
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def serve() -> int:
    """The zygote's loop, reading requests from stdin until its end."""
    import sitl_plant.cli  # noqa: F401 (imported once, for every child)
    from sitl_plant import kernel

    kernel.warm_up()
    children: set[int] = set()
    for line in sys.stdin:
        try:
            request = json.loads(line)
            if "start" in request:
                pid = os.fork()
                if pid == 0:
                    _child(request["start"], request["stderr"])
                children.add(pid)
                answer: dict[str, object] = {"pid": pid}
            elif "reap" in request:
                pid = int(request["reap"])
                _, status = os.waitpid(pid, 0)
                children.discard(pid)
                answer = {"returncode": os.waitstatus_to_exitcode(status)}
            else:
                answer = {"error": f"unknown request {request!r}"}
        except (ValueError, KeyError, OSError) as exc:
            answer = {"error": str(exc)}
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()
    for pid in children:
        try:
            os.kill(pid, signal.SIGTERM)
            os.waitpid(pid, 0)
        except (ProcessLookupError, ChildProcessError):
            pass
    return 0

