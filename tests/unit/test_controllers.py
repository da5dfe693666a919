"""Behaviour of the channel controllers and their composition."""

import math

import pytest

from companion.control import flight, itsmc3, pid, smc
from companion.control.common import ChannelPlant, GainError, Reference

INF = float("inf")


def free_plant(x, v, u_lim=INF):
    """A double integrator x_ddot = u + d seen by the controller (f0 = 0, b0 = 1)."""
    return ChannelPlant(x=x, x_dot=v, f0=0.0, b0=1.0, u_min=-u_lim, u_max=u_lim)


def disturbance(t):
    """Bounded and Lipschitz: |d| <= 0.7, |d_dot| <= 0.5 pi + 0.6."""
    return 0.5 * math.sin(math.pi * t) + 0.2 * math.cos(3.0 * t)


def simulate(step, gains, state, x_ref, t_end=10.0, dt=1e-3, u_lim=INF, x0=0.0, sub=10):
    """Fly a disturbed double integrator; returns per-step (t, command, state) tuples."""
    x, v, t = x0, 0.0, 0.0
    out = []
    n = round(t_end / dt)
    for k in range(n):
        cmd, state = step(gains, state, free_plant(x, v, u_lim), x_ref(t), dt if k else 0.0)
        out.append((t, cmd, state))
        h = dt / sub
        for _ in range(sub):  # RK4 of x_ddot = u + d(t) with u held
            def f(tt, xx, vv, cmd=cmd):
                return vv, cmd.u + disturbance(tt)
            k1 = f(t, x, v)
            k2 = f(t + h / 2, x + h / 2 * k1[0], v + h / 2 * k1[1])
            k3 = f(t + h / 2, x + h / 2 * k2[0], v + h / 2 * k2[1])
            k4 = f(t + h, x + h * k3[0], v + h * k3[1])
            x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            t += h
    return out


GAINS = itsmc3.Itsmc3Gains(c1=1.0, c2=2.0, alpha=0.7, k1=5.0, k2=6.0, k3=2.0, eps=1e-3)


def test_corrected_itsmc3_reaches_s_and_s_dot_zero_in_finite_time_and_stays():
    out = simulate(itsmc3.step_corrected, GAINS, itsmc3.Itsmc3State(), lambda t: Reference(1.0))
    reached = None
    for t, cmd, _ in out:
        if abs(cmd.s) < 1e-6 and abs(cmd.s_dot) < 1e-4:
            reached = t if reached is None else reached
        else:
            reached = None  # left the set again: not yet converged for good
    assert reached is not None and reached < 3.0, f"s, s_dot stay near 0 only from t = {reached}"
    tail = [cmd for t, cmd, _ in out if t > 5.0]
    assert max(abs(c.e) for c in tail) < 1e-5
    # The twisting integral has learnt the disturbance: omega ~ -d(t).
    t_last, cmd_last, _ = out[-1]
    assert cmd_last.omega == pytest.approx(-disturbance(t_last), abs=0.02)


def test_corrected_law_is_finite_at_zero_error_where_the_exact_power_is_singular():
    for e_dot in (1.0, -3.0, 1e-9):
        cmd, _ = itsmc3.step_corrected(GAINS, itsmc3.Itsmc3State(), free_plant(0.0, e_dot), Reference(0.0), 0.0)
        assert math.isfinite(cmd.u)


def test_terminal_power_is_c1_at_the_band_edge_and_bounded_at_zero():
    alpha, eps = 0.7, 1e-3
    for e in (eps, -eps):
        inside = itsmc3.terminal_power(e * (1 - 1e-12), alpha, eps)
        outside = itsmc3.terminal_power(e, alpha, eps)
        assert inside[0] == pytest.approx(outside[0], rel=1e-9)
        assert inside[1] == pytest.approx(outside[1], rel=1e-9)
    value, slope = itsmc3.terminal_power(0.0, alpha, eps)
    assert value == 0.0 and slope == pytest.approx(0.5 * (3 - alpha) * eps ** (alpha - 1))
    assert itsmc3.terminal_power(0.25, alpha, eps)[0] == pytest.approx(0.25**alpha)


