"""The stack's programs started by forking one process that has them imported (runtime).

Starting ``python -m sitl_plant`` costs about a CPU second before its first HEARTBEAT (numpy,
numba and its cached kernels); the companion, ``mission analyze`` and ``mission record`` a few
tenths each. A full-stack run starts all four, ``mission paper`` twenty runs, the test suite
hundreds. :class:`Forkserver` starts :func:`serve` in a new interpreter once, on first use,
which imports every program and loads the plant's kernels, then forks one process per request.
The child runs its program as ``python -m PROGRAM ARGS`` does (``runpy``, as ``-m`` does) and
exits as the interpreter would (non-daemon threads joined, ``atexit`` functions run, streams
flushed). Nothing of one child is reused by the next: the server never runs a program itself.

The same as a new interpreter: the server is started with the client's environment, and each
child gets the client's environment and working directory of the moment it is asked for. When
the client's environment has changed since the server started (a test setting a variable), the
next child comes from a new server, so that nothing imported under other settings is inherited;
only the variables of :data:`VOLATILE` may differ (pytest names the running test in one). Each
child gets SIGTERM when the server dies (``PR_SET_PDEATHSIG``) and is, on request, the leader of
a session of its own (as ``start_new_session``). The server stops (SIGTERM) its children still
running and exits when its client's end of the pipe closes, however the client ended.

:class:`ForkedProcess` offers the part of ``subprocess.Popen`` the runner and the test kit use
(``pid``, ``returncode``, ``args``, ``poll``, ``wait``, ``send_signal``, ``terminate``,
``kill``); it learns of the exit through a pidfd (Linux 5.3+) and asks the server, its parent,
for the exit status.

Protocol on the server's stdin and stdout, one JSON object a line: ``{"start": PROGRAM,
"argv": [...], "out": PATH | null, "err": PATH | null, "session": BOOL, "env": {...},
"cwd": PATH}`` -> ``{"pid": N}`` (``out`` null: stdout to /dev/null; ``err`` null: stderr to
stdout's file); ``{"reap": N}`` -> ``{"returncode": RC}`` (the process must have exited).

``MISSION_FORKSERVER=0`` in the environment turns it off (:func:`enabled`): every program is
then started in a new interpreter, as before.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

PROGRAMS = ("sitl_plant", "companion", "mission")
"""The programs a server can start (``python -m`` names)."""

PRELOAD = ("sitl_plant.cli", "sitl_plant.telemetry", "companion.cli", "companion.telemetry",
           "mission.cli", "mission.analyze", "mission.record")
"""What the server imports before its first fork: each program's entry point and what it
imports when it starts (the modules it imports lazily included)."""

PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal a process gets when its parent (the thread that forked it) dies."""

VOLATILE = frozenset({"PYTEST_CURRENT_TEST"})
"""Environment variables that change all the time in a client and that no program reads at import:
a server started with other values of them still serves (its children get the client's values)."""

_SERVE = "import sys; from mission.forkserver import serve; sys.exit(serve())"


def available() -> bool:
    """Whether programs can be forked here (a pidfd per process: Linux 5.3+, Python 3.9+)."""
    return hasattr(os, "pidfd_open") and sys.platform.startswith("linux")


def enabled() -> bool:
    """Whether programs are forked (:func:`available`, and not turned off by ``MISSION_FORKSERVER=0``)."""
    return available() and os.environ.get("MISSION_FORKSERVER", "1") != "0"


