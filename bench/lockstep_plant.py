"""Lockstep speed of the plant: physics 1 kHz, control 250 Hz, with a minimal responder.

Starts ``sitl-plant --clock lockstep`` with its API link to this script, which
asks for ATTITUDE and LOCAL_POSITION_NED at 250 Hz and answers every ATTITUDE at
once with a hover-ish SET_ATTITUDE_TARGET echoing its time_boot_ms (after setting
OFFBOARD and arming). Prints the real-time factor (simulated seconds per wall
second) over several windows, for two ways of waiting:

* blocking: both sides sleep in the kernel until a datagram arrives (the plant's
  default); every tick then pays two cross-core wake-ups;
* polling: the plant runs with ``--lockstep-spin 0.002`` and the responder polls
  too (with sched_yield), the configuration for dedicated cores.

Target: >= 50x. First it measures this machine's floor: the round trip of one datagram
between two processes that sleep in the kernel (each lockstep tick pays one), and prints the
real-time factor that alone allows. ``--cpu N``: the plant's loop (its ``--cpu N``) and the
responder on CPU N, the floor measured there too (a tick then changes hands on one CPU).

    python bench/lockstep_plant.py [--seconds 4] [--windows 5] [--mode both|blocking|polling] [--cpu N]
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

from mavwire import cpu  # noqa: E402

ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE


def last_attitude_time(data: bytes) -> int | None:
    """time_boot_ms of an ATTITUDE frame in a datagram, read straight from the frame (the plant
    sends ATTITUDE last in its datagram). The minimal responder trusts the plant's CRC."""
    i = 0
    found = None
    while i + 12 <= len(data) and data[i] == 0xFD:
        length = data[i + 1]
        signed = data[i + 2] & 0x01
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        if msgid == ATTITUDE:
            found = int.from_bytes(data[i + 10:i + 14], "little")
        i += 12 + length + (13 if signed else 0)
    return found


def wake_round_trip_us(n: int = 3000) -> float:
    """Mean round trip [us] of a 1-byte datagram to a forked echo process, both blocking."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    peer = b.getsockname()
    pid = os.fork()
    if pid == 0:  # the echo: answer until told to stop
        while True:
            data, src = b.recvfrom(16)
            if data == b"q":
                os._exit(0)
            b.sendto(data, src)
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            a.sendto(b"x", peer)
            a.recvfrom(16)
        return (time.perf_counter() - t0) / n * 1e6
    finally:
        a.sendto(b"q", peer)
        os.waitpid(pid, 0)
        a.close()
        b.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=4.0, help="wall seconds per window")
    ap.add_argument("--windows", type=int, default=5)
    ap.add_argument("--mode", choices=("both", "blocking", "polling"), default="both")
    ap.add_argument("--cpu", type=int, metavar="N", help="the plant's loop and the responder on CPU N")
    args = ap.parse_args()
    if args.cpu is not None:
        cpu.check_cpu(args.cpu)
    modes = ("blocking", "polling") if args.mode == "both" else (args.mode,)
    where = "on one CPU" if args.cpu is not None else "on any CPUs"
    with cpu.pinned(args.cpu):
        rtt = wake_round_trip_us()
        print(f"this machine: a datagram round trip between two sleeping processes {where} takes {rtt:.0f} us; "
              f"a lockstep tick of 4 ms pays one, so blocking waits cannot exceed {4000.0 / rtt:.0f}x here")
        for mode in modes:
            factors = measure(args.seconds, args.windows, polling=mode == "polling", cpu_n=args.cpu)
            print(f"lockstep real-time factor, {mode} waits, {args.windows} windows of {args.seconds:g} s "
                  f"(physics 1 kHz, control 250 Hz, minimal responder, {where}):")
            print(f"  min {factors[0]:.1f}x  median {statistics.median(factors):.1f}x  max {factors[-1]:.1f}x"
                  f"   (target >= 50x)")


def measure(seconds: float, windows: int, polling: bool, cpu_n: int | None = None) -> list[float]:
    """Run one plant (its loop on CPU ``cpu_n`` if given) and return the sorted real-time factors
    of ``windows`` windows."""
    plant_args = ["--lockstep-spin", "0.002"] if polling else []
    if cpu_n is not None:
        plant_args += ["--cpu", str(cpu_n)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    plant = subprocess.Popen(
        [sys.executable, "-m", "sitl_plant", "--clock", "lockstep", *plant_args, "--mavlink", f"udpout:127.0.0.1:{port}",
         "--mavlink", f"udpout:127.0.0.1:{gcs.getsockname()[1]}"],
        stderr=subprocess.DEVNULL)
    tx = mavlink.MAVLink(None, 1, 191)
    sock.settimeout(10.0)

    def send(msg, peer):
        sock.sendto(msg.pack(tx), peer)
        tx.seq = (tx.seq + 1) & 0xFF

    def command(peer, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p), peer)

    try:
        data, peer = sock.recvfrom(65536)
        for mid in (ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            command(peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 4000)
        armed = False
        sent_mode = False
        factors = []
        window_start = None
        sim_start = 0
        if polling:
            sock.setblocking(False)
        while len(factors) < windows:
            try:
                data, peer = sock.recvfrom(65536)
            except BlockingIOError:
                os.sched_yield()  # spin, but let anyone else who needs the core run
                continue
            t = last_attitude_time(data)
            if t is None:
                continue
            if not sent_mode:
                command(peer, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                sent_mode = True
            elif not armed and t > 100:
                command(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                armed = True
            send(mavlink.MAVLink_set_attitude_target_message(t, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.32), peer)
            now = time.perf_counter()
            if window_start is None and t > 1000:
                window_start, sim_start = now, t
            elif window_start is not None and now - window_start >= seconds:
                factors.append((t - sim_start) / 1000.0 / (now - window_start))
                window_start, sim_start = now, t
    finally:
        plant.terminate()
        plant.wait(timeout=10)
        sock.close()
        gcs.close()
    return sorted(factors)


if __name__ == "__main__":
    main()
