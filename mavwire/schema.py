"""The telemetry key space and the values' schemas: one written definition (no I/O).

Every value is one JSON object (Zenoh encoding ``application/json``, UTF-8),
readable by a subscriber in any language; floats are written with Python's
shortest round-trip repr, so a reader gets back exactly the value that was sent.
JSON has no NaN or infinity: a non-finite float is sent as ``null``. The
publishers (``companion.telemetry``, ``sitl_plant.telemetry``) and the subscribers
(``mission``) build from the names here, and a test checks the README's key table
against :data:`KEYS` and the schemas.

Keys
----

=====================================  ===========================================
``uav/<sysid>/companion/step``         one per control step (publisher: companion)
``uav/<sysid>/companion/event``        events (companion); also a queryable that
                                       answers with the recent events (history)
``uav/<sysid>/plant/truth``            the plant's true state, one per control tick
                                       (``sitl-plant --zenoh-truth``)
``uav/<sysid>/analysis/metrics``       live metrics, about 1 Hz (``mission analyze``)
``uav/<sysid>/dashboard/snapshot``     queryable: a PNG of the dashboard's plots
                                       (``mission dashboard``; encoding image/png)
=====================================  ===========================================

``uav/<sysid>/companion/step``, one per control step::

    {"seq": 0, "t_boot_ms": 12345, "t_mission_s": 0.004, "phase": "mission",
     "state": {"x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad",
               "p_rad_s", "q_rad_s", "r_rad_s"},                  (paper frame: z up, FLU)
     "ref": {"z": [x, x_dot, x_ddot], "roll": [...], "pitch": [...], "yaw": [...]},
     "channels": {"z": {"e", "s", "s_dot", "xi", "omega", "u", "u_unsat"}, "roll": {...},
                  "pitch": {...}, "yaw": {...}},
     "u": [U1_n, U2_n_m, U3_n_m, U4_n_m],                        (after saturation, paper frame)
     "setpoint": {"time_boot_ms", "type_mask", "thrust", "rates_frd_rad_s": [p, q, r]},
     "timing": {"dt_s", "latency_us"}}

``seq`` counts the companion's control steps: 0 for the first sample it streams,
+1 per step, so a subscriber finds lost samples as missing numbers.
``t_boot_ms`` is the plant's time_boot_ms of the state the step computed from (the
clock shared with ``plant/truth``); ``t_mission_s`` is mission time [s] (``null``
before the mission starts); ``phase`` is the loop's phase name. Names in braces are
numbers: ``state`` in m, m/s, rad, rad/s; ``ref`` holds each channel's reference
and its first two derivatives; ``channels`` the controller's internals (error
``e = x - x_ref``, sliding variable ``s`` and ``s_dot``, the third-order variable
``xi``, the integral state ``omega``, the command ``u`` and ``u_unsat`` before
saturation, in N or N m); ``setpoint`` the SET_ATTITUDE_TARGET sent (``null`` when
none was sent that step; ``thrust`` normalised 0..1, rates FRD rad/s); ``timing``
the step's dt [s] and its state-to-setpoint latency [us].

``uav/<sysid>/companion/event``: mode changes, arming, failsafe, saturation, stale
state, mission start and end::

    {"seq": 3, "t_boot_ms": 12000, "kind": "mission_start", "detail": "...",
     "last_step_seq": 2999, ...}

Events have their own ``seq`` (0, 1, 2, ... per companion process).
``last_step_seq`` is the ``seq`` of the last step sample handed to the publisher
before the event (``null`` if none yet), so a subscriber can tell which step
samples precede an event and, on ``mission_end``, which is the last one to expect.
``mission_start`` events also carry ``scenario``, ``controller``, ``warmup_s``,
``duration_s`` and ``control_rate_hz`` so that a subscriber can compute the run's
metrics from telemetry alone, and ``liftoff_s`` (arm ACK to lift-off, s of
time_boot_ms) and ``liftoff_by`` (``landed_state`` or ``climb``); ``mission_end``
events carry ``steps`` (controller steps), ``ticks`` (mission ticks), ``replaced``
(replaced ticks by reason: ``stale``, ``nonfinite_state``, ``nonfinite_command``,
``frozen``, ``gap``: ticks missing from a gap in the ATTITUDE stamps longer than the stale
time) and ``replaced_share`` (replaced / ticks); the measured window is mission time
[warmup_s, warmup_s + duration_s), and the event's ``t_boot_ms`` is the plant time
at which mission time is 0. A Zenoh ``get`` on the event key returns the
last :data:`EVENT_HISTORY` events (one reply each, consolidation NONE), so a
subscriber that starts late still learns the run's window.

``uav/<sysid>/plant/truth``: one JSON object per control tick (Zenoh encoding
``application/json``; floats in shortest round-trip form, non-finite ones as
``null``), in the paper's frame (world z up, body FLU)::

    {"seq": 0, "t_boot_ms": 12345,
     "position_m": [x, y, z], "velocity_m_s": [vx, vy, vz],
     "euler_rad": [roll, pitch, yaw], "rates_rad_s": [p, q, r],
     "rotors_rad_s": [w1, w2, w3, w4], "rotor_energy_j": 347.6,
     "wind": [ax, ay, az, alpha_roll, alpha_pitch, alpha_yaw],
     "armed": true, "mode": "OFFBOARD"}

``seq`` counts the truth samples this publisher sent (0, 1, 2, ...); ``t_boot_ms``
is the plant's time_boot_ms, the clock the companion's step samples carry, so a
subscriber aligns the two by it. ``rotor_energy_j`` is the cumulative mechanical
energy the rotors delivered since the plant started [J]; ``wind`` the disturbance
accelerations being applied: world x, y, z [m/s^2] then body roll, pitch, yaw
[rad/s^2] (zeros while the air is calm); ``mode`` the emulated autopilot's mode name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

COMPANION_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the companion's session listens by default (loopback)."""
PLANT_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where the plant's truth publisher listens by default (loopback)."""
DASHBOARD_ENDPOINT = "tcp/127.0.0.1:7449"
"""Where ``mission dashboard`` listens by default, so ``mission snapshot`` finds it."""
SUBSCRIBER_LISTEN = "tcp/127.0.0.1:0"
"""Default listen endpoint of the other subscribers: an ephemeral loopback port."""

