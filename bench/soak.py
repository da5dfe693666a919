"""Soak: a long lockstep flight with faults on, watching every process's memory.

Starts ``sitl-plant --clock lockstep`` (px4 profile) with faults on both links, the
estimate and a rotor, and flies it from this script (a minimal responder: OFFBOARD,
arm, then every ATTITUDE answered at once with a setpoint from a small altitude
hold on LOCAL_POSITION_NED). Samples the RSS of the plant and of this process over
simulated time and reports, at the end: simulated time flown, real-time factor,
lockstep timeouts, each process's RSS after the first minute and at the end
(growth; target <= 10 % for the plant, the responder's own is shown), the plant's exit status and, with ``--zenoh``, whether
every truth sample's ``seq`` arrived (the plant publishes them on a Zenoh peer
session this script subscribes to).

    python bench/soak.py [--sim-minutes 60] [--zenoh] [--fault SPEC ...]

Defaults fly 60 simulated minutes; ``--sim-minutes 10`` is the short version.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

DEFAULT_FAULTS = (
    "link=api,loss=0.05,dup=0.02,seed=11",
    "link=gcs,dir=out,loss=0.3,delay_ms=40,jitter_ms=20,reorder=0.05,outage=300:20,seed=12",
    "sensor=position,mode=noise,sigma_m=0.05,seed=13",
    "sensor=position,mode=frozen,start_s=600,duration_s=2",
    "rotor=2,efficiency=0.9,start_s=120",
)
TRUTH_KEY = "uav/1/plant/truth"


def rss_kb(pid: int) -> int:
    """Resident set size of process ``pid`` [kB] (Linux /proc)."""
    with open(f"/proc/{pid}/status") as f:
        m = re.search(r"^VmRSS:\s+(\d+) kB", f.read(), re.M)
    return int(m.group(1)) if m else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-minutes", type=float, default=60.0)
    ap.add_argument("--fault", action="append", help="replace the default faults (sitl-plant --fault grammar)")
    ap.add_argument("--zenoh", action="store_true", help="publish the truth on Zenoh and check its seq")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    faults = args.fault or list(DEFAULT_FAULTS)

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    zenoh_args: list[str] = []
    truth = {"received": 0, "next": 0, "missing": 0, "late": 0}
    """Truth seq accounting in constant memory: gaps ahead of the next expected seq are missing
    (until they turn up late)."""

    def on_truth(sample) -> None:
        seq = json.loads(sample.payload.to_bytes())["seq"]
        truth["received"] += 1
        if seq >= truth["next"]:
            truth["missing"] += seq - truth["next"]
            truth["next"] = seq + 1
        else:
            truth["late"] += 1
            truth["missing"] -= 1

    session = None
    if args.zenoh:
        import zenoh

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            zport = s.getsockname()[1]
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        session.declare_subscriber(TRUTH_KEY, on_truth)
        zenoh_args = ["--zenoh-truth", "--zenoh-connect", f"tcp/127.0.0.1:{zport}"]
    log = tempfile.TemporaryFile(mode="w+")
    cmd = [sys.executable, "-m", "sitl_plant", "--clock", "lockstep", "--seed", str(args.seed),
           "--mavlink", f"udpout:127.0.0.1:{sock.getsockname()[1]}",
           "--mavlink", f"udpout:127.0.0.1:{gcs.getsockname()[1]}", *zenoh_args]
    for f in faults:
        cmd += ["--fault", f]
    plant = subprocess.Popen(cmd, stderr=log, stdout=subprocess.DEVNULL)
    rx = mavlink.MAVLink(None)
    tx = mavlink.MAVLink(None, 1, 191)
    sock.settimeout(30.0)

    def send(msg, peer) -> None:
        sock.sendto(msg.pack(tx), peer)
        tx.seq = (tx.seq + 1) & 0xFF

    def command(peer, c, *p) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        send(mavlink.MAVLink_command_long_message(1, 1, c, 0, *p), peer)

    samples: list[tuple[float, int, int]] = []  # (sim s, plant kB, this kB)
    end_s = args.sim_minutes * 60.0
    z_ned = 0.0
    vz = 0.0
    t_ms = 0
    wall0 = time.monotonic()
    next_sample_s = 0.0
    armed_at: int | None = None
    crashed = None
    try:
        data, peer = sock.recvfrom(65536)
        for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            command(peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 4000)
        mode_sent = False
        while t_ms / 1000.0 < end_s:
            try:
                data, peer = sock.recvfrom(65536)
            except TimeoutError:
                crashed = f"no datagram for 30 s at t={t_ms} ms (plant exit {plant.poll()})"
                break
            try:
                gcs.recv(65536)
            except BlockingIOError:
                pass
            tick = None
            for m in rx.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "LOCAL_POSITION_NED":
                    z_ned, vz = m.z, m.vz
                elif kind == "ATTITUDE":
                    tick = m.time_boot_ms
            if tick is None:
                continue
            t_ms = tick
            if not mode_sent:
                command(peer, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
                mode_sent = True
            elif armed_at is None and t_ms > 200:
                command(peer, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                armed_at = t_ms
            # Altitude hold at 2 m (NED z = -2) around the hover thrust.
            thrust = min(max(0.32 + 0.08 * (z_ned + 2.0) + 0.06 * vz, 0.1), 0.8)
            send(mavlink.MAVLink_set_attitude_target_message(t_ms, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, thrust),
                 peer)
            if t_ms / 1000.0 >= next_sample_s:
                if plant.poll() is not None:
                    crashed = f"plant exited {plant.returncode} at t={t_ms} ms"
                    break
                samples.append((t_ms / 1000.0, rss_kb(plant.pid), rss_kb(os.getpid())))
                next_sample_s += 10.0
    finally:
        wall = time.monotonic() - wall0
        plant.terminate()
        try:
            code = plant.wait(timeout=20)
        except subprocess.TimeoutExpired:
            plant.kill()
            code = plant.wait()
        if session is not None:
            time.sleep(0.5)  # let the last samples arrive: nothing else to wait on once the publisher is gone
            session.close()
        log.seek(0)
        text = log.read()
        log.close()
        sock.close()
        gcs.close()
    timeouts = re.search(r"lockstep timeouts (\d+)", text)
    print(f"soak: {t_ms / 1000.0:.0f} s simulated in {wall:.0f} s wall ({t_ms / 1000.0 / max(wall, 1e-9):.1f}x), "
          f"faults: {'; '.join(faults)}")
    print(f"  plant exit {code} (0 expected after SIGTERM); {crashed or 'no crash'}; lockstep timeouts "
          f"{timeouts.group(1) if timeouts else '?'}")
    print("  sim_s  plant_rss_kB  soak_rss_kB")
    for s, a, b in samples[:: max(1, len(samples) // 12)]:
        print(f"  {s:6.0f}  {a:12d}  {b:11d}")
    ok = crashed is None and code == 0
    after = [x for x in samples if x[0] >= 60.0]
    if len(after) >= 2:
        for i, name in ((1, "plant"), (2, "this responder")):
            base = after[0][i]
            peak = max(x[i] for x in after)
            growth = (peak - base) / base * 100.0
            target = "(target <= 10 %)" if i == 1 else "(the measuring process, with its Zenoh session: not judged)"
            print(f"  {name}: RSS {base} kB at 60 s, peak after {peak} kB, end {after[-1][i]} kB: "
                  f"growth {growth:+.1f} % {target}")
            ok = ok and (growth <= 10.0 or i == 2)
    if args.zenoh:
        print(f"  truth samples received {truth['received']}, seq 0..{truth['next'] - 1}, missing {truth['missing']}, "
              f"out of order {truth['late']}")
        ok = ok and truth["received"] > 0 and truth["missing"] == 0
    errors = [line for line in text.splitlines() if "Traceback" in line or " ERROR " in line]
    if errors:
        print("  plant errors:", *errors[:5], sep="\n    ")
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
