"""The ideal path batched over many draws: one compiled kernel flies a whole batch (numba).

:func:`mission.inprocess.fly_ideal` stays the reference: the kernel mirrors it
operation for operation (controller of :mod:`companion.control`, compiled in :mod:`companion.control.kernel`, RK4 of
:mod:`sitl_plant.dynamics` with the wrench applied directly, ground contact and
wind of :mod:`sitl_plant.vehicle`, references of :mod:`companion.references`,
metrics of :mod:`mission.trace` and :mod:`mission.metrics`), so that both give
the same floating-point results (tests compare them to 1e-9). Without numba (or
with ``SITL_PLANT_PURE_PYTHON`` set) the same functions run as plain Python,
correct but slow.

A batch is a list of draws of one scenario: every draw shares the references,
the measured window, the controller's gains and its belief model, and has its own
true vehicle, wind, seed (turbulence), control rate and latency.

Array layouts (float64 unless said):

* ``prm`` (D, 12): true mass, Ixx, Iyy, Izz, arm, kf, km, Jr, drag x, y, z, g;
* ``model``, ``gains``: the controller's belief model and its gains per channel, laid out as
  :mod:`companion.control.kernel` (whose channel laws the kernel flies) says;
* ``wkind`` (D, 6) int: per wind axis 0 calm, 1 constant, 2 sine, 3 gust,
  4 turbulence; ``wprm`` (D, 6, 4) the model's fields in declaration order;
  ``worder`` (D, 6) int: the axes in the order the wind advances them (-1 ends);
* ``normals`` (D, M): per draw the standard normals its turbulence draws, in the
  order the reference draws them (one per turbulence axis at construction, then
  one per turbulence axis and physics step);
* ``seg_*`` (4, S): reference segments per channel (kind 0 step, 1 hold, 2 ramp,
  3 sine), with each segment's start value; ``nseg`` (4) int, ``ref0`` (4);
* ``timing`` (D, 3) int: physics steps per control step, control steps, latency
  in physics steps; ``rate_hz`` (D): physics rate [Hz];
* result (D, 2, 8): per channel (z, roll) the :data:`mission.metrics.METRIC_NAMES`,
  NaN for None.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from companion.control import kernel as ck
from companion.control.flight import CHANNELS
from mission.inprocess import latency_steps
from mission.metrics import METRIC_NAMES, Metrics
from mission.scenario import Scenario
from mission.trace import METRIC_CHANNELS
from sitl_plant import disturbance as dist

njit: Callable[..., Any] | None
try:
    if os.environ.get("SITL_PLANT_PURE_PYTHON"):
        raise ImportError("disabled by SITL_PLANT_PURE_PYTHON")
    if ck.njit is None:
        raise ImportError("the controller's channel laws run as plain Python")
    from numba import njit
except ImportError:  # pragma: no cover - the pure-Python fallback
    njit = None

_WIND_KIND = {dist.Constant: 1, dist.Sine: 2, dist.StepGust: 3, dist.Turbulence: 4}
_SEG_KIND = {"step": 0, "hold": 1, "ramp": 2, "sine": 3}
_EPS_S = 1e-6
_TWO_PI = 2.0 * math.pi
_NAN = math.nan


# ----------------------------------------------------------------------------- helpers (compiled)
def _ref_at(c, t, seg_kind, seg_at, seg_val, seg_dur, seg_amp, seg_freq, seg_phase, seg_off, seg_has_off,
            seg_x0, nseg, ref0, out):  # noqa: ANN001
    """companion.references.ChannelReference.at for channel ``c``: out = (x, x_dot, x_ddot)."""
    i = nseg[c] - 1
    while i >= 0 and seg_at[c, i] > t:
        i -= 1
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    if i < 0:
        out[0] = ref0[c]
        return
    kind = seg_kind[c, i]
    x0 = seg_x0[c, i]
    tau = t - seg_at[c, i]
    if kind == 0:
        out[0] = seg_val[c, i]
    elif kind == 1:
        out[0] = x0
    elif kind == 2:
        if tau >= seg_dur[c, i]:
            out[0] = seg_val[c, i]
        else:
            slope = (seg_val[c, i] - x0) / seg_dur[c, i]
            out[0] = x0 + slope * tau
            out[1] = slope
    else:
        w = 2.0 * math.pi * seg_freq[c, i]
        off = seg_off[c, i] if seg_has_off[c, i] else x0
        arg = w * tau + seg_phase[c, i]
        a = seg_amp[c, i]
        out[0] = off + a * math.sin(arg)
        out[1] = a * w * math.cos(arg)
        out[2] = -a * w * w * math.sin(arg)


def _stage_constants(x, wr, prm, c):  # noqa: ANN001
    """What :func:`_derivative` needs that is the same at every RK4 stage of a step with the wrench
    ``wr`` applied (the rotor speeds do not evolve then, so each stage sees the step's), computed
    with the reference's operations: thrust / m, drag / m per axis, J_r omega_r, the rotor power and
    the inertia differences."""
    m = prm[0]
    o1, o2, o3, o4 = x[13], x[14], x[15], x[16]
    w1, w2, w3, w4 = o1 * o1, o2 * o2, o3 * o3, o4 * o4
    c[0] = wr[0] / m
    c[1] = prm[8] / m
    c[2] = prm[9] / m
    c[3] = prm[10] / m
    c[4] = prm[7] * (o1 - o2 + o3 - o4)
    c[5] = prm[6] * (w1 * o1 + w2 * o2 + w3 * o3 + w4 * o4)
    c[6] = prm[2] - prm[3]
    c[7] = prm[3] - prm[1]
    c[8] = prm[1] - prm[2]


def _derivative(x, wr, prm, c, d, out):  # noqa: ANN001
    """sitl_plant.dynamics.derivative with the wrench ``wr`` applied directly (``c``: :func:`_stage_constants`)."""
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    pr, qr, rr = x[10], x[11], x[12]
    thrust_acc = c[0]
    bzx = 2.0 * (qx * qz + qw * qy)
    bzy = 2.0 * (qy * qz - qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    hr = c[4]
    tau_x = wr[1] + c[6] * qr * rr + hr * qr
    tau_y = wr[2] + c[7] * pr * rr - hr * pr
    tau_z = wr[3] + c[8] * pr * qr
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = bzx * thrust_acc - c[1] * x[3] + d[0]
    out[4] = bzy * thrust_acc - c[2] * x[4] + d[1]
    out[5] = bzz * thrust_acc - prm[11] - c[3] * x[5] + d[2]
    out[6] = 0.5 * (-qx * pr - qy * qr - qz * rr)
    out[7] = 0.5 * (qw * pr + qy * rr - qz * qr)
    out[8] = 0.5 * (qw * qr - qx * rr + qz * pr)
    out[9] = 0.5 * (qw * rr + qx * qr - qy * pr)
    out[10] = tau_x / prm[1] + d[3]
    out[11] = tau_y / prm[2] + d[4]
    out[12] = tau_z / prm[3] + d[5]
    out[13] = 0.0
    out[14] = 0.0
    out[15] = 0.0
    out[16] = 0.0
    out[17] = c[5]


def _rk4(x, wr, prm, h, d0, dm, d1, k1, k2, k3, k4, tmp, c, out):  # noqa: ANN001
    h2 = 0.5 * h
    _stage_constants(x, wr, prm, c)
    _derivative(x, wr, prm, c, d0, k1)
    for i in range(13):
        tmp[i] = x[i] + h2 * k1[i]
    _derivative(tmp, wr, prm, c, dm, k2)
    for i in range(13):
        tmp[i] = x[i] + h2 * k2[i]
    _derivative(tmp, wr, prm, c, dm, k3)
    for i in range(13):
        tmp[i] = x[i] + h * k3[i]
    _derivative(tmp, wr, prm, c, d1, k4)
    h6 = h / 6.0
    for i in range(18):
        out[i] = x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    n = math.sqrt(out[6] * out[6] + out[7] * out[7] + out[8] * out[8] + out[9] * out[9])
    out[6] /= n
    out[7] /= n
    out[8] /= n
    out[9] /= n


def _rotor_speeds(wr, kf, arm, km, out):  # noqa: ANN001
    """sitl_plant.vehicle.Vehicle.step_wrench: the rotor speeds [rad/s] the wrench implies (inverse mixer)."""
    a_ = wr[0] / kf
    b_ = wr[1] / (arm * kf)
    c_ = wr[2] / (arm * kf)
    dd = wr[3] / km
    s13 = 0.5 * (a_ + dd)
    s24 = 0.5 * (a_ - dd)
    v0 = 0.5 * (s13 - c_)
    v1 = 0.5 * (s24 - b_)
    v2 = 0.5 * (s13 + c_)
    v3 = 0.5 * (s24 + b_)
    out[0] = math.sqrt(v0) if v0 > 0.0 else 0.0
    out[1] = math.sqrt(v1) if v1 > 0.0 else 0.0
    out[2] = math.sqrt(v2) if v2 > 0.0 else 0.0
    out[3] = math.sqrt(v3) if v3 > 0.0 else 0.0


def _rest_on_ground(x):  # noqa: ANN001
    yaw = math.atan2(2.0 * (x[6] * x[9] + x[7] * x[8]), 1.0 - 2.0 * (x[8] * x[8] + x[9] * x[9]))
    x[2] = 0.0
    x[3] = 0.0
    x[4] = 0.0
    x[5] = 0.0
    x[10] = 0.0
    x[11] = 0.0
    x[12] = 0.0
    x[6] = math.cos(0.5 * yaw)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * yaw)


def _wind_value(kind, wp, turb, t):  # noqa: ANN001
    if kind == 1:
        return wp[0]
    if kind == 2:
        return wp[0] * math.sin(2.0 * math.pi * wp[1] * t + wp[2]) + wp[3]
    if kind == 3:
        tau = t - wp[1]
        if tau < 0.0 or tau >= wp[2]:
            return 0.0
        edge = wp[2] - tau
        if not edge < tau:
            edge = tau
        if wp[3] > 0.0 and edge < wp[3]:
            return 0.5 * wp[0] * (1.0 - math.cos(math.pi * edge / wp[3]))
        return wp[0]
    if kind == 4:
        return turb
    return 0.0


def _metrics(t, xs, rs, us, n, e_arr, e_final, start_s, end_s, out):  # noqa: ANN001
    """mission.trace.Trace.metrics + mission.metrics.compute of the channels in ``xs`` (2, n)."""
    for c in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[c, k] = _NAN
    i0 = n
    for i in range(n):
        if t[i] >= start_s - _EPS_S:
            i0 = i
            break
    i1 = n
    for i in range(n):
        if t[i] >= end_s - _EPS_S:
            i1 = i
            break
    lead = 0 < i0 < n and t[i0] > start_s + _EPS_S
    j0 = i0 - 1 if lead else i0
    if i1 - j0 < 2:
        return
    e_end = e_arr[i1] if i1 < n else e_final
    rotor = _NAN
    if i0 < n:
        rotor = e_end - e_arr[i0]
    m = i1 - j0
    tt = np.empty(m)
    for k in range(m):
        tt[k] = t[j0 + k]
    if lead:
        tt[0] = start_s
    w = np.empty(m)
    for k in range(m - 1):
        w[k] = tt[k + 1] - tt[k]
        if w[k] <= 0.0:
            return
    w[m - 1] = end_s - tt[m - 1] if end_s > tt[m - 1] else w[m - 2]
    span = 0.0
    for k in range(m):
        span += w[k]
    t_ss = tt[0] + (1.0 - 0.2) * (tt[m - 1] + w[m - 1] - tt[0])
    for c in range(xs.shape[0]):
        x0 = xs[c, j0]
        sq = 0.0
        en = 0.0
        tv = 0.0
        tail_w = 0.0
        tail_e = 0.0
        tail_max = -1.0
        excursion = -1.0
        constant = True
        r0 = rs[c, j0]
        for k in range(m):
            e = xs[c, j0 + k] - rs[c, j0 + k]
            sq += e * e * w[k]
            u = us[c, j0 + k]
            en += u * u * w[k]
            if k > 0:
                tv += abs(u - us[c, j0 + k - 1])
            if tt[k] >= t_ss:
                tail_w += w[k]
                tail_e += e * w[k]
                if abs(e) > tail_max:
                    tail_max = abs(e)
            ex = abs(rs[c, j0 + k] - x0)
            if ex > excursion:
                excursion = ex
            if rs[c, j0 + k] != r0:
                constant = False
        if tail_max < 0.0:
            e = xs[c, i1 - 1] - rs[c, i1 - 1]
            tail_w = w[m - 1]
            tail_e = e * w[m - 1]
            tail_max = abs(e)
        out[c, 0] = math.sqrt(sq / span)
        out[c, 1] = tail_e / tail_w
        out[c, 2] = tail_max
        out[c, 3] = en
        out[c, 4] = tv
        out[c, 7] = rotor
        if excursion >= 1e-3:
            band = 0.02 * excursion
            last_out = -1
            for k in range(m - 1, -1, -1):
                if abs(xs[c, j0 + k] - rs[c, j0 + k]) > band:
                    last_out = k
                    break
            if last_out < 0:
                out[c, 5] = 0.0
            elif last_out < m - 1:
                out[c, 5] = tt[last_out + 1] - tt[0]
            if constant:
                direction = 1.0 if r0 > x0 else -1.0
                peak = -math.inf
                for k in range(m):
                    v = (xs[c, j0 + k] - r0) * direction
                    if v > peak:
                        peak = v
                out[c, 6] = (peak if peak > 0.0 else 0.0) / excursion


def _fly(law, gains, model, prm, wkind, wprm, worder, normals, n_sub, n_ctrl, n_late, rate_hz, warmup_s, total_s,
         seg_kind, seg_at, seg_val, seg_dur, seg_amp, seg_freq, seg_phase, seg_off, seg_has_off, seg_x0, nseg,
         ref0, out):  # noqa: ANN001
    """One draw: mission.inprocess.fly_ideal, its metrics into ``out`` (2, 8)."""
    x = np.zeros(18)
    x[6] = 1.0
    xn = np.zeros(18)
    k1 = np.zeros(18)
    k2 = np.zeros(18)
    k3 = np.zeros(18)
    k4 = np.zeros(18)
    tmp = np.zeros(18)
    sc = np.zeros(9)
    d0 = np.zeros(6)
    dm = np.zeros(6)
    d1 = np.zeros(6)
    turb = np.zeros(6)
    st = np.zeros((4, 8))
    refv = np.zeros((4, 3))
    tp = np.zeros(2)
    powers = model[16:18]
    plants = np.zeros((4, 6))
    cmd = np.zeros((4, ck.CMD_SIZE))
    u = np.zeros(4)
    applied = np.zeros(4)
    omega_applied = np.zeros(4)
    omega_u = np.zeros(4)
    wr = np.zeros(4)
    u_prev_set = False
    n_turb = 0
    calm = True
    for a in range(6):
        if worder[a] < 0:
            break
        calm = False
        if wkind[worder[a]] == 4:
            turb[worder[a]] = wprm[worder[a], 0] * normals[n_turb]
            n_turb += 1
    next_normal = n_turb
    wsame = -np.ones(6, dtype=np.int64)
    for a in range(6):
        ax = worder[a]
        if ax < 0:
            break
        for b in range(a):
            bx = worder[b]
            if wsame[ax] < 0 and wkind[ax] == wkind[bx] and wkind[ax] != 4 and wprm[ax, 0] == wprm[bx, 0] \
                    and wprm[ax, 1] == wprm[bx, 1] and wprm[ax, 2] == wprm[bx, 2] and wprm[ax, 3] == wprm[bx, 3]:
                wsame[ax] = bx
    on_ground = True
    _rest_on_ground(x)
    tt = np.empty(n_ctrl)
    xs = np.empty((2, n_ctrl))
    rs = np.empty((2, n_ctrl))
    us = np.empty((2, n_ctrl))
    es = np.empty(n_ctrl)
    full = law == ck.LAW_ITSMC3 or law == ck.LAW_SMC
    h = 1.0 / rate_hz
    dt_c = n_sub / rate_hz
    kf, arm, km = prm[5], prm[4], prm[6]
    step_no = 0
    for k in range(n_ctrl):
        t = k * dt_c
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        sp = 2.0 * (qw * qy - qz * qx)
        sp = sp if sp < 1.0 else 1.0
        sp = sp if sp > -1.0 else -1.0
        pitch = math.asin(sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        for c in range(4):
            _ref_at(c, t, seg_kind, seg_at, seg_val, seg_dur, seg_amp, seg_freq, seg_phase, seg_off, seg_has_off,
                    seg_x0, nseg, ref0, refv[c])
        dt = dt_c if k else 0.0
        # flight.step: rotor speed estimate, channel plants, the four channels
        omega_r = 0.0
        if u_prev_set and model[7] > 0.0:
            omega_r = ck.rotor_net_speed(u[0], u[1], u[2], u[3], model)
        ck.channel_plants(model, full, omega_r, x[2], x[5], roll, pitch, yaw, x[10], x[11], x[12], plants)
        for c in range(4):
            u[c] = ck.channel_step(law, gains[c], st[c], plants[c], refv[c, 0], refv[c, 1], refv[c, 2], dt, tp,
                                   powers, cmd[c])
        u_prev_set = True
        tt[k] = t
        xs[0, k] = x[2]
        xs[1, k] = roll
        rs[0, k] = refv[0, 0]
        rs[1, k] = refv[1, 0]
        us[0, k] = u[0]
        us[1, k] = u[1]
        es[k] = x[17]
        # step_wrench: the rotor speeds each wrench implies (the same every step it is held)
        _rotor_speeds(u, kf, arm, km, omega_u)
        for j in range(n_sub):
            late = j < n_late
            for i in range(4):
                wr[i] = applied[i] if late else u[i]
                x[13 + i] = omega_applied[i] if late else omega_u[i]
            # wind at the start, middle and end of the step, then advance it
            for i in range(6):
                d0[i] = 0.0
                dm[i] = 0.0
                d1[i] = 0.0
            if not calm:
                tw = step_no * h
                for a in range(6):
                    ax = worder[a]
                    if ax < 0:
                        break
                    if wsame[ax] >= 0:  # the same model as an earlier axis: the same values
                        d0[ax] = d0[wsame[ax]]
                        dm[ax] = dm[wsame[ax]]
                        d1[ax] = d1[wsame[ax]]
                        continue
                    d0[ax] = _wind_value(wkind[ax], wprm[ax], turb[ax], tw)
                    dm[ax] = _wind_value(wkind[ax], wprm[ax], turb[ax], tw + 0.5 * h)
                    d1[ax] = _wind_value(wkind[ax], wprm[ax], turb[ax], tw + h)
                for a in range(6):
                    ax = worder[a]
                    if ax < 0:
                        break
                    if wkind[ax] == 4:
                        sigma, tau_s = wprm[ax, 0], wprm[ax, 1]
                        aa = math.exp(-h / tau_s)
                        turb[ax] = aa * turb[ax] + sigma * math.sqrt(1.0 - aa * aa) * normals[next_normal]
                        next_normal += 1
            held = False
            if on_ground:
                bzz = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
                va = bzz * wr[0] / prm[0] - prm[11] - prm[10] / prm[0] * x[5] + d0[2]
                held = va <= 0.0
            _rk4(x, wr, prm, h, d0, dm, d1, k1, k2, k3, k4, tmp, sc, xn)
            if held:
                for i in range(13):
                    xn[i] = x[i]
            elif xn[2] < 0.0:
                _rest_on_ground(xn)
                held = True
            on_ground = held
            for i in range(18):
                x[i] = xn[i]
            step_no += 1
        for i in range(4):
            applied[i] = u[i]
            omega_applied[i] = omega_u[i]
    _metrics(tt, xs, rs, us, n_ctrl, es, x[17], warmup_s, total_s, out)


def _fly_batch(law, gains, model, prm, wkind, wprm, worder, normals, timing, rate_hz, warmup_s, total_s, seg_kind, seg_at,
               seg_val, seg_dur, seg_amp, seg_freq, seg_phase, seg_off, seg_has_off, seg_x0, nseg, ref0,
               out):  # noqa: ANN001
    for d in range(prm.shape[0]):
        _fly(law, gains, model, prm[d], wkind[d], wprm[d], worder[d], normals[d], timing[d, 0], timing[d, 1],
             timing[d, 2], rate_hz[d], warmup_s, total_s, seg_kind, seg_at, seg_val, seg_dur, seg_amp, seg_freq,
             seg_phase, seg_off, seg_has_off, seg_x0, nseg, ref0, out[d])


if njit is not None:
    _ref_at = njit(cache=True, error_model="numpy")(_ref_at)
    _stage_constants = njit(cache=True, error_model="numpy")(_stage_constants)
    _derivative = njit(cache=True, error_model="numpy")(_derivative)
    _rk4 = njit(cache=True, error_model="numpy")(_rk4)
    _rotor_speeds = njit(cache=True, error_model="numpy")(_rotor_speeds)
    _rest_on_ground = njit(cache=True, error_model="numpy")(_rest_on_ground)
    _wind_value = njit(cache=True, error_model="numpy")(_wind_value)
    _metrics = njit(cache=True, error_model="numpy")(_metrics)
    _fly = njit(cache=True, error_model="numpy")(_fly)
    _fly_batch = njit(cache=True, error_model="numpy")(_fly_batch)


# ----------------------------------------------------------------------------- packing (Python)
def _pack_references(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    refs = [scenario.references[c] for c in CHANNELS]
    n = max(1, max(len(r.segments) for r in refs))
    kind = np.zeros((4, n), dtype=np.int64)
    cols = [np.zeros((4, n)) for _ in range(9)]
    at, val, dur, amp, freq, phase, off, has_off, x0 = cols
    nseg = np.zeros(4, dtype=np.int64)
    ref0 = np.zeros(4)
    for c, r in enumerate(refs):
        nseg[c] = len(r.segments)
        ref0[c] = r.initial
        for i, s in enumerate(r.segments):
            kind[c, i] = _SEG_KIND[s.kind]
            at[c, i], val[c, i], dur[c, i] = s.at_s, s.value, s.duration_s
            amp[c, i], freq[c, i], phase[c, i] = s.amplitude, s.frequency_hz, s.phase_rad
            has_off[c, i] = 0.0 if s.offset is None else 1.0
            off[c, i] = 0.0 if s.offset is None else s.offset
            x0[c, i] = r._start_values[i]
    return (kind, at, val, dur, amp, freq, phase, off, has_off, x0, nseg, ref0)


def _pack_wind(scenario: Scenario, n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wind arrays of one draw; the turbulence normals drawn as the reference draws them."""
    wind = scenario.make_wind(np.random.default_rng(0))  # structure only; the normals come below
    kind = np.zeros(6, dtype=np.int64)
    prm = np.zeros((6, 4))
    order = -np.ones(6, dtype=np.int64)
    n_turb = 0
    for i, (name, model) in enumerate(wind.axes.items()):
        ax = dist.AXES.index(name)
        order[i] = ax
        kind[ax] = _WIND_KIND[type(model)]
        if isinstance(model, dist.Turbulence):
            prm[ax, :2] = (model.sigma, model.tau_s)
            n_turb += 1
        else:
            assert dataclasses.is_dataclass(model)  # the other kinds are dataclasses of numbers
            vals = [float(getattr(model, f.name)) for f in dataclasses.fields(model)]
            prm[ax, : len(vals)] = vals
    normals = np.random.default_rng(scenario.seed).standard_normal(n_turb * (n_steps + 1)) if n_turb else np.zeros(0)
    return kind, prm, order, normals


def fly_ideal_batch(scenarios: Sequence[Scenario], controller: str,
                    latencies_s: Sequence[float] | None = None) -> list[dict[str, Metrics]]:
    """Metrics (per channel of :data:`mission.trace.METRIC_CHANNELS`) of each scenario flown with
    ``controller`` on the ideal path, as :func:`mission.inprocess.fly_ideal` gives them.

    The scenarios must share references, measured window, gains and belief model
    (draws of one scenario); ``latencies_s`` [s] per scenario (default 0). One core: a sweep
    spreads its batches over processes.
    """
    if not scenarios:
        return []
    if controller not in ck.LAW:
        raise ValueError(f"unknown controller {controller!r} (known: {', '.join(ck.LAW)})")
    base = scenarios[0]
    gains_obj = base.gains(controller)
    for s in scenarios[1:]:
        if (s.timing.warmup_s, s.timing.duration_s) != (base.timing.warmup_s, base.timing.duration_s) \
                or s.gains(controller) != gains_obj or s.model != base.model:
            raise ValueError(f"{s.source}: a batch's draws must share the window, gains and model")
    gains = ck.gains_rows(tuple(getattr(gains_obj, ch) for ch in CHANNELS))
    model = ck.model_row(base.model)
    n = len(scenarios)
    prm = np.zeros((n, 12))
    timing = np.zeros((n, 3), dtype=np.int64)
    rate_hz = np.zeros(n)
    wkind = np.zeros((n, 6), dtype=np.int64)
    wprm = np.zeros((n, 6, 4))
    worder = np.zeros((n, 6), dtype=np.int64)
    normals_list = []
    lat = latencies_s if latencies_s is not None else [0.0] * n
    for d, s in enumerate(scenarios):
        p = s.true_vehicle
        prm[d] = (p.mass_kg, p.ixx_kg_m2, p.iyy_kg_m2, p.izz_kg_m2, p.arm_length_m, p.kf_n_s2, p.km_n_m_s2,
                  p.jr_kg_m2, p.drag_x_n_s_m, p.drag_y_n_s_m, p.drag_z_n_s_m, p.gravity_m_s2)
        n_sub = s.timing.physics_per_control
        dt_c = n_sub / s.timing.physics_rate_hz
        n_ctrl = round(s.timing.total_s / dt_c)
        timing[d] = (n_sub, n_ctrl, latency_steps(s.timing, lat[d]))
        rate_hz[d] = s.timing.physics_rate_hz
        wkind[d], wprm[d], worder[d], nrm = _pack_wind(s, n_sub * n_ctrl)
        normals_list.append(nrm)
    width = max(1, max(len(a) for a in normals_list))
    normals = np.zeros((n, width))
    for d, a in enumerate(normals_list):
        normals[d, : len(a)] = a
    out = np.zeros((n, len(METRIC_CHANNELS), len(METRIC_NAMES)))
    _fly_batch(ck.LAW[controller], gains, model, prm, wkind, wprm, worder, normals, timing, rate_hz,
               float(base.timing.warmup_s), float(base.timing.total_s), *_pack_references(base), out)
    results = []
    for d in range(n):
        # A non-finite metric is None, as in the JSON of the other paths, even where Metrics declares float.
        results.append({ch: Metrics(*(None if math.isnan(v) else float(v) for v in out[d, c]))  # type: ignore[arg-type]
                        for c, ch in enumerate(METRIC_CHANNELS)})
    return results
