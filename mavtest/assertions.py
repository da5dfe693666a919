"""Assertions in the vehicle's terms, timed on the plant's simulated clock.

Each watches one link of ours (a :class:`~mavtest.link.MavClient`: the lockstep API client,
whose ticks are answered meanwhile, or a GCS client) until what it asserts holds or the
given span of simulated time has passed, and then raises AssertionError saying what was
seen. They return the simulated time [s] at which the assertion held.
"""

from __future__ import annotations

from typing import Any

from mavtest.link import MavClient, mavlink
from mavtest.tap import LinkTap

ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
CRITICAL = mavlink.MAV_STATE_CRITICAL


def assert_mode(link: MavClient, mode: str, within_s: float) -> float:
    """The vehicle's HEARTBEAT reports PX4 mode ``mode`` (e.g. ``"AUTO_LAND"``, ``"POSCTL"``,
    :data:`mavtest.link.PX4_MODES`) within ``within_s`` [simulated s]."""
    try:
        link.until(lambda m: m.get_type() == "HEARTBEAT" and link.mode == mode, within_s)
    except AssertionError as exc:
        raise AssertionError(f"mode did not become {mode} within {within_s} s: it is {link.mode} "
                             f"({exc})") from None
    return link.sim_ms / 1000.0


def _failsafe_news(m: Any) -> bool:
    if m.get_type() == "HEARTBEAT":
        return m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1 and m.system_status == CRITICAL
    return (m.get_type() == "STATUSTEXT" and m.severity <= mavlink.MAV_SEVERITY_CRITICAL
            and "failsafe" in m.text.lower())


def assert_failsafe(link: MavClient, within_s: float) -> float:
    """A failsafe comes within ``within_s`` [simulated s]: a HEARTBEAT with system_status
    MAV_STATE_CRITICAL, as PX4 reports while a failsafe holds, or PX4's "Failsafe activated"
    STATUSTEXT (sent at once, to links that heard a GCS; HEARTBEAT comes at 1 Hz)."""
    try:
        link.until(_failsafe_news, within_s)
    except AssertionError as exc:
        hb = link.last.get("HEARTBEAT")
        raise AssertionError(f"no failsafe within {within_s} s: system_status "
                             f"{None if hb is None else hb.system_status}, mode {link.mode} ({exc})") from None
    return link.sim_ms / 1000.0


def _landed(link: MavClient) -> bool:
    ess = link.last.get("EXTENDED_SYS_STATE")
    return not link.armed and "HEARTBEAT" in link.last and ess is not None and ess.landed_state == ON_GROUND


def assert_landed_and_disarmed(link: MavClient, within_s: float) -> float:
    """Within ``within_s`` [simulated s] the newest EXTENDED_SYS_STATE says on the ground and the
    newest HEARTBEAT disarmed (both at once)."""
    try:
        link.until(lambda m: m.get_type() in ("HEARTBEAT", "EXTENDED_SYS_STATE") and _landed(link), within_s)
    except AssertionError as exc:
        ess = link.last.get("EXTENDED_SYS_STATE")
        raise AssertionError(f"not landed and disarmed within {within_s} s: armed {link.armed}, landed_state "
                             f"{None if ess is None else ess.landed_state}, mode {link.mode} ({exc})") from None
    return link.sim_ms / 1000.0


def assert_altitude_held(link: MavClient, alt_m: float, tol_m: float, window_s: float) -> tuple[float, float]:
    """Every LOCAL_POSITION_NED of the next ``window_s`` [simulated s] puts the vehicle at
    ``alt_m`` [m up] within ``tol_m`` [m]; returns the lowest and highest altitude seen [m]."""
    if tol_m < 0 or window_s <= 0:
        raise ValueError(f"tol_m must be >= 0 and window_s > 0, got {tol_m}, {window_s}")
    start_ms = link.sim_ms
    alts: list[tuple[int, float]] = []

    def sample(m: Any) -> bool:
        if m.get_type() != "LOCAL_POSITION_NED":
            return False
        alts.append((m.time_boot_ms, -m.z))
        return m.time_boot_ms - start_ms >= window_s * 1000.0

    link.until(sample, window_s + 1.0)
    bad = [(t, a) for t, a in alts if abs(a - alt_m) > tol_m]
    if bad:
        t, a = max(bad, key=lambda ta: abs(ta[1] - alt_m))
        raise AssertionError(f"altitude left {alt_m} +- {tol_m} m in {len(bad)} of {len(alts)} samples; "
                             f"worst {a:.3f} m at t={t / 1e3:.3f} s")
    return min(a for _, a in alts), max(a for _, a in alts)


def assert_setpoints_fresh(tap: LinkTap, max_age_s: float, since_s: float = 0.0,
                           until_s: float | None = None) -> float:
    """At every tick the plant sent on the tapped link between ``since_s`` and ``until_s``
    [simulated s; None: the newest], the newest SET_ATTITUDE_TARGET that had reached it was
    stamped no more than ``max_age_s`` [s] before that tick. Returns the largest age seen [s]."""
    if not max_age_s >= 0.0:
        raise ValueError(f"max_age_s must be >= 0 s, got {max_age_s}")
    ticks, setpoints = tap.timeline()
    end = until_s * 1000.0 if until_s is not None else float("inf")
    worst, worst_at = 0.0, None
    sp = iter(setpoints)
    newest = -1
    pending = next(sp, None)
    checked = 0
    for order, t_ms in ticks:
        while pending is not None and pending[0] < order:
            newest = max(newest, pending[1])
            pending = next(sp, None)
        if not since_s * 1000.0 <= t_ms <= end:
            continue
        checked += 1
        age = (t_ms - newest) / 1000.0 if newest >= 0 else float("inf")
        if age > worst:
            worst, worst_at = age, t_ms
    if checked == 0:
        raise AssertionError(f"no tick on the tapped link between {since_s} s and {until_s} s")
    if worst > max_age_s:
        assert worst_at is not None  # worst > max_age_s >= 0: a tick's age set both
        raise AssertionError(f"a setpoint {worst:.3f} s old at t={worst_at / 1e3:.3f} s (allowed {max_age_s} s)")
    return worst