EVENT_HISTORY = 256
"""How many recent events the companion keeps for late subscribers."""


def step_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/step"


def event_key(sysid: int) -> str:
    return f"uav/{sysid}/companion/event"


def truth_key(sysid: int) -> str:
    return f"uav/{sysid}/plant/truth"


def metrics_key(sysid: int) -> str:
    return f"uav/{sysid}/analysis/metrics"


def snapshot_key(sysid: int) -> str:
    return f"uav/{sysid}/dashboard/snapshot"


def monitor_key(role: str, zid: str) -> str:
    """Liveliness token a subscriber process declares once its subscriptions are in place."""
    return f"uav/monitor/{role}/{zid}"


def parse_key(key: str) -> tuple[int, str] | None:
    """``"uav/1/companion/step"`` -> ``(1, "companion/step")``; None for any other key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "uav" or not parts[1].isdigit():
        return None
    topic = f"{parts[2]}/{parts[3]}"
    return (int(parts[1]), topic) if topic in TOPICS else None


# JSON Schemas (draft 2020-12) of the values, for MCAP and Foxglove channels.
_NUM = {"type": ["number", "null"]}
_INT = {"type": ["integer", "null"]}


def _obj(names: Sequence[str], item: dict[str, Any] = _NUM) -> dict[str, Any]:
    return {"type": "object", "properties": {n: item for n in names}}


def _vec(n: int) -> dict[str, Any]:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n}


_CHANNEL_NAMES = ("z", "roll", "pitch", "yaw")
STATE_FIELDS = ("x_m", "y_m", "z_m", "vz_m_s", "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s")
CHANNEL_FIELDS = ("e", "s", "s_dot", "xi", "omega", "u", "u_unsat")

STEP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "companion.step",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        "t_mission_s": _NUM,
        "phase": {"type": "string"},
        "state": _obj(STATE_FIELDS),
        "ref": _obj(_CHANNEL_NAMES, _vec(3)),
        "channels": _obj(_CHANNEL_NAMES, _obj(CHANNEL_FIELDS)),
        "u": _vec(4),
        "setpoint": {"type": ["object", "null"], "properties": {
            "time_boot_ms": {"type": "integer"}, "type_mask": {"type": "integer"}, "thrust": _NUM,
            "rates_frd_rad_s": _vec(3)}},
        "timing": _obj(("dt_s", "latency_us")),
    },
    "required": ["seq", "t_boot_ms"],
}

EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "companion.event",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        "kind": {"type": "string"},
        "detail": {"type": "string"},
        "last_step_seq": _INT,
        "scenario": {"type": "string"},
        "controller": {"type": "string"},
        "warmup_s": {"type": "number"},
        "duration_s": {"type": "number"},
        "control_rate_hz": {"type": "number"},
        "liftoff_s": {"type": ["number", "null"]},
        "liftoff_by": {"type": "string"},
        "steps": {"type": "integer"},
        "ticks": {"type": "integer"},
        "replaced": {"type": "object", "additionalProperties": {"type": "integer"}},
        "replaced_share": {"type": "number"},
    },
    "required": ["seq", "t_boot_ms", "kind"],
}

TRUTH_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "plant.truth",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_boot_ms": {"type": "integer"},
        **{name: {"type": "array", "items": {"type": ["number", "null"]}, "minItems": n, "maxItems": n}
           for name, n in (("position_m", 3), ("velocity_m_s", 3), ("euler_rad", 3), ("rates_rad_s", 3),
                           ("rotors_rad_s", 4), ("wind", 6))},
        "rotor_energy_j": {"type": ["number", "null"]},
        "armed": {"type": "boolean"},
        "mode": {"type": "string"},
    },
    "required": ["t_boot_ms"],
}
"""The truth sample as a JSON Schema (draft 2020-12), for MCAP and Foxglove channels."""

METRICS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "analysis.metrics",
    "type": "object",
    "properties": {"sysid": {"type": "integer"}, "final": {"type": "boolean"},
                   "reason": {"type": ["string", "null"]}, "metrics_estimate": {"type": ["object", "null"]},
                   "metrics_truth": {"type": ["object", "null"]},
                   "runs": {"type": "array"},
                   "samples": {"type": "object"}, "gaps": {"type": "object"}, "refused": {"type": "object"},
                   "other_sysid": {"type": "integer"}},
}
"""The live metrics document (outline) as a JSON Schema, for MCAP and Foxglove channels."""

TOPIC_SCHEMAS: dict[str, dict[str, Any]] = {
    "companion/step": STEP_SCHEMA,
    "companion/event": EVENT_SCHEMA,
    "plant/truth": TRUTH_SCHEMA,
    "analysis/metrics": METRICS_SCHEMA,
}
"""The JSON Schema of the values of each data topic (key minus ``uav/<sysid>/``)."""

TOPICS = tuple(TOPIC_SCHEMAS)
"""The data topics (key minus ``uav/<sysid>/``) published under ``uav/**``."""


@dataclass(frozen=True)
class KeyInfo:
    """One key of the key space, as the README's key table lists it."""

    pattern: str
    """The key with ``<sysid>`` where the system id goes."""
    schema: dict[str, Any] | None
    """The JSON Schema of its values (None: not JSON, the snapshot's PNG)."""


KEYS = tuple(KeyInfo(f"uav/<sysid>/{topic}", sch) for topic, sch in TOPIC_SCHEMAS.items()) + (
    KeyInfo("uav/<sysid>/dashboard/snapshot", None),)
"""Every key under ``uav/<sysid>/``, in the order of the table in the module doc and the README."""
