"""Check the companion's models of ArduCopter's attitude path against a recorded flight.

Replays a recording of ``reference-autopilots/arducopter-sitl/`` (what the companion
sent, what ArduCopter reported): the SET_ATTITUDE_TARGET in force at each ATTITUDE is
fed, with the reported attitude and rates, to

* ``companion.actuation_ardupilot.step`` (shaping, target attitude, angle P, rate PID),
* PX4's rate-loop model with ArduPilot's rate gains (what the companion assumed before),

and the torque each predicts is compared with the angular acceleration the vehicle
showed (the difference of the reported rates): per axis a least-squares fit
``accel = b * torque + c`` over the airborne samples (EXTENDED_SYS_STATE not on the
ground), both band-passed (5-sample mean minus 125-sample mean: the noise of
differenced rates and the slow drift of an open-loop replay removed), printed as R^2
and b at the lag (0..20 samples) that fits best. Then the model's reconstructed target
roll against ArduCopter's own (its dataflash log, in the ``estimate-vs-truth.csv``) while
the companion flies in GUIDED_NOGPS: the input shaping and target integration checked
directly. A model that describes ArduCopter explains the acceleration.

    .venv/bin/python bench/ardupilot_forward_check.py [paper-roll-step|paper-z-step]
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.actuation import ActuationState, rate_loop_torque  # noqa: E402
from companion.actuation_ardupilot import ArduPilotState, step  # noqa: E402
from companion.autopilots import ARDUPILOT  # noqa: E402

REC = Path(os.environ.get("REFERENCE_AUTOPILOTS", "/work/shared/reference-autopilots")) / "arducopter-sitl"
ON_GROUND = 1
SCALE = (1.0, 1.0, 1.0)


GUIDED_NOGPS = 20


def load(name: str):
    """(ATTITUDE rows, SET_ATTITUDE_TARGET rows, EXTENDED_SYS_STATE rows, HEARTBEAT modes) of a recording."""
    att, cmd, landed, modes = [], [], [], []
    m = mavutil.mavlink_connection(str(REC / f"{name}-autopilot-to-companion.tlog"))
    while (msg := m.recv_match()) is not None:
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
            modes.append((msg._timestamp, msg.custom_mode))
        if msg.get_type() == "ATTITUDE":
            att.append((msg.time_boot_ms, (msg.roll, msg.pitch, msg.yaw), (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
                        msg._timestamp))
        elif msg.get_type() == "EXTENDED_SYS_STATE":
            landed.append((msg._timestamp, msg.landed_state))
    m = mavutil.mavlink_connection(str(REC / f"{name}-companion-to-autopilot.tlog"))
    while (msg := m.recv_match()) is not None:
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            cmd.append((msg.time_boot_ms, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), msg.thrust))
    return att, cmd, landed, modes


def params() -> dict[str, float]:
    raw = json.loads((REC / "params.json").read_text())["params"]
    names = list(ARDUPILOT.optional_params) + ["MOT_THST_HOVER"]
    return {n: raw[n]["value"] if n in raw else ARDUPILOT.optional_params[n] for n in names}


def smooth(x: np.ndarray, n: int = 5) -> np.ndarray:
    k = np.ones(n) / n
    return np.stack([np.convolve(x[:, i], k, mode="same") for i in range(x.shape[1])], axis=1)


def main(name: str) -> int:
    att, cmd, landed, modes = load(name)
    landed_t = np.array([x[0] for x in landed])
    mode_t = np.array([x[0] for x in modes])
    p = params()
    model = ARDUPILOT.actuation(p, SCALE)
    px4 = ARDUPILOT.rate_loop(p, SCALE)
    cmd_ms = np.array([c[0] for c in cmd])
    st = ArduPilotState()
    px4_st = ActuationState()
    ap_tau, px4_tau, accel, airborne = [], [], [], []
    target_roll = []  # (time_boot_s, the model's target roll) while the companion flies (GUIDED_NOGPS)
    for k in range(1, len(att) - 1):
        t, euler, rates, wall = att[k]
        dt = (t - att[k - 1][0]) * 1e-3
        dt_next = (att[k + 1][0] - t) * 1e-3
        j = np.searchsorted(cmd_ms, t, side="left") - 1  # the latest command answering an earlier ATTITUDE
        if j < 0 or dt <= 0 or dt_next <= 0:
            continue
        sent, thrust = cmd[j][1], cmd[j][2]
        i_ls = np.searchsorted(landed_t, wall) - 1
        flying = i_ls >= 0 and landed[i_ls][1] != ON_GROUND
        out, st = step(model, st, sent, thrust, euler, rates, dt, landed=not flying)
        a = np.subtract(att[k + 1][2], rates) / dt_next
        px4_tau.append(rate_loop_torque(px4, sent, rates, tuple(a), px4_st))
        e = np.subtract(sent, rates)
        px4_st = ActuationState(tuple(np.clip(np.add(px4_st.integral, np.multiply(px4.i, e) * dt), -0.5, 0.5)))
        i_m = np.searchsorted(mode_t, wall) - 1
        if flying and i_m >= 0 and modes[i_m][1] == GUIDED_NOGPS and st.target_quat is not None:
            w, x, y, z = st.target_quat
            target_roll.append((t * 1e-3, math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))))
        ap_tau.append(out.torque_norm)
        accel.append(a)
        airborne.append(flying)
    sel = np.array(airborne)

    def band(x: np.ndarray) -> np.ndarray:
        # 5-sample smoothing against the noise of differenced rates, minus a 0.5 s mean against the slow
        # drift of a replayed (open-loop) integrator and target attitude.
        return smooth(x, 5) - smooth(x, 125)

    ap_tau, px4_tau, accel = band(np.array(ap_tau))[sel], band(np.array(px4_tau))[sel], band(np.array(accel))[sel]
    print(f"{name}: {sel.sum()} airborne ATTITUDE samples")
    for label, tau in (("ArduPilot attitude path", ap_tau), ("PX4 rate-loop model", px4_tau)):
        row = []
        for i, axis in enumerate(("roll", "pitch", "yaw")):
            best = (-np.inf, 0.0, 0)
            for lag in range(0, 21):  # the vehicle answers late (motor lag): the best lag, in samples
                x, y = tau[:len(tau) - lag, i], accel[lag:, i]
                X = np.stack([x, np.ones(len(x))], axis=1)
                coef, *_ = np.linalg.lstsq(X, y, rcond=None)
                r2 = 1.0 - np.var(y - X @ coef) / np.var(y)
                best = max(best, (r2, coef[0], lag))
            row.append(f"{axis} R^2 {best[0]:5.2f} b {best[1]:7.1f} lag {best[2]:2d}")
        print(f"  {label:24s} " + " | ".join(row))
    # ArduCopter's own attitude target (its dataflash ATT log, 10 Hz) against the model's reconstruction
    log = np.genfromtxt(REC / f"{name}-estimate-vs-truth.csv", delimiter=",", names=True)
    tr = np.array(target_roll)
    inside = (log["t_boot_s"] >= tr[0, 0]) & (log["t_boot_s"] <= tr[-1, 0])
    gaps = np.min(np.abs(log["t_boot_s"][inside, None] - tr[None, :, 0]), axis=1) < 0.01
    t_log, ap_target = log["t_boot_s"][inside][gaps], log["roll_target_rad"][inside][gaps]
    d = np.interp(t_log, tr[:, 0], tr[:, 1]) - ap_target
    print(f"  target roll, model against ArduCopter's log ({len(d)} samples in GUIDED_NOGPS, "
          f"range {ap_target.min():+.2f}..{ap_target.max():+.2f} rad): RMS {np.sqrt(np.mean(d ** 2)):.4f} rad, "
          f"max {np.abs(d).max():.4f} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "paper-roll-step"))