def test_paper_form_uses_the_printed_gain_ratio_squared():
    g = GAINS
    e = 0.2
    cmd, _ = itsmc3.step_paper(g, itsmc3.Itsmc3State(omega=0.0), free_plant(e, 0.0), Reference(0.0), 0.0)
    s_dot = g.c2 * e**g.alpha
    s = g.c1 * e
    xi = s_dot + g.k3 * s ** (2 / 3)
    expected = g.alpha * (g.c2 / g.c1) ** 2 * e ** (2 * g.alpha - 1) - g.k1 * xi**0.5
    assert cmd.u == pytest.approx(expected, rel=1e-12)


def test_surface_stays_continuous_across_a_reference_jump():
    def ref(t):
        return Reference(0.0 if t < 2.0 else 0.5)

    out = simulate(itsmc3.step_corrected, GAINS, itsmc3.Itsmc3State(), ref, t_end=2.2)
    before = next(c for t, c, _ in reversed(out) if t < 2.0)
    after = next(c for t, c, _ in out if t >= 2.0)
    assert abs(after.e - before.e) > 0.4  # the error did jump by 0.5...
    # ...the surface only moved by its own rate over that one 1 ms step (a jump would be c1 * 0.5).
    assert abs(after.s - before.s) <= 1.01 * abs(after.s_dot) * 1e-3 < 0.01


def test_without_start_on_surface_the_integral_starts_at_zero():
    g = itsmc3.Itsmc3Gains(start_on_surface=False)
    cmd, st = itsmc3.step_corrected(g, itsmc3.Itsmc3State(), free_plant(-5.0, 0.0), Reference(0.0), 0.0)
    assert cmd.s == pytest.approx(g.c1 * -5.0) and st.integral == 0.0


def test_itsmc3_integrators_do_not_wind_up_in_saturation():
    out = simulate(itsmc3.step_corrected, GAINS, itsmc3.Itsmc3State(), lambda t: Reference(20.0), t_end=6.0, u_lim=1.0)
    saturated_high = 0
    for (_, _, st_before), (_, cmd, st_after) in zip(out, out[1:]):
        if cmd.u_unsat > cmd.u:  # pushing against the upper limit
            saturated_high += 1
            assert st_after.omega <= st_before.omega
    assert saturated_high > 100


def test_smc_switches_by_sign_and_the_boundary_layer_smooths_it():
    g = smc.SmcGains(lam=2.0, k=1.5)
    up, _ = smc.step(g, smc.SmcState(), free_plant(0.1, 0.0), Reference(0.0), 0.001)
    down, _ = smc.step(g, smc.SmcState(), free_plant(-0.1, 0.0), Reference(0.0), 0.001)
    assert up.u == pytest.approx(-1.5) and down.u == pytest.approx(1.5)
    bl = smc.SmcGains(lam=2.0, k=1.5, boundary=1.0)
    small, _ = smc.step(bl, smc.SmcState(), free_plant(0.1, 0.0), Reference(0.0), 0.001)
    assert small.u == pytest.approx(-1.5 * 0.2)


def test_pid_integrator_is_clamped_and_frozen_in_saturation():
    g = pid.PidGains(kp_outer=1.0, kp=1.0, ki=10.0, kd=0.01, rate_max=1.0, i_max=2.0)
    st = pid.PidState()
    for _ in range(1000):
        _, st = pid.step(g, st, free_plant(0.0, 0.0), Reference(10.0), 0.01)
    assert st.integral == pytest.approx(2.0)
    st = pid.PidState()
    for _ in range(1000):
        _, st = pid.step(g, st, free_plant(0.0, 0.0, u_lim=0.5), Reference(10.0), 0.01)
    assert st.integral == 0.0


