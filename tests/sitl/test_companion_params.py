"""Every parameter the companion changes on the autopilot is set back, whatever ends the flight."""

from __future__ import annotations

import pytest

from tests.sitl.fake_autopilot import AP_GUIDED_NOGPS, AP_LAND, AP_STABILIZE, wait_until

pytestmark = pytest.mark.sitl

THRUST_AS_THRUST = 8


def in_flight(fake, n: int = 20):
    """Predicate: ``n`` setpoints with thrust arrived in GUIDED_NOGPS, armed."""
    return lambda: fake.armed and sum(sp.custom_mode == AP_GUIDED_NOGPS and sp.thrust > 0.0
                                      for sp in fake.setpoints) >= n


def start(fake_autopilot, mission_file, companion, duration_s: float = 5.0):
    fake = fake_autopilot("ardupilot")
    fake.params["GUID_OPTIONS"] = 1
    flight = companion(mission_file(duration_s), fake)
    wait_until(in_flight(fake), what="the mission to start")
    assert fake.params["GUID_OPTIONS"] == 1 | THRUST_AS_THRUST, "bit 3 is set for the flight"
    return fake, flight


def test_guid_options_restored_after_a_completed_flight(fake_autopilot, mission_file, companion):
    fake, flight = start(fake_autopilot, mission_file, companion, duration_s=0.3)
    report = flight.result()
    assert report.params_not_restored == ""
    assert fake.params["GUID_OPTIONS"] == 1
    assert fake.mode_history[-1][1] == AP_LAND and not fake.armed


def test_guid_options_restored_after_sigint_lands(fake_autopilot, mission_file, companion):
    fake, flight = start(fake_autopilot, mission_file, companion)
    flight.stop.request("SIGINT", 2)
    err = flight.aborted()
    assert err.reason == "interrupted by SIGINT; landed" and err.landed
    assert fake.params["GUID_OPTIONS"] == 1


def test_guid_options_restored_after_a_second_signal_stops_at_once(fake_autopilot, mission_file, companion):
    fake, flight = start(fake_autopilot, mission_file, companion)
    flight.stop.request("SIGTERM", 15)
    flight.stop.request("SIGTERM", 15)
    flight.aborted()
    assert fake.params["GUID_OPTIONS"] == 1


def test_guid_options_restored_when_the_pilot_takes_over(fake_autopilot, mission_file, companion):
    fake, flight = start(fake_autopilot, mission_file, companion)
    fake.set_mode_by_itself(AP_STABILIZE)
    err = flight.aborted()
    assert err.reason.startswith("autopilot left GUIDED_NOGPS for STABILIZE") and not err.landed
    assert fake.params["GUID_OPTIONS"] == 1


def test_a_restore_that_fails_is_named_in_the_abort_reason(fake_autopilot, mission_file, companion, caplog):
    fake, flight = start(fake_autopilot, mission_file, companion)
    fake.bad.heartbeat = False
    fake.params.pop("GUID_OPTIONS")  # the fake no longer answers for it
    err = flight.aborted()  # HEARTBEAT lost (or, on a loaded machine, the state first)
    assert err.reason.endswith("; parameter(s) not restored: GUID_OPTIONS (still 9.0, was 1)")
    assert any(r.levelname == "ERROR" and "could not restore GUID_OPTIONS" in r.getMessage() for r in caplog.records)
