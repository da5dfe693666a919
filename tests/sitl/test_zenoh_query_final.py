"""A get on a queryable of this stack ends as soon as it is answered, not at its timeout.

Zenoh sends a query's final reply when the query object is dropped; a serving loop that keeps the
last query in its loop variable leaves every get waiting for its whole timeout. A subscriber that
asks for the companion's event history before taking live samples then sat that long with the live
samples queued (the dashboard answered snapshots with "no step samples yet" meanwhile)."""

from __future__ import annotations

import subprocess
import time

import pytest

from companion import telemetry as tm
from mavwire import schema
from mavwire import zenoh_session as zs
from tests.sitl.test_zenoh_flight import MISSION, ROOT, free_port, procs, tcp, zenoh_args

__all__ = ["procs"]

pytestmark = pytest.mark.sitl

GET_TIMEOUT_S = 30.0


def test_the_event_history_get_ends_when_answered(closing):
    port = free_port()
    tel = closing(tm.ZenohTelemetry(1, listen=[tcp(port)]))
    session = closing(zs.open_session(zs.session_config([tcp(port)], [])))
    tel.event("mission_start", 1000, scenario="s", controller="c", warmup_s=0.0, duration_s=1.0)
    deadline = time.monotonic() + 20
    got: list[bytes] = []
    while not got:  # until the link is up and the event is in the history
        assert time.monotonic() < deadline, "no reply from the event history"
        for i in range(2):  # the second get too: the first query is not what ends it
            t0 = time.monotonic()
            replies = list(session.get(schema.event_key(1), timeout=GET_TIMEOUT_S))
            took = time.monotonic() - t0
            assert took < GET_TIMEOUT_S / 3, f"get {i} took {took:.1f} s of its {GET_TIMEOUT_S:g} s timeout"
            got = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
        time.sleep(0.1)
    assert b'"mission_start"' in got[0]


def test_a_snapshot_refused_by_the_dashboard_comes_back_at_once(procs, tmp_path):
    dash_zenoh = free_port()
    dash = procs(MISSION + ["dashboard", "--port", str(free_port()), "--web-port", str(free_port())]
                 + zenoh_args(listen=[tcp(dash_zenoh)]), "dashboard")
    dash.wait_line(r"^PNG snapshots", 60)
    t0 = time.monotonic()
    snap = subprocess.run(MISSION + ["snapshot", "--out", str(tmp_path / "s.png"), "--timeout", str(GET_TIMEOUT_S)]
                          + zenoh_args([tcp(dash_zenoh)]), cwd=ROOT, capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert snap.returncode == 2
    assert "no step samples from uav/1 yet" in snap.stderr and "Timeout" not in snap.stderr, snap.stderr
    assert took < GET_TIMEOUT_S / 2, f"the refusal took {took:.1f} s"