def test_pid_derivative_flies_through_a_rate_held_between_samples_without_a_kick():
    g = pid.PidGains(kd=0.05)
    every, held = pid.PidState(), pid.PidState()
    d_every, d_held = [], []
    for k in range(200):  # 4 ms steps, the rate ramps at 1 /s^2; held: a new rate every 40 ms
        rate = 0.004 * k
        c, every = pid.step(g, every, free_plant(0.0, rate), Reference(0.0), 0.004)
        d_every.append(every.deriv)
        c, held = pid.step(g, held, free_plant(0.0, 0.004 * (k - k % 10)), Reference(0.0), 0.004)
        d_held.append(held.deriv)
    assert d_every[-1] == pytest.approx(-0.05)
    assert max(abs(d) for d in d_held) == pytest.approx(0.05), "no kick: the change spread over its 40 ms"
    assert d_held[-1] == pytest.approx(-0.05)
    still = held
    for _ in range(30):  # 0.12 s without a change: the rate is constant, the derivative 0
        _, still = pid.step(g, still, free_plant(0.0, 0.004 * 190), Reference(0.0), 0.004)
    assert still.deriv == 0.0


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: itsmc3.Itsmc3Gains(alpha=1.0), r"Itsmc3Gains\.alpha must be in \(0\.5, 1\), got 1\.0"),
        (lambda: itsmc3.Itsmc3Gains(alpha=0.5), r"alpha must be in \(0\.5, 1\)"),
        (lambda: itsmc3.Itsmc3Gains(k1=0.0), r"Itsmc3Gains\.k1 must be a finite number > 0, got 0\.0"),
        (lambda: itsmc3.Itsmc3Gains(c2=float("nan")), r"Itsmc3Gains\.c2 must be a finite number > 0"),
        (lambda: smc.SmcGains(boundary=-1.0), r"SmcGains\.boundary must be a finite number >= 0"),
        (lambda: pid.PidGains(kp=-2.0), r"PidGains\.kp must be a finite number > 0"),
        (lambda: flight.FlightGains.default("itsmc3", {"z": {"k9": 1.0}}), r"gains\.z: unknown gain\(s\) k9"),
        (lambda: flight.FlightGains.default("itsmc3", {"roll": {"alpha": 2.0}}), r"gains\.roll: Itsmc3Gains\.alpha"),
        (lambda: flight.FlightGains.default("lqr"), r"unknown controller 'lqr'"),
        (lambda: flight.VehicleModel(mass_kg=0.0), r"VehicleModel\.mass_kg must be a finite number > 0"),
    ],
)
def test_bad_gains_are_rejected_with_the_field_and_range(make, message):
    with pytest.raises(GainError, match=message):
        make()


