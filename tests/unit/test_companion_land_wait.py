"""The landing wait runs on the autopilot's clock as well as the wall clock (capped).

A simulator in lockstep, or one slowed by a loaded machine, runs slower than real time; a vehicle
told to land while drifting fast takes about a minute of its own time to brake, fly back and
descend. The wait ends only once ``land_timeout_s`` has passed on both clocks (the autopilot's
from its ATTITUDE stamps), or after ``land_wall_cap_s`` of wall time.
"""

from __future__ import annotations

import pytest

from companion.session import LANDED_ON_GROUND, Session, SessionError, SessionTimeouts

LANDED_IN_AIR = 2


class NullLink:
    datagram = True

    def send(self, data: bytes) -> bool:
        return True

    def recv(self, timeout_s: float) -> None:
        return None


def session_landing_after(autopilot_s: float, speed: float, timeouts: SessionTimeouts) -> Session:
    """A session whose vehicle lands ``autopilot_s`` [s] of autopilot time from now, the autopilot
    running at ``speed`` times real time (each 50 ms pump advances both clocks)."""
    wall = [0.0]
    s = Session(NullLink(), autopilot="px4", timeouts=timeouts, clock=lambda: wall[0])  # type: ignore[arg-type]
    s.armed, s.landed_state, s._boot_ms = True, LANDED_IN_AIR, 10_000
    land_at_ms = s._boot_ms + 1000.0 * autopilot_s

    def pump(timeout_s: float) -> None:
        wall[0] += 0.05
        s._boot_ms += round(50 * speed)
        if s._boot_ms >= land_at_ms:
            s.landed_state, s.armed = LANDED_ON_GROUND, False

    s.pump = pump  # type: ignore[method-assign]
    return s


def test_a_slow_autopilot_gets_its_own_land_timeout():
    t = SessionTimeouts(land_timeout_s=60.0, land_wall_cap_s=600.0)
    s = session_landing_after(50.0, 0.2, t)  # 50 s of its time: 250 s of wall time
    s.wait_landed_and_disarmed()
    assert s.landed_state == LANDED_ON_GROUND and not s.armed


def test_the_wall_cap_still_ends_the_wait():
    t = SessionTimeouts(land_timeout_s=60.0, land_wall_cap_s=100.0)
    s = session_landing_after(50.0, 0.2, t)
    with pytest.raises(SessionError, match="landing not confirmed within 60 s"):
        s.wait_landed_and_disarmed()


def test_a_vehicle_that_never_lands_at_real_time_is_reported_after_the_timeout():
    t = SessionTimeouts(land_timeout_s=60.0, land_wall_cap_s=600.0)
    s = session_landing_after(1e9, 1.0, t)
    with pytest.raises(SessionError, match="landing not confirmed"):
        s.wait_landed_and_disarmed()
