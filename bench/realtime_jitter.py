"""Stream timing of the plant's realtime clock: ATTITUDE at 250 Hz on the API link.

For every ATTITUDE received, the lateness is its wall-clock arrival minus the
arrival its time_boot_ms predicts (the median offset is taken as zero). Prints
the distribution of |lateness| and of the inter-arrival deviation from 4 ms.
Target: p99 <= 1 ms.

    python bench/realtime_jitter.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    plant = subprocess.Popen([sys.executable, "-m", "sitl_plant", "--mavlink", f"udpout:127.0.0.1:{sock.getsockname()[1]}"],
                             stderr=subprocess.DEVNULL)
    rx = mavlink.MAVLink(None)
    tx = mavlink.MAVLink(None, 1, 191)
    arrivals: list[tuple[float, int]] = []
    try:
        sock.settimeout(30.0)
        _, peer = sock.recvfrom(65536)
        sock.sendto(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                         mavlink.MAVLINK_MSG_ID_ATTITUDE, 4000, 0, 0, 0, 0, 0).pack(tx), peer)
        time.sleep(0.5)  # let the new rate settle, then throw away what queued meanwhile
        sock.setblocking(False)
        try:
            while True:
                sock.recv(65536)
        except BlockingIOError:
            sock.setblocking(True)
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            data, _ = sock.recvfrom(65536)
            now = time.monotonic()
            for m in rx.parse_buffer(data) or []:
                if m.get_type() == "ATTITUDE":
                    arrivals.append((now, m.time_boot_ms))
    finally:
        plant.terminate()
        plant.wait(timeout=10)
        sock.close()
    offsets = [w - t / 1000.0 for w, t in arrivals]
    base = statistics.median(offsets)
    late_ms = [abs(o - base) * 1000.0 for o in offsets]
    gaps_ms = [abs((b[0] - a[0]) * 1000.0 - 4.0) for a, b in zip(arrivals, arrivals[1:])]
    print(f"realtime clock, ATTITUDE at 250 Hz, {len(arrivals)} messages over {args.seconds:g} s")
    for name, vals in (("|lateness| ms", late_ms), ("|interval - 4 ms| ms", gaps_ms)):
        print(f"  {name:22s} p50 {percentile(vals, 0.5):.3f}  p90 {percentile(vals, 0.9):.3f}  "
              f"p99 {percentile(vals, 0.99):.3f}  max {max(vals):.3f}   (target p99 <= 1 ms)")


if __name__ == "__main__":
    main()