@pytest.mark.parametrize("name", flight.CONTROLLER_NAMES)
def test_every_controller_commands_hover_when_at_rest_on_the_reference(name):
    gains = flight.FlightGains.default(name)
    model = flight.VehicleModel()
    meas = flight.VehicleState(5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ref = flight.FlightReference(Reference(5.0), Reference(0.0))
    cmd, _ = flight.step(gains, model, flight.initial_state(gains), meas, ref, 0.0)
    # (sign(0) = 0, so conventional SMC too is exact at rest on its surface.)
    assert cmd.u[0] == pytest.approx(model.mass_kg * model.gravity_m_s2, rel=1e-9)
    assert cmd.u[1:] == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_thrust_is_tilt_compensated_and_limited():
    gains = flight.FlightGains.default("itsmc3")
    model = flight.VehicleModel()
    ref = flight.FlightReference(Reference(5.0), Reference(0.3))
    level = flight.VehicleState(5.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0)
    cmd, _ = flight.step(gains, model, flight.initial_state(gains), level, ref, 0.0)
    assert cmd.u[0] == pytest.approx(model.mass_kg * model.gravity_m_s2 / math.cos(0.3), rel=1e-9)
    far = flight.VehicleState(-50.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0)
    cmd, _ = flight.step(gains, model, flight.initial_state(gains), far, ref, 0.0)
    assert cmd.u[0] <= model.thrust_max_n


def _hold_error(gains, beta, amp, freq_hz, t_end=12.0, dt=0.004, sub=4):
    """Largest |e| over the last 20 % of a hold at 0 of ``x_ddot = beta u + amp sin(2 pi f t)``,
    flown by the corrected law believing ``b0 = 1`` at a 250 Hz control rate."""
    x, v, t, state, tail = 0.2, 0.0, 0.0, itsmc3.Itsmc3State(), 0.0
    w = 2.0 * math.pi * freq_hz
    for k in range(round(t_end / dt)):
        cmd, state = itsmc3.step_corrected(gains, state, free_plant(x, v), Reference(0.0), dt if k else 0.0)
        if t >= 0.8 * t_end:
            tail = max(tail, abs(cmd.e))
        h = dt / sub
        for _ in range(sub):
            def f(tt, vv, cmd=cmd):
                return vv, beta * cmd.u + amp * math.sin(w * tt)
            k1 = f(t, v)
            k2 = f(t + h / 2, v + h / 2 * k1[1])
            k3 = f(t + h / 2, v + h / 2 * k2[1])
            k4 = f(t + h, v + h * k3[1])
            x += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            t += h
    return tail


def test_the_default_altitude_gains_hold_the_declared_set_and_a_k2_below_its_bound_does_not():
    """Condition 1 of docs/controller-derivation.md: k2 beta_min > L. The declared set: effectiveness
    beta = b / b0 down to 1/1.3, a disturbance 1.0 sin(2 pi t), so L / beta_min = 2 pi * 1.3 = 8.2."""
    g = flight.DEFAULT_GAINS["itsmc3"]["z"]
    assert g.k2 * (1.0 / 1.3) > 2.0 * math.pi * 1.0
    held = _hold_error(g, beta=1.0 / 1.3, amp=1.0, freq_hz=1.0)
    assert held < 2e-3  # the declared target is 5e-3; the rest is the xi layer's residual
    # The same shape ratios (k1 / k2^(1/2), k3 / k2^(1/3)) at k2 = 4, below the bound: the
    # integrator cannot follow and the error is an order of magnitude larger.
    lam = 4.0 / g.k2
    weak = itsmc3.Itsmc3Gains(c1=g.c1, c2=g.c2, alpha=g.alpha, k1=g.k1 * lam**0.5, k2=g.k2 * lam,
                              k3=g.k3 * lam ** (1.0 / 3.0), eps=g.eps, xi_layer=g.xi_layer)
    assert _hold_error(weak, beta=1.0 / 1.3, amp=1.0, freq_hz=1.0) > 10.0 * held


def test_the_xi_layer_is_continuous_at_its_edge_with_a_finite_gain_inside():
    layer = 0.02
    g = itsmc3.Itsmc3Gains(c1=1.0, c2=1.0, alpha=0.7, k1=4.0, k2=10.0, k3=1.0, xi_layer=layer)
    bare = itsmc3.Itsmc3Gains(c1=1.0, c2=1.0, alpha=0.7, k1=4.0, k2=10.0, k3=1.0)
    def u_and_omega(gains, xi):
        # At e = 0 with the surface integral at 0: s = 0, s_dot = e_dot = xi.
        cmd, st = itsmc3._twisting(gains, itsmc3.Itsmc3State(phi_prev=0.0), free_plant(0.0, xi), 0.0, 0.0, xi,
                                   0.0, 0.004)
        return cmd.u, st.omega

    for xi in (layer, -layer, 1.0):  # at and beyond the edge: the bare law
        assert u_and_omega(g, xi) == pytest.approx(u_and_omega(bare, xi), rel=1e-12)
    u_small, om_small = u_and_omega(g, 1e-6)
    assert u_small == pytest.approx(-4.0 * 1e-6 / math.sqrt(layer), rel=1e-9)
    assert om_small == pytest.approx(-10.0 * 1e-6 / layer * 0.004, rel=1e-9)
    assert u_and_omega(bare, 1e-6)[0] == pytest.approx(-4.0 * 1e-3, rel=1e-9)  # sqrt: 20x the gain
    with pytest.raises(GainError, match=r"Itsmc3Gains\.xi_layer must be a finite number >= 0, got -0\.1"):
        itsmc3.Itsmc3Gains(xi_layer=-0.1)
