"""Fly sitl-plant (or PX4 SITL) with MAVSDK-Python 4.x: discover, read telemetry, arm, offboard, climb.

    sitl-plant &                    # API link to udp 14540
    python tests/sitl/mavsdk_offboard_climb.py [--url udpin://0.0.0.0:14540] [--climb-m 1.0]

Uses only MAVSDK's public API. Prints one JSON line with what it saw and exits 0
once the vehicle has climbed ``--climb-m`` metres under offboard attitude control.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def first(gen):
    async for item in gen:
        return item


async def fly(url: str, climb_m: float, timeout_s: float) -> dict:
    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise RuntimeError(f"no autopilot discovered on {url} within {timeout_s} s")
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        attitude = await asyncio.wait_for(first(telemetry.subscribe_attitude_euler()), timeout_s)
        start = await asyncio.wait_for(first(telemetry.subscribe_position_velocity_ned()), timeout_s)
        mode_before = await asyncio.wait_for(first(telemetry.subscribe_flight_mode()), timeout_s)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.0))
        await offboard.start()
        await action.arm()
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.45))
        armed = await asyncio.wait_for(first(telemetry.subscribe_armed()), timeout_s)
        mode = await asyncio.wait_for(first(telemetry.subscribe_flight_mode()), timeout_s)

        async def climbed():
            async for pv in telemetry.subscribe_position_velocity_ned():
                if start.position.down_m - pv.position.down_m >= climb_m:
                    return pv

        top = await asyncio.wait_for(climbed(), timeout_s)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.3))
        await offboard.stop()
        return {
            "roll_deg": attitude.roll_deg,
            "start_down_m": start.position.down_m,
            "top_down_m": top.position.down_m,
            "mode_before": str(mode_before),
            "mode": str(mode),
            "armed": bool(armed),
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", default="udpin://0.0.0.0:14540")
    ap.add_argument("--climb-m", type=float, default=1.0)
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()
    try:
        result = asyncio.run(fly(args.url, args.climb_m, args.timeout))
    except Exception as exc:  # noqa: BLE001 - a script: report and fail
        print(f"mavsdk flight failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
