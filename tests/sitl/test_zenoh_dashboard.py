"""``mission dashboard``: Foxglove WebSocket channels with schemas, and PNG snapshots."""

from __future__ import annotations

import base64
import json
import os
import signal
import socket
import struct
import subprocess
import time

import pytest

from tests.sitl.test_zenoh_flight import MISSION, ROOT, free_port, procs, step_sample, tcp, zenoh_args

__all__ = ["procs"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class WsClient:
    """Just enough of a WebSocket client (RFC 6455) for the Foxglove protocol."""

    def __init__(self, port: int, timeout_s: float = 10.0, subprotocol: str = "foxglove.sdk.v1") -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        assert f"sec-websocket-protocol: {subprotocol}\r\n".encode() in head.lower(), head

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            assert chunk, "connection closed"
            buf += chunk
        return buf

    def recv(self) -> tuple[int, bytes]:
        b0, b1 = self._exact(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._exact(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._exact(8))[0]
        return b0 & 0x0F, self._exact(n)

    def send_json(self, obj: dict) -> None:
        data = json.dumps(obj).encode()
        mask = os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126
                                else bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def close(self) -> None:
        self.sock.close()


@pytest.mark.sitl
def test_dashboard_serves_typed_plot_channels_and_png_snapshots(procs, closing, tmp_path):
    from companion.control import flight
    from companion.control.common import Reference
    from companion.telemetry import ZenohTelemetry

    tel_port, dash_zenoh, ws_port, web_port = free_port(), free_port(), free_port(), free_port()
    tel = closing(ZenohTelemetry(1, listen=[tcp(tel_port)]))
    shot = tmp_path / "usr1.png"
    dash = procs(MISSION + ["dashboard", "--port", str(ws_port), "--web-port", str(web_port), "--snapshot", str(shot)]
                 + zenoh_args([tcp(tel_port)], [tcp(dash_zenoh)]), "dashboard")
    dash.wait_line(r"^Foxglove WebSocket server on ws://127\.0\.0\.1:\d+$", 20)
    gains = flight.FlightGains.default("itsmc3")
    ref = flight.FlightReference(Reference(5.0), Reference(-0.3))
    k = 0

    def publish(n):
        nonlocal k
        for _ in range(n):
            meas = flight.VehicleState(5.0 * k / 500.0, 0.1, -0.3 * k / 500.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            cmd, _ = flight.step(gains, flight.VehicleModel(), flight.initial_state(gains), meas, ref, 0.004)
            tel.step(step_sample(k, 1000 + 4 * k, 0.004 * k, "mission", meas, ref, cmd, 0.004, 150.0))
            k += 1

    ws = WsClient(ws_port)
    try:
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 20.0
        wanted = {"/uav/1/altitude", "/uav/1/roll", "/uav/1/u", "/uav/1/companion/step"}
        while not wanted <= set(channels):
            assert time.monotonic() < deadline, f"advertised: {sorted(channels)}"
            publish(5)  # channels appear with the first samples
            op, data = ws.recv()
            if op == 1:
                msg = json.loads(data)
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
        for topic, fields in (("/uav/1/altitude", {"z_m", "z_ref_m"}), ("/uav/1/roll", {"roll_rad", "roll_ref_rad"}),
                              ("/uav/1/u", {"u1_n", "u2_n_m", "u3_n_m", "u4_n_m"})):
            c = channels[topic]
            assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
            assert fields <= set(json.loads(c["schema"])["properties"])
        assert json.loads(channels["/uav/1/companion/step"]["schema"])["title"] == "companion.step"

        ws.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/uav/1/altitude"]["id"]}]})
        while True:
            assert time.monotonic() < deadline, "no altitude message"
            publish(5)
            op, data = ws.recv()
            if op == 2 and data[0] == 1 and struct.unpack("<I", data[1:5])[0] == 7:
                alt = json.loads(data[13:])
                break
        assert alt["z_ref_m"] == 5.0 and 0.0 <= alt["z_m"] <= 5.0
    finally:
        ws.close()

    out = tmp_path / "snap.png"
    snap = subprocess.run(MISSION + ["snapshot", "--out", str(out), "--timeout", "15"]
                          + zenoh_args([tcp(dash_zenoh)]), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert snap.returncode == 0, snap.stderr
    assert out.read_bytes().startswith(PNG_MAGIC) and out.stat().st_size > 10_000

    dash.p.send_signal(signal.SIGUSR1)
    dash.wait_line(rf"^wrote {shot}$", 20)
    assert shot.read_bytes().startswith(PNG_MAGIC)
    dash.p.send_signal(signal.SIGTERM)
    dash.finish(20)
    assert any("dashboard stopped (signal)" in line for line in dash.lines)


@pytest.mark.sitl
def test_snapshot_without_a_dashboard_is_one_line_and_exit_2(tmp_path):
    res = subprocess.run(MISSION + ["snapshot", "--out", str(tmp_path / "x.png"), "--timeout", "1"]
                         + zenoh_args([tcp(free_port())], [tcp(free_port())]), cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.startswith("mission: no snapshot on uav/1/dashboard/snapshot") and res.stderr.count("\n") == 1
