"""The HEARTBEAT-silence rule runs on the autopilot's clock as well as the wall clock.

A simulator in lockstep on a loaded machine can run at a tenth of real time: its 1 Hz
HEARTBEAT then comes 10 s of wall time apart while its ATTITUDE stream goes on, and the
companion used to give up on a healthy autopilot ("HEARTBEAT lost ... although other
messages still arrive"). The autopilot is declared silent once both clocks agree, or on the
wall clock alone when no ATTITUDE stamps tell its time.
"""

from __future__ import annotations

import os
from collections import deque

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.session import AutopilotLost, Session, SessionTimeouts  # noqa: E402

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


class QueueLink:
    """A link whose datagrams are queued by the test."""

    datagram = True

    def __init__(self) -> None:
        self.inbox: deque[bytes] = deque()

    def send(self, data: bytes) -> bool:
        return True

    def recv(self, timeout_s: float) -> bytes | None:
        return self.inbox.popleft() if self.inbox else None


def heartbeat() -> bytes:
    return MAV.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 29, 50593792,
                                mavlink.MAV_STATE_STANDBY).pack(MAV)


def attitude(t_ms: int) -> bytes:
    return MAV.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(MAV)


def session(wall: list[float]) -> tuple[Session, QueueLink]:
    link = QueueLink()
    s = Session(link, autopilot="px4", timeouts=SessionTimeouts(heartbeat_silence_s=10.0),  # type: ignore[arg-type]
                clock=lambda: wall[0])
    link.inbox.append(heartbeat())
    s.pump(0.0)
    assert s.target == (1, 1)
    return s, link


def fly(s: Session, link: QueueLink, wall: list[float], seconds: float, speed: float, t0_ms: int) -> int:
    """``seconds`` of wall time in 4 ms steps, an ATTITUDE each, the autopilot at ``speed`` x real time."""
    t_ms = float(t0_ms)
    for _ in range(round(seconds / 0.004)):
        wall[0] += 0.004
        t_ms += 4.0 * speed
        link.inbox.append(attitude(int(t_ms)))
        s.pump(0.0)
    return int(t_ms)


def test_a_slow_simulator_is_not_lost_between_two_of_its_heartbeats():
    wall = [0.0]
    s, link = session(wall)
    t_ms = fly(s, link, wall, 15.0, 0.1, 1000)  # 15 s of wall time, 1.5 s of the autopilot's
    assert s._boot_ms == t_ms  # every ATTITUDE taken, no AutopilotLost
    link.inbox.append(heartbeat())
    s.pump(0.0)
    t_ms = fly(s, link, wall, 40.0, 0.1, t_ms)  # 4 s of its time more since its HEARTBEAT: still fine
    with pytest.raises(AutopilotLost, match="HEARTBEAT lost"):
        fly(s, link, wall, 70.0, 0.1, t_ms)  # past 10 s of its own time without one


def test_an_autopilot_streaming_without_heartbeat_on_its_own_clock_is_lost():
    wall = [0.0]
    s, link = session(wall)
    with pytest.raises(AutopilotLost, match="HEARTBEAT lost: none for 1[01]"):
        fly(s, link, wall, 12.0, 1.0, 1000)


def test_without_attitude_stamps_the_wall_clock_decides():
    wall = [0.0]
    s, link = session(wall)
    with pytest.raises(AutopilotLost, match="HEARTBEAT lost"):
        for _ in range(3000):  # other messages, no ATTITUDE: 12 s
            wall[0] += 0.004
            link.inbox.append(MAV.extended_sys_state_encode(0, 1).pack(MAV))
            s.pump(0.0)
