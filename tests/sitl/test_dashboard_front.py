"""``mission dashboard``'s Foxglove front and page are up before Zenoh, and a Foxglove protocol client
with either subprotocol (``foxglove.sdk.v1``, ``foxglove.websocket.v1``) receives every channel."""

from __future__ import annotations

import json
import socket
import struct
import time
import urllib.request

import pytest
import zenoh

from mission.processes import free_port
from tests.sitl.test_zenoh_dashboard import WsClient
from tests.sitl.test_zenoh_flight import MISSION, _wait_monitors, procs, step_sample, tcp, zenoh_args

__all__ = ["procs"]

pytestmark = pytest.mark.sitl


def _collect(ws: WsClient, publish, wanted: set[str], timeout_s: float = 30.0) -> dict[str, dict]:
    """Subscribe to every channel advertised; return one message per wanted topic."""
    channels: dict[int, str] = {}
    got: dict[str, dict] = {}
    sub_id = 0
    deadline = time.monotonic() + timeout_s
    while not wanted <= set(got):
        assert time.monotonic() < deadline, f"advertised {sorted(channels.values())}, received {sorted(got)}"
        publish()
        op, data = ws.recv()
        if op == 1:
            msg = json.loads(data)
            if msg.get("op") == "advertise":
                subs = []
                for c in msg["channels"]:
                    sub_id += 1
                    channels[sub_id] = c["topic"]
                    subs.append({"id": sub_id, "channelId": c["id"]})
                ws.send_json({"op": "subscribe", "subscriptions": subs})
        elif op == 2 and data[0] == 1:
            sid = struct.unpack("<I", data[1:5])[0]
            if sid in channels:
                got.setdefault(channels[sid], json.loads(data[13:]))
    return got


def test_the_front_is_up_before_zenoh_and_speaks_both_subprotocols(procs, closing):
    from companion.control import flight
    from companion.control.common import Reference
    from companion.telemetry import ZenohTelemetry
    from sitl_plant.telemetry import PlantTelemetry, truth_sample

    tel_port, plant_port, dash_port, ws_port, web_port = (free_port(socket.SOCK_STREAM) for _ in range(5))
    # No publisher is up yet: the servers answer all the same.
    dash = procs(MISSION + ["dashboard", "--port", str(ws_port), "--web-port", str(web_port)]
                 + zenoh_args([tcp(tel_port), tcp(plant_port)], [tcp(dash_port)]), "dashboard")
    dash.wait_line(r"^web page on ", 60)
    with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=60) as r:
        assert r.status == 200 and b"Bokeh" in r.read()
    early = WsClient(ws_port, subprotocol="foxglove.websocket.v1")
    op, data = early.recv()
    assert op == 1 and json.loads(data)["op"] == "serverInfo"
    early.close()
    refused = socket.create_connection(("127.0.0.1", ws_port), timeout=10)
    refused.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                    b"Sec-WebSocket-Protocol: other.v1\r\n\r\n")
    answer = refused.recv(4096)
    refused.close()
    assert answer.startswith(b"HTTP/1.1 400") and b"foxglove.websocket.v1" in answer

    tel = closing(ZenohTelemetry(1, listen=[tcp(tel_port)]))
    plant = closing(PlantTelemetry(1, listen=[tcp(plant_port)]))
    metrics = closing(zenoh.open(_client(dash_port)))  # as mission analyze publishes its live metrics
    _wait_monitors([tel, plant], ["dashboard"], 60.0)  # the dashboard's links to the publishers, retried, are up
    gains = flight.FlightGains.default("itsmc3")
    ref = flight.FlightReference(Reference(2.0), Reference(0.1))
    k = 0

    def publish() -> None:
        nonlocal k
        for _ in range(3):
            meas = flight.VehicleState(0.01 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, 0.004)
            tel.step(step_sample(k, 1000 + 4 * k, 0.004 * k, "mission", meas, ref, cmd, 0.004, 150.0))
            plant.truth(truth_sample(1000 + 4 * k, [0, 0, 0.01 * k], [0] * 3, [0] * 3, [0] * 3, [400] * 4, 1.0,
                                     [0] * 6, True, "OFFBOARD"))
            k += 1
        if k % 30 == 0:
            tel.event("mode", 1000 + 4 * k, "OFFBOARD")
            metrics.put("uav/1/analysis/metrics", json.dumps({"sysid": 1, "final": False, "metrics_estimate": None}))

    wanted = {"/uav/1/altitude", "/uav/1/roll", "/uav/1/u", "/uav/1/companion/step", "/uav/1/companion/event",
              "/uav/1/plant/truth", "/uav/1/analysis/metrics"}
    for sub in ("foxglove.sdk.v1", "foxglove.websocket.v1"):
        ws = WsClient(ws_port, subprotocol=sub)
        try:
            got = _collect(ws, publish, wanted)
        finally:
            ws.close()
        assert got["/uav/1/altitude"]["z_ref_m"] == 2.0
        assert got["/uav/1/plant/truth"]["mode"] == "OFFBOARD"
        assert got["/uav/1/companion/event"]["kind"] == "mode"


def _client(port: int) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([tcp(port)]))
    return conf