def _stable(env: Mapping[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k not in VOLATILE}


class _Server:
    """One forking interpreter, started with the environment ``env``, and its pipe (thread-safe)."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = _stable(env)
        """``env`` without the :data:`VOLATILE` variables."""
        self._proc = subprocess.Popen([sys.executable, "-c", _SERVE], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      text=True, bufsize=1, env=env)
        self.pid = self._proc.pid
        self.live: set[int] = set()
        """Children started and not reaped yet."""
        self._lock = threading.Lock()

    def alive(self) -> bool:
        return self._proc.poll() is None

    def ask(self, request: dict) -> dict:
        proc = self._proc
        assert proc.stdin is not None and proc.stdout is not None  # opened as pipes
        with self._lock:
            try:
                proc.stdin.write(json.dumps(request) + "\n")
                proc.stdin.flush()
            except (BrokenPipeError, ValueError):  # it died, or was closed: no answer, below
                pass
            try:
                line = proc.stdout.readline()
            except ValueError:  # closed
                line = ""
        if not line:
            raise RuntimeError("the forkserver exited")
        answer = json.loads(line)
        if "error" in answer:
            raise RuntimeError(f"the forkserver: {answer['error']}")
        return answer

    def start(self, request: dict) -> int:
        pid = self.ask(request)["pid"]
        self.live.add(pid)
        return pid

    def reap(self, pid: int) -> int:
        """The exit code of child ``pid`` (which has exited), as ``Popen.returncode`` gives it."""
        code = self.ask({"reap": pid})["returncode"]
        self.live.discard(pid)
        return code

    def close(self) -> None:
        """End of input: the server stops its children still running, then exits."""
        proc = self._proc
        assert proc.stdin is not None and proc.stdout is not None  # opened as pipes
        with self._lock:
            try:
                proc.stdin.close()
            except BrokenPipeError:
                pass
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()


class Forkserver:
    """Forks the stack's programs from a server started on first use with the caller's
    environment (thread-safe). When the environment has changed, the next start gets a new
    server; an old one lives on while it has children that have not been reaped, and
    :meth:`close` ends every server and every child they still run."""

    def __init__(self) -> None:
        self._servers: list[_Server] = []
        self._lock = threading.Lock()

    def _serving(self, env: dict[str, str]) -> _Server | None:
        """The live server started with ``env`` (without the volatile variables), if any (lock held)."""
        return next((s for s in self._servers if s.env == env and s.alive()), None)

    def _server(self) -> _Server:
        with self._lock:
            found = self._serving(_stable(os.environ))
            if found is not None:
                return found
            idle = [s for s in self._servers if not s.live]
            self._servers = [s for s in self._servers if s.live]
            for s in idle:
                s.close()
            s = _Server(dict(os.environ))
            self._servers.append(s)
            return s

    def prepare(self) -> None:
        """Start the server for the environment of now, if there is none, without waiting for it:
        it imports the programs while the caller does something else."""
        self._server()

    def start(self, program: str, argv: Sequence[str], out: Path | None, err: Path | None = None,
              session: bool = False) -> ForkedProcess:
        """``python -m program argv`` forked: stdout to the file ``out`` (None: /dev/null), stderr
        to ``err`` (None: with stdout); ``session``: in a session (and process group) of its own."""
        if program not in PROGRAMS:
            raise ValueError(f"the forkserver starts {', '.join(PROGRAMS)}, not {program!r}")
        server = self._server()
        pid = server.start({"start": program, "argv": list(argv), "out": None if out is None else str(out),
                            "err": None if err is None else str(err), "session": session,
                            "env": dict(os.environ), "cwd": os.getcwd()})
        return ForkedProcess(server, pid, [sys.executable, "-m", program, *argv])

    def server_pid(self) -> int | None:
        """The pid of the server the next start would use if the environment stays as it is now (None: none yet)."""
        with self._lock:
            found = self._serving(_stable(os.environ))
        return found.pid if found is not None else None

    def close(self) -> None:
        """End every server; each stops the children it still runs first."""
        with self._lock:
            servers, self._servers = self._servers, []
        for s in servers:
            s.close()


class ForkedProcess:
    """A program forked by a :class:`Forkserver`, with ``subprocess.Popen``'s ``pid``,
    ``returncode``, ``args``, ``poll``, ``wait``, ``send_signal``, ``terminate`` and ``kill``."""

    def __init__(self, server: _Server, pid: int, args: list[str]) -> None:
        self._server = server
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self._pidfd = os.pidfd_open(pid)
        self._reap_lock = threading.Lock()

    def _exited(self, timeout: float) -> bool:
        ready, _, _ = select.select([self._pidfd], [], [], max(timeout, 0.0))
        return bool(ready)

    def poll(self) -> int | None:
        """The exit code if it has exited, else None."""
        if self.returncode is None and self._exited(0.0):
            self._reap()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit (``subprocess.TimeoutExpired`` after ``timeout`` s); the exit code."""
        if self.returncode is None:
            limit = 1e9 if timeout is None else timeout
            if not self._exited(limit):
                raise subprocess.TimeoutExpired(self.args, limit)
            self._reap()
        assert self.returncode is not None  # reaped
        return self.returncode

    def _reap(self) -> None:
        with self._reap_lock:
            if self.returncode is None:
                self.returncode = self._server.reap(self.pid)
                os.close(self._pidfd)

    def send_signal(self, sig: int) -> None:
        """Signal ``sig`` to the process (nothing once it has been reaped)."""
        with self._reap_lock:
            if self.returncode is None:
                signal.pidfd_send_signal(self._pidfd, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


_default: Forkserver | None = None
_default_lock = threading.Lock()


def default() -> Forkserver:
    """This process's forkserver (one, shared by every thread; it ends when this process does)."""
    global _default
    with _default_lock:
        if _default is None:
            _default = Forkserver()
        return _default


def prctl() -> Callable[..., int] | None:
    """libc's prctl(2) (Linux), else None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


# --- the server ------------------------------------------------------------------------------
def _child(server: int, request: dict, ready: int) -> None:
    """In the forked child: become ``python -m PROGRAM ARGV`` and never return. Writes to the
    pipe ``ready`` once it is in its session, in its working directory, with its death signal set
    (the server answers then)."""
    code = 1
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        if request.get("session"):
            os.setsid()
        set_option = prctl()
        if set_option is not None:
            set_option(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != server:  # the server died before the hook was set
            os._exit(1)
        os.environ.clear()
        os.environ.update(request["env"])
        os.chdir(request["cwd"])
        os.write(ready, b"1")
        os.close(ready)
        null = os.open(os.devnull, os.O_RDWR)
        out = os.open(request["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if request["out"] else null
        err = os.open(request["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if request["err"] else out
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(err, 2)
        for fd in {null, out, err}:
            os.close(fd)
        # The standard streams a new interpreter opens on these descriptors.
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 (the process ends with os._exit)
        sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", closefd=False, buffering=1, errors="backslashreplace")  # noqa: SIM115
        code = _run(request["start"], request["argv"])
    except BaseException:  # noqa: BLE001 - the child reports and exits whatever happens
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _run(program: str, argv: list[str]) -> int:
    """Run ``program`` as ``python -m`` does, then what the interpreter does at its end (wait for
    the non-daemon threads, run the ``atexit`` functions); its exit code."""
    import atexit
    import runpy
    import traceback

    sys.argv = [program, *argv]  # runpy puts the module's path first, as -m does
    code = 0
    try:
        runpy.run_module(program, run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:  # sys.exit("message"): printed, exit code 1
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001 - an uncaught exception: reported, exit code 1
        traceback.print_exc()
        code = 1
    main = threading.main_thread()
    for t in threading.enumerate():
        if t is not main and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    return code


def serve() -> int:
    """The server's loop: requests from stdin until its end, answers on stdout."""
    import importlib

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the client stops the children, not the terminal
    for name in PRELOAD:
        importlib.import_module(name)
    from companion import tick
    from sitl_plant import kernel

    kernel.warm_up()
    tick.warm_up()
    me = os.getpid()
    children: set[int] = set()
    for line in sys.stdin:
        try:
            request = json.loads(line)
            if "start" in request:
                ready_r, ready_w = os.pipe()
                pid = os.fork()
                if pid == 0:
                    os.close(ready_r)
                    _child(me, request, ready_w)
                os.close(ready_w)
                os.read(ready_r, 1)  # set up (or dead: end of file)
                os.close(ready_r)
                children.add(pid)
                answer: dict[str, object] = {"pid": pid}
            elif "reap" in request:
                pid = int(request["reap"])
                _, status = os.waitpid(pid, 0)
                children.discard(pid)
                answer = {"returncode": os.waitstatus_to_exitcode(status)}
            else:
                answer = {"error": f"unknown request {request!r}"}
        except (ValueError, KeyError, TypeError, OSError) as exc:
            answer = {"error": str(exc)}
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()
    for pid in children:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    for pid in children:
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass
    return 0
