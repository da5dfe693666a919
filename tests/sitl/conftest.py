"""Fixtures of the companion's loopback tests: a fake autopilot, short missions, and a
companion flying in a background thread (so that the test can act during the flight)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from companion.errors import FlightAborted
from companion.loop import CompanionConfig, FlightReport, StopRequest, fly
from companion.mission_file import Mission, load
from companion.session import SessionTimeouts
from tests.sitl.fake_autopilot import FakeAutopilot

FAST = SessionTimeouts(heartbeat_wait_s=3.0, heartbeat_loss_s=0.8, heartbeat_silence_s=2.0, ack_timeout_s=0.3, command_attempts=3,
                       param_timeout_s=0.2, param_attempts=3, mode_confirm_s=1.0, arm_retry_s=5.0,
                       arm_retry_interval_s=0.1, land_timeout_s=5.0, disarm_wait_s=0.5)
"""Session timeouts short enough for tests, long enough for a loaded machine."""


class RecordingSink:
    """A telemetry sink that keeps what it is given."""

    def __init__(self) -> None:
        self.steps: list[dict[str, Any]] = []
        self.events: list[tuple[str, int, str, dict[str, Any]]] = []

    def step(self, sample: dict[str, Any]) -> None:
        self.steps.append(sample)

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None:
        self.events.append((kind, t_boot_ms, detail, fields))

    def close(self) -> None:
        return None

    def kinds(self) -> list[str]:
        return [e[0] for e in self.events]


class CompanionThread:
    """``companion.loop.fly`` in a daemon thread; :meth:`result` joins it."""

    def __init__(self, mission: Mission, config: CompanionConfig, sink: RecordingSink) -> None:
        self.sink = sink
        self.stop = StopRequest()
        self.report: FlightReport | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(mission, config), daemon=True)
        self._thread.start()

    def _run(self, mission: Mission, config: CompanionConfig) -> None:
        try:
            self.report = fly(mission, config, self.sink, self.stop)
        except BaseException as exc:  # handed to the test thread
            self.error = exc

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def result(self, timeout_s: float = 15.0) -> FlightReport:
        """The report of a completed flight; re-raises the flight's error."""
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.stop.request("test timeout")
            self.stop.request("test timeout")
            self._thread.join(5.0)
            raise AssertionError(f"the companion did not finish within {timeout_s} s")
        if self.error is not None:
            raise self.error
        assert self.report is not None
        return self.report

    def aborted(self, timeout_s: float = 15.0) -> FlightAborted:
        """The FlightAborted the flight ended with (AssertionError if it completed)."""
        try:
            self.result(timeout_s)
        except FlightAborted as exc:
            return exc
        raise AssertionError("the flight completed but was expected to abort")


@pytest.fixture
def fake_autopilot() -> Iterator[Callable[..., FakeAutopilot]]:
    """A factory of fake autopilots, all closed at the end of the test."""
    made: list[FakeAutopilot] = []

    def make(*args: Any, **kwargs: Any) -> FakeAutopilot:
        f = FakeAutopilot(*args, **kwargs)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


@pytest.fixture
def mission_file(tmp_path: Path) -> Callable[..., Mission]:
    """A factory of short altitude-step missions (``duration_s`` of flight)."""

    def make(duration_s: float = 0.3, warmup_s: float = 0.0, extra: str = "") -> Mission:
        path = tmp_path / f"m{len(list(tmp_path.iterdir()))}.toml"
        path.write_text(f'name = "short"\n[timing]\nwarmup_s = {warmup_s}\nduration_s = {duration_s}\n{extra}\n'
                        '[reference]\nz = [{ kind = "step", at_s = 0.0, value = 1.0 }]\n', encoding="utf-8")
        return load(path)

    return make


@pytest.fixture
def companion() -> Iterator[Callable[..., CompanionThread]]:
    """Start a companion flight in a thread: ``companion(mission, fake, **config_fields)``."""
    started: list[CompanionThread] = []

    def start(mission: Mission, fake: FakeAutopilot, sink: RecordingSink | None = None,
              **fields: Any) -> CompanionThread:
        config = replace(CompanionConfig(endpoint=fake.companion_endpoint, timeouts=FAST, stale_timeout_s=0.5),
                         **fields)
        t = CompanionThread(mission, config, sink or RecordingSink())
        started.append(t)
        return t

    yield start
    for t in started:
        if t.running:
            t.stop.request("test end")
            t.stop.request("test end")
            t._thread.join(5.0)


@pytest.fixture
def closing() -> Iterator[Callable[[Any], Any]]:
    """``closing(x)`` returns ``x`` and closes it when the test ends, passed or failed, last first.

    For Zenoh publishers and sessions: one left open when the interpreter exits keeps a thread
    inside Zenoh, and the process aborts at exit (``FATAL: exception not rethrown``).
    """
    opened: list[Any] = []

    def register(thing: Any) -> Any:
        opened.append(thing)
        return thing

    yield register
    for thing in reversed(opened):
        thing.close()
