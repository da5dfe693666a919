"""Fixtures of the conformance suite: one probe of the autopilot per session, its answers asked once."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from importlib import resources
from typing import Any

import pytest

from mavtest.conformance.plugin import CLOCK
from sitl_plant.probe import Probe, ProbeError, mavlink
from sitl_plant.signing import SigningError, load_key


class Autopilot:
    """The autopilot under test, behind :class:`~sitl_plant.probe.Probe`: each section of the probe is
    asked at most once, when a test first needs it, and its answers are kept for the others."""

    def __init__(self, probe: Probe, allow_motion: bool) -> None:
        self.probe = probe
        self.allow_motion = allow_motion
        self._answers: dict[str, Any] = {}
        self.first_heartbeat = probe.connect()
        rates = self.answer("default_rates", probe.default_rates)
        self.baseline = {name: {k for k in r if "@" not in k} for name, r in rates.items()}
        self.answer("heartbeat", lambda: probe.heartbeats(rates))

    @property
    def family(self) -> str:
        """``px4``, ``ardupilot`` or ``other`` (from HEARTBEAT.autopilot)."""
        if self.probe.ardupilot:
            return "ardupilot"
        return "px4" if self.probe.autopilot == mavlink.MAV_AUTOPILOT_PX4 else "other"

    def answer(self, section: str, ask: Callable[[], Any]) -> Any:
        """``section``'s answers, asked with ``ask()`` the first time (a question that raised raises again)."""
        if section not in self._answers:
            try:
                self._answers[section] = ask()
            except Exception as exc:  # kept, so every test of the section reports the same cause
                self._answers[section] = exc
        got = self._answers[section]
        if isinstance(got, Exception):
            raise got
        return got

    # The probe's sections, by name.
    def default_rates(self) -> dict[str, dict[str, float]]:
        return self.answer("default_rates", self.probe.default_rates)

    def heartbeat(self) -> dict[str, Any]:
        return self._answers["heartbeat"]

    def requests(self) -> dict[str, Any]:
        return self.answer("requests", lambda: self.probe.requests(self.baseline))

    def params(self) -> dict[str, Any]:
        return self.answer("params", self.probe.params)

    def ground(self) -> dict[str, Any]:
        self.need("px4")
        self.need_motion()
        return self.answer("ground", self.probe.ground)

    def flight(self) -> dict[str, Any]:
        self.need("px4")
        self.need_motion()
        self.ground()  # the recorded order: the ground sequence leaves the vehicle in Hold, disarmed
        return self.answer("flight", self.probe.flight)

    def guided_nogps(self) -> dict[str, Any]:
        self.need("ardupilot")
        self.need_motion()
        return self.answer("guided_nogps", self.probe.guided_nogps)

    def signing(self) -> dict[str, Any]:
        if self.probe.signing_key is None:
            pytest.skip("no --signing-key given")
        return self.answer("signing", self.probe.signing)

    def need(self, *families: str) -> None:
        """Skip unless the autopilot is of one of ``families``."""
        if self.family not in families:
            pytest.skip(f"asked of {' and '.join(families)} autopilots only (this one: {self.family})")

    def need_motion(self) -> None:
        """Skip unless ``--allow-motion`` was given (the test arms the vehicle)."""
        if not self.allow_motion:
            pytest.skip("arms the vehicle: needs --allow-motion")


@pytest.fixture(scope="session")
def autopilot(pytestconfig: pytest.Config) -> Iterator[Autopilot]:
    """The autopilot named by ``--autopilot`` (and ``--gcs``), connected: its first HEARTBEAT heard."""
    endpoint = pytestconfig.getoption("--autopilot")
    if not endpoint:
        pytest.fail("the conformance suite needs --autopilot ENDPOINT (e.g. udpin:127.0.0.1:14540)", pytrace=False)
    key_file = pytestconfig.getoption("--signing-key")
    try:
        key = load_key(key_file) if key_file else None
        probe = Probe(endpoint, pytestconfig.getoption("--gcs"), pytestconfig.getoption("--time-scale"),
                      pytestconfig.getoption("--heartbeat-timeout"), signing_key=key)
    except (ValueError, OSError, SigningError) as exc:
        pytest.fail(f"cannot open the autopilot's link: {exc}", pytrace=False)
    wall0 = time.monotonic()
    try:
        try:
            ap = Autopilot(probe, pytestconfig.getoption("--allow-motion"))
        except ProbeError as exc:
            pytest.fail(str(exc), pytrace=False)
        yield ap
    finally:
        pytestconfig.stash[CLOCK] = (probe.now_s(), time.monotonic() - wall0)
        probe.close()


@pytest.fixture(scope="session")
def px4_reference() -> dict[str, Any]:
    """The recorded PX4's probe (PX4-Autopilot main of mid 2025, SITL with SIH)."""
    text = resources.files("mavtest.conformance").joinpath("px4-sih-probe.json").read_text(encoding="utf-8")
    return json.loads(text)
