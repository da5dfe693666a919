"""The second-controller check: ATTITUDE_TARGET against the setpoints this companion sent.

A report is matched with the setpoints that answered states up to SETPOINT_MATCH_WINDOW_S of
the autopilot's time before its stamp, and with the newest one from before that window: when
the companion stalls for longer (a loaded machine, an autopilot simulated faster than real
time), that one is still in force while the later ones are on their way.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from companion.autopilots import PX4
from companion.session import SETPOINT_MATCH_WINDOW_S, SETPOINT_MISMATCHES, SecondController, Session


class NullLink:
    """A link that sends nowhere and receives nothing."""

    datagram = True

    def send(self, data: bytes) -> bool:
        return True

    def recv(self, timeout_s: float) -> None:
        return None


def session_with(sent: list[tuple[int, tuple[float, float, float, float]]]) -> Session:
    s = Session(NullLink(), autopilot="px4")  # type: ignore[arg-type]
    s.check_setpoints = True
    s.guard_mode = PX4.control_mode
    for boot_ms, values in sent:
        s.send_setpoint(b"", values, boot_ms)
    return s


def report(boot_ms: int, values: tuple[float, float, float, float]) -> SimpleNamespace:
    return SimpleNamespace(time_boot_ms=boot_ms, body_roll_rate=values[0], body_pitch_rate=values[1],
                           body_yaw_rate=values[2], thrust=values[3])


OLD = (0.1, -0.2, 0.05, 0.4)
window_ms = int(SETPOINT_MATCH_WINDOW_S * 1000)


def test_after_a_stall_the_setpoint_still_in_force_from_before_the_window_matches():
    # Sent for 1000 ms, then nothing until the stall ends; the backlog's answers go out at once.
    s = session_with([(1000, OLD)] + [(1000 + window_ms + 4 * k, (0.0, 0.0, 0.0, 0.3 + 1e-3 * k)) for k in range(1, 40)])
    for k in range(SETPOINT_MISMATCHES + 2):
        s._check_attitude_target(report(1000 + window_ms + 40 + 4 * k, OLD))  # still OLD in force
    assert s._mismatches == 0


def test_a_setpoint_nobody_here_sent_is_still_another_controllers():
    s = session_with([(1000, OLD)] + [(1000 + window_ms + 4 * k, (0.0, 0.0, 0.0, 0.3)) for k in range(1, 40)])
    foreign = (0.5, 0.5, 0.5, 0.9)
    with pytest.raises(SecondController, match="another controller"):
        for k in range(SETPOINT_MISMATCHES):
            s._check_attitude_target(report(1000 + window_ms + 40 + 4 * k, foreign))


def test_only_the_newest_setpoint_before_the_window_counts():
    older = (0.3, 0.3, 0.3, 0.6)
    s = session_with([(500, older), (1000, OLD)] + [(1000 + window_ms + 4 * k, (0.0, 0.0, 0.0, 0.3)) for k in range(1, 40)])
    with pytest.raises(SecondController):
        for k in range(SETPOINT_MISMATCHES):
            s._check_attitude_target(report(1000 + window_ms + 40 + 4 * k, older))


def test_reports_of_an_autopilot_whose_clock_went_back_are_no_sign_of_another_controller():
    # A restart: ATTITUDE went back from 2504 ms to 4 ms once (the restart is confirmed at the
    # second); the restarted autopilot reports its own reset setpoint meanwhile.
    s = session_with([(2500 + 4 * k, OLD) for k in range(2)] + [(4, OLD)])
    s._check_boot_time(2504)
    s._check_boot_time(4)
    for k in range(SETPOINT_MISMATCHES + 2):
        s._check_attitude_target(report(8 + 20 * k, (0.0, 0.0, 0.0, 0.72)))
    assert s._mismatches == 0
