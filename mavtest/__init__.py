"""Protocol-level test kit: a pytest plugin for sitl-plant and a conformance suite for any MAVLink autopilot.

Installing the package registers the plugin (entry point ``pytest11: mavtest``); its
fixtures are ``sitl_plant``, ``sitl_plant_factory``, ``mavlink``, ``mavsdk_system`` and
``zenoh_telemetry`` (:mod:`mavtest.plugin`); the conformance suite is
:mod:`mavtest.conformance`. Faults: :mod:`mavtest.faults`; assertions:
:mod:`mavtest.assertions`. The names below load on first use, so that a pytest run that
uses none of them does not pay for pymavlink's import.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "assert_altitude_held": "assertions", "assert_failsafe": "assertions", "assert_landed_and_disarmed": "assertions",
    "assert_mode": "assertions", "assert_setpoints_fresh": "assertions", "faults": None,
    "MavClient": "link", "free_udp_port": "link", "mavlink": "link", "px4_mode": "link",
    "PlantProcess": "plant", "plant_args": "plant", "LinkTap": "tap",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'mavtest' has no attribute {name!r}")
    module = _WHERE[name]
    if module is None:
        return importlib.import_module(f"mavtest.{name}")
    return getattr(importlib.import_module(f"mavtest.{module}"), name)
