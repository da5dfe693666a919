"""Request floods do not stall the plant: simulated time keeps pace with the wall clock and
the API link keeps streaming while thousands of requests that make the plant send arrive."""

from __future__ import annotations

import time

import pytest

from mavtest.link import mavlink

pytestmark = pytest.mark.sitl


def _flood(client, frames: list[bytes]) -> None:
    for f in frames:
        client.send_raw(f)


def _frames(client, msg, n: int) -> list[bytes]:
    out = []
    for _ in range(n):
        out.append(msg.pack(client.tx))
        client.tx.seq = (client.tx.seq + 1) & 0xFF
    return out


REPLY = {"param_request_list": "PARAM_VALUE", "request_message": "COMMAND_ACK", "mission_request_list": "MISSION_COUNT"}
FLOODS = {
    "param_request_list": lambda: mavlink.MAVLink_param_request_list_message(1, 1),
    "request_message": lambda: mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0),
    "mission_request_list": lambda: mavlink.MAVLink_mission_request_list_message(1, 1, 0),
}


@pytest.mark.parametrize("kind,n", [("param_request_list", 5000), ("request_message", 3000),
                                    ("mission_request_list", 3000)])
def test_flood_on_the_api_link_does_not_stall_streams(sitl_plant_factory, kind: str, n: int) -> None:
    with sitl_plant_factory("--profile", "ideal", clock="realtime") as plant:
        api = plant.api
        api.wait("ATTITUDE")
        frames = _frames(api, FLOODS[kind](), n)
        start_ms = api.wait("ATTITUDE").time_boot_ms
        wall0 = time.monotonic()
        _flood(api, frames)
        arrivals = []
        replies = 0
        end = wall0 + 3.0
        while time.monotonic() < end:
            for m in api.recv(end - time.monotonic()):
                if m.get_type() == "ATTITUDE":
                    arrivals.append((time.monotonic(), m.time_boot_ms))
                replies += m.get_type() == REPLY[kind]
        assert replies >= 50, f"the plant answered only {replies} of the {n} requests"
        wall = arrivals[-1][0] - wall0
        sim = (arrivals[-1][1] - start_ms) / 1000.0
        gaps = [b[0] - a[0] for a, b in zip(arrivals, arrivals[1:])]
        # Before streaming, 3000 PARAM_REQUEST_LIST froze simulated time for 3.8 s.
        assert max(gaps) < 0.5, f"ATTITUDE stalled {max(gaps):.2f} s during a {kind} flood"
        assert abs(sim - wall) < 0.5, f"simulated {sim:.2f} s in {wall:.2f} s of wall time"
        assert plant.proc.poll() is None
