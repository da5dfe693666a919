"""Protocol-level tests of onboard software against ``sitl-plant``: a pytest plugin.

Installing the package registers the plugin (entry point ``pytest11: mavtest``); its
fixtures are ``sitl_plant``, ``sitl_plant_factory``, ``mavlink``, ``mavsdk_system`` and
``zenoh_telemetry`` (:mod:`mavtest.plugin`). Faults: :mod:`mavtest.faults`; assertions:
:mod:`mavtest.assertions`.
"""

from mavtest.assertions import (
    assert_altitude_held,
    assert_failsafe,
    assert_landed_and_disarmed,
    assert_mode,
    assert_setpoints_fresh,
)
from mavtest.link import MavClient, free_udp_port, mavlink, px4_mode
from mavtest.plant import PlantProcess, plant_args
from mavtest.tap import LinkTap

__all__ = [
    "LinkTap", "MavClient", "PlantProcess", "assert_altitude_held", "assert_failsafe", "assert_landed_and_disarmed",
    "assert_mode", "assert_setpoints_fresh", "free_udp_port", "mavlink", "plant_args", "px4_mode",
]
