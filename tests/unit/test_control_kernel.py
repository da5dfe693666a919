"""The compiled controller (companion.control.kernel) gives flight.step's results bit for bit,
and deferring the identification update past the setpoint changes nothing the vehicle sees."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from companion import actuation
from companion.autopilots import ARDUPILOT, PX4
from companion.control import flight, kernel
from companion.control.common import Reference
from companion.frames import to_paper_frame
from companion.identification import IdentificationConfig
from companion.mission_file import from_mapping
from companion.tick import Counters, FlightComputer, Tick

pytestmark = pytest.mark.skipif(kernel.njit is None, reason="numba not importable")

MISSION = from_mapping({"name": "t", "timing": {"duration_s": 12.0},
                        "reference": {"z": [{"kind": "step", "value": 2.0}, {"kind": "step", "at_s": 3.0, "value": 3.0},
                                            {"kind": "sine", "at_s": 5.0, "amplitude": 0.5, "frequency_hz": 0.5}],
                                      "roll": [{"kind": "step", "at_s": 1.0, "value": 0.1},
                                               {"kind": "ramp", "at_s": 2.0, "value": -0.1, "duration_s": 1.0}]}})
G = MISSION.model.gravity_m_s2


def _random_gains(controller: str, rng: random.Random) -> flight.FlightGains:
    """The defaults with every field scaled at random (itsmc3: layer on or off, start on the surface or not)."""
    base = flight.FlightGains.default(controller)
    chans = {}
    for ch in flight.CHANNELS:
        g = getattr(base, ch)
        fields = {}
        for f in dataclasses.fields(g):
            v = getattr(g, f.name)
            if isinstance(v, bool):
                fields[f.name] = rng.random() < 0.7
            elif f.name == "alpha":
                fields[f.name] = rng.uniform(0.55, 0.95)
            elif f.name in ("xi_layer", "boundary"):
                fields[f.name] = rng.choice((0.0, rng.uniform(0.01, 0.3)))
            else:
                fields[f.name] = v * rng.uniform(0.3, 3.0)
        chans[ch] = type(g)(**fields)
    return flight.FlightGains(controller=controller, **chans)


def _random_state(rng: random.Random) -> flight.VehicleState:
    def small(scale: float) -> float:
        return rng.choice((0.0, rng.gauss(0.0, scale), rng.gauss(0.0, 1e-4 * scale)))  # 0, typical, inside eps
    return flight.VehicleState(rng.uniform(-1.0, 8.0), small(2.0), small(0.5), small(0.5), small(2.0), small(3.0),
                               small(3.0), small(3.0))


@pytest.mark.parametrize("controller", flight.CONTROLLER_NAMES)
@pytest.mark.parametrize("seed", [0, 1])
def test_the_kernel_step_equals_the_reference_on_random_states(controller, seed):
    rng = random.Random(seed)
    law = kernel.LAW[controller]
    for trial in range(20):
        gains = _random_gains(controller, rng)
        model = dataclasses.replace(flight.VehicleModel(), jr_kg_m2=rng.choice((0.0, 6e-5)),
                                    mass_kg=rng.uniform(0.5, 0.8))
        rows, mrow = kernel.gains_rows((gains.z, gains.roll, gains.pitch, gains.yaw)), kernel.model_row(model)
        ref_state = flight.initial_state(gains)
        state, new = np.zeros(kernel.STATE_SIZE), np.zeros(kernel.STATE_SIZE)
        refs = [Reference(rng.uniform(0, 5)), Reference(0.0), Reference(0.0), Reference(0.0)]
        for k in range(150):
            if rng.random() < 0.05:  # a jump of one reference
                c = rng.randrange(4)
                refs[c] = Reference(rng.uniform(-1, 5), rng.gauss(0, 1), rng.gauss(0, 1))
            ref = flight.FlightReference(*refs)
            meas = _random_state(rng)
            dt = 0.0 if k == 0 else rng.choice((0.004, 0.008, 0.0042, 0.2))
            want, ref_state = flight.step(gains, model, ref_state, meas, ref, dt)
            cmd = np.zeros((4, kernel.CMD_SIZE))
            kernel.flight_step(law, rows, mrow, state, new, tuple(meas), tuple(map(tuple, ref)), dt, cmd,
                               np.zeros((4, 6)), np.zeros(2))
            assert [tuple(c) for c in want.channels] == [tuple(r) for r in cmd.tolist()], (trial, k)
            assert want.u == tuple(cmd[:, 0])
            state, new = new, state
            assert tuple(state[kernel.U_PREV:kernel.U_PREV + 4]) == ref_state.u_prev
            for c, st in enumerate(ref_state.channels):
                row = state[c * kernel.CHANNEL_STATE:(c + 1) * kernel.CHANNEL_STATE]
                if controller.startswith("itsmc3"):
                    assert (row[0], row[1]) == (st.integral, st.omega)
                    assert row[3] == (st.phi_prev is not None) and (st.phi_prev is None or row[2] == st.phi_prev)
                elif controller == "pid":
                    assert (row[0], row[3], row[4]) == (st.integral, st.deriv, st.dt_since_rate_s)
                    assert row[1] == st.x_dot_prev


def _att_tick(k: int, z: float, vz: float, roll: float, p: float) -> Tick:
    meas = to_paper_frame((0.0, 0.0, -z), (0.0, 0.0, -vz), (roll, 0.0, 0.0), (p, 0.0, 0.0))
    return Tick(4 * k, meas, (roll, 0.0, 0.0), (p, 0.0, 0.0))


def _fly(fc: FlightComputer, settle_after: bool, seconds: float = 10.0, true_hover: float = 0.32) -> list[object]:
    """A vehicle that moves vertically and rolls (thrust per unit command g / true_hover, roll rate
    following the setpoint with a lag); every step's result and the end's identification."""
    z = vz = roll = p = 0.0
    out: list[object] = []
    for k in range(int(seconds / 0.004)):
        tick = _att_tick(k, z, vz, roll, p)
        landed = z <= 0.0 and k < 50
        if k % 400 == 399:
            res = fc.hold(tick, k * 0.004, 0.004, 0.004, landed, attitude_live=True)
        else:
            res = fc.step(tick, k * 0.004, 0.004 if k else 0.0, 0.004, landed)
        if settle_after:
            fc.settle()
        out.append(res)
        sp = res.setpoint
        vz += (G / true_hover * sp.thrust_norm - G) * 0.004
        z = max(0.0, z + vz * 0.004)
        p += (sp.rates_frd_rad_s[0] - p) * 0.1
        roll += p * 0.004
    out.append(fc.identified())
    out.append((fc.hover, fc.thrust_accel_m_s2, fc.effectiveness, fc.adoptions))
    return out


@pytest.mark.parametrize("autopilot", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])
@pytest.mark.parametrize("controller", ["itsmc3", "pid"])
def test_a_closed_loop_flight_is_the_same_compiled_or_not_deferred_or_not(autopilot, controller):
    """Identification on (the hover thrust given is wrong, so it adopts), holds, landed ticks,
    a step, a sine and a ramp of the references: the results equal to the last bit."""
    params = dict(autopilot.optional_params, MPC_THR_HOVER=0.25, MOT_THST_HOVER=0.25)

    def computer(compiled: bool, defer: bool) -> FlightComputer:
        fc = FlightComputer(MISSION, controller, 0.25, autopilot.actuation(params, MISSION.torque_scale_n_m),
                            Counters(), IdentificationConfig(effectiveness=True), compiled=compiled)
        fc.defer_identification = defer
        return fc

    want = _fly(computer(False, False), settle_after=False)
    assert want[-1][3], "identification adopted nothing: the test would not see a deferral's effect"
    for compiled, defer, settle in ((True, False, False), (True, True, True), (True, True, False), (False, True, True)):
        got = _fly(computer(compiled, defer), settle_after=settle)
        assert repr(got) == repr(want), (compiled, defer, settle)


def test_a_deferred_update_waits_for_settle():
    params = dict(PX4.optional_params, MPC_THR_HOVER=0.32)
    fc = FlightComputer(MISSION, None, 0.32, PX4.actuation(params, MISSION.torque_scale_n_m), Counters(),
                        IdentificationConfig())
    fc.defer_identification = True
    fc.step(_att_tick(0, 1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.004, False)
    assert fc._pending is not None
    fc.settle()
    assert fc._pending is None
    fc.settle()  # nothing pending: nothing happens
    assert fc._pending is None


def test_compiled_true_without_numba_is_refused(monkeypatch):
    monkeypatch.setattr(kernel, "njit", None)
    params = dict(PX4.optional_params, MPC_THR_HOVER=0.32)
    with pytest.raises(ValueError, match="compiled controller needs numba"):
        FlightComputer(MISSION, None, 0.32, PX4.actuation(params, MISSION.torque_scale_n_m), Counters(), compiled=True)
    fc = FlightComputer(MISSION, None, 0.32, PX4.actuation(params, MISSION.torque_scale_n_m), Counters())
    assert fc._kernel is None and math.isfinite(fc.step(_att_tick(0, 1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.004,
                                                        False).setpoint.thrust_norm)


def test_the_kernel_setpoint_equals_to_setpoint_on_random_inputs():
    rng = random.Random(3)
    for trial in range(300):
        d = actuation.RateLoopModel()
        loop = actuation.RateLoopModel(
            p=tuple(v * rng.uniform(0.3, 3) for v in d.p), i=tuple(rng.choice((0.0, v * rng.uniform(0.3, 3))) for v in d.i),
            d=tuple(rng.choice((0.0, v)) for v in d.d), ff=tuple(rng.choice((0.0, 0.1)) for _ in range(3)),
            k=tuple(v * rng.uniform(0.5, 2) for v in d.k), int_lim=tuple(rng.choice((0.0, v)) for v in d.int_lim),
            rate_max_rad_s=d.rate_max_rad_s, torque_scale_n_m=d.torque_scale_n_m,
            yaw_torque_cutoff_hz=rng.choice((0.0, 2.0, 30.0)))
        thrust = actuation.ThrustModel(max_thrust_n=rng.uniform(8, 30), thrust_min_norm=rng.choice((0.0, 0.1)))
        inertia = (rng.uniform(5e-3, 1e-2), rng.uniform(5e-3, 1e-2), rng.uniform(1e-2, 2e-2))
        rows, kthrust = kernel.rate_loop_rows(loop), np.array([thrust.max_thrust_n, thrust.thrust_min_norm,
                                                                thrust.thrust_max_norm])
        st = actuation.ActuationState()
        for k in range(40):
            scale = rng.choice((0.01, 0.3, 5.0))  # small, typical, beyond the rate limits
            u = (rng.uniform(-2, 40), rng.gauss(0, scale), rng.gauss(0, scale), rng.gauss(0, 0.1 * scale))
            w = (rng.gauss(0, 2), rng.gauss(0, 2), rng.gauss(0, 2))
            dt, landed = rng.choice((0.004, 0.0042, 0.02)), rng.random() < 0.1
            want, want_st = actuation.to_setpoint(u, w, inertia, thrust, loop, st, dt, landed)
            out = np.zeros(8)
            kernel.px4_setpoint(*u, *w, *st.integral, st.yaw_torque_lp, np.array(inertia), kthrust, rows, dt, landed, out)
            o = out.tolist()
            got = (actuation.Setpoint(o[0], (o[1], o[2], o[3])), actuation.ActuationState((o[4], o[5], o[6]), o[7]))
            assert repr(got) == repr((want, want_st)), (trial, k)
            st = want_st


def test_integers_and_plain_tuples_are_converted_not_compiled_anew():
    """The entry points have declared signatures: an integer where a float belongs (a mission's
    ``value = 2``) converts; it neither compiles a second version mid-flight nor changes a result."""
    gains = flight.FlightGains.default("itsmc3")
    rows, mrow = kernel.gains_rows((gains.z, gains.roll, gains.pitch, gains.yaw)), kernel.model_row(flight.VehicleModel())
    outs = []
    for meas, ref in (((1, 0, 0, 0, 0, 0, 0, 0), ((2, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0))),
                      ((1.0,) + (0.0,) * 7, ((2.0, 0.0, 0.0),) + ((0.0, 0.0, 0.0),) * 3)):
        cmd, new = np.zeros((4, kernel.CMD_SIZE)), np.zeros(kernel.STATE_SIZE)
        kernel.flight_step(kernel.LAW_ITSMC3, rows, mrow, np.zeros(kernel.STATE_SIZE), new, meas, ref, 0, cmd,
                           np.zeros((4, 6)), np.zeros(2))
        outs.append((cmd.tolist(), new.tolist()))
    assert outs[0] == outs[1]
    assert len(kernel.flight_step.signatures) == 1 and len(kernel.px4_setpoint.signatures) == 1
