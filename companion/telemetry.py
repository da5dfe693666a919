"""Telemetry the companion streams over Zenoh: keys, schemas, publisher.

This module owns every key the companion publishes. Keys live under
``uav/<sysid>/companion/``; every value is a JSON object (Zenoh encoding
``application/json``), readable by a subscriber in any language.

``uav/<sysid>/companion/step``  one per control step::

    {"seq": 0, "t_boot_ms": 12345, "t_mission_s": 0.004, "phase": "mission",
     "state": {"x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
               "p_rad_s", "q_rad_s", "r_rad_s"},                  (paper frame: z up, FLU)
     "ref": {"z": [x, x_dot, x_ddot], "roll": [...], "pitch": [...], "yaw": [...]},
     "channels": {"z": {"e", "s", "s_dot", "xi", "omega", "u", "u_unsat"}, "roll": {...},
                  "pitch": {...}, "yaw": {...}},
     "u": [U1_n, U2_n_m, U3_n_m, U4_n_m],                        (after saturation, paper frame)
     "setpoint": {"time_boot_ms", "type_mask", "thrust", "rates_frd_rad_s": [p, q, r]},
     "timing": {"dt_s", "latency_us"}}

``uav/<sysid>/companion/event``  mode changes, arming, failsafe, saturation, stale
state, mission start and end::

    {"seq": 3, "t_boot_ms": 12000, "kind": "mission_start", "detail": "...", ...}

``mission_start`` events also carry ``scenario``, ``controller``, ``warmup_s``,
``duration_s`` and ``control_rate_hz`` so that a subscriber can compute the run's
metrics from telemetry alone.
"""

from __future__ import annotations

from typing import Any, Protocol


def step_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/step"


def event_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/event"


class TelemetrySink(Protocol):
    """Where the control loop hands its samples. Must never block the caller."""

    def step(self, sample: dict[str, Any]) -> None: ...

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None: ...

    def close(self) -> None: ...


class NullTelemetry:
    """A sink that drops everything (telemetry off)."""

    def step(self, sample: dict[str, Any]) -> None:
        return None

    def event(self, kind: str, t_boot_ms: int, detail: str = "", **fields: Any) -> None:
        return None

    def close(self) -> None:
        return None
