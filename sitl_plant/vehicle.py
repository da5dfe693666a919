"""The simulated vehicle: state, fixed-step integration, wind and ground contact.

Pure math: simulated time is a number advanced by :meth:`Vehicle.step`; nothing
here reads a clock or touches the network.

The wind runs on its own clock, which starts at ``wind_start_s`` (simulated time;
the emulated autopilot sets it when the vehicle arms), so a disturbance such as
the paper's ``0.5 sin(pi t)`` has the same phase relative to the flight however
long the vehicle sat on the ground before.

Ground contact (the ground is the plane z = 0): a vehicle resting on it stays there,
level and still, while the vertical acceleration that thrust, gravity and wind would
give is not positive; it lifts off once thrust exceeds weight. A vehicle that would
end a step below the ground touches down: height and velocity are zeroed, the
attitude is levelled (yaw kept) and the rates stop, so it never falls through.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sitl_plant import dynamics as dyn
from sitl_plant import kernel
from sitl_plant.airframe import ParameterError, QuadParams
from sitl_plant.disturbance import Wind

_NO_COMMAND = (0.0, 0.0, 0.0, 0.0)


def check_step(params: QuadParams, dt_s: float) -> None:
    """Raise :class:`ParameterError` unless RK4 at step ``dt_s`` [s] integrates ``params``' rotor lag well.

    The rotor speed is a first-order lag; classical RK4 is unstable on it for
    ``dt_s / motor_tau_s`` above about 2.79 and inaccurate well before, so the step
    may not exceed the rotor time constant.
    """
    if dt_s > params.motor_tau_s:
        raise ParameterError(f"motor_tau_s ({params.motor_tau_s:g} s) must be at least the physics step "
                             f"({dt_s:g} s): a shorter rotor lag makes the fixed-step integration diverge")


class Vehicle:
    """A quadrotor integrated with RK4 at a fixed step ``dt_s`` (default 1 ms)."""

    def __init__(
        self,
        params: QuadParams,
        wind: Wind | None = None,
        dt_s: float = 1e-3,
        state: Sequence[float] | None = None,
        wind_start_s: float | None = 0.0,
    ) -> None:
        if not 0.0 < dt_s <= 0.01:
            raise ValueError(f"dt_s must be in (0, 0.01] s, got {dt_s}")
        self.dt_s = dt_s
        self.params = params
        self.wind = wind or Wind()
        self.t_s = 0.0
        self.steps = 0
        self.wind_start_s = wind_start_s
        """Simulated time at which the wind clock reads 0; None keeps the air calm."""
        self._wind_pending: list[tuple[dyn.Vec6, dyn.Vec6, dyn.Vec6]] = []
        self._calm = np.zeros((4, 3, 6))
        self._wind_terms: np.ndarray | None = None
        self._wind_terms_of: Wind | None = None
        """The wind :attr:`_wind_terms` were made from (they are remade when :attr:`wind` is replaced)."""
        self.x = list(state) if state is not None else dyn.initial_state()
        if len(self.x) != dyn.STATE_SIZE:
            raise ValueError(f"state must have {dyn.STATE_SIZE} entries, got {len(self.x)}")
        self.rotor_efficiency: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
        self._kernel_prm: np.ndarray | None = None
        self._kernel_prm_of: tuple[QuadParams, tuple[float, float, float, float]] | None = None
        """Per-rotor thrust and torque factor in [0, 1] (a fault; 1: nominal)."""
        self.accel_m_s2 = (0.0, 0.0, 0.0)
        """World acceleration over the last step [m/s^2] (finite difference of velocity)."""
        self.on_ground = self.x[dyn.Z] <= 0.0 and self.x[dyn.VZ] <= 0.0
        if self.on_ground:
            self._rest_on_ground(self.x)

    @property
    def params(self) -> QuadParams:
        """The vehicle's physical parameters (checked against the step when set)."""
        return self._params

    @params.setter
    def params(self, value: QuadParams) -> None:
        check_step(value, self.dt_s)
        self._params = value

    def step(self, omega_cmd: Sequence[float]) -> None:
        """Advance one step with rotor speed commands ``omega_cmd`` [rad/s] held."""
        self._advance(omega_cmd, None)

    def step_wrench(self, wrench: Sequence[float]) -> None:
        """Advance one step applying ``wrench`` = (U1 [N], U2, U3, U4 [N m]) directly.

        Ideal actuation as in the paper's own simulation: no rotor lag or speed
        limits. The rotor speeds are set to those the wrench implies (negative
        squared speeds read as 0) so the gyroscopic term and the rotor energy
        remain defined.
        """
        x = self.x
        for i, w in enumerate(dyn.inverse_mixer_squared(wrench, self.params)):
            x[dyn.W1 + i] = math.sqrt(w) if w > 0.0 else 0.0
        self._advance(_NO_COMMAND, wrench)

    def _advance(self, omega_cmd: Sequence[float], wrench: Sequence[float] | None) -> None:
        h = self.dt_s
        x = self.x
        thrust = None if wrench is None else wrench[0]
        timed = self._timed_wind(1) if kernel.AVAILABLE else None
        if timed is not None:
            held = self.on_ground and dyn.vertical_acceleration(x, self.params, float(timed[0, 0, 2]), thrust) <= 0.0
            xn = self._compiled_rk4_step(x, omega_cmd, wrench, timed[0])
        else:
            d0, dm, d1 = self._wind_pending.pop(0) if self._wind_pending else self._wind_sample(self.steps)
            held = self.on_ground and dyn.vertical_acceleration(x, self.params, d0[2], thrust) <= 0.0
            if kernel.AVAILABLE:
                xn = self._compiled_rk4_step(x, omega_cmd, wrench, np.array((d0, dm, d1)))
            else:
                xn = dyn.rk4_step(x, omega_cmd, self.params, h, d0, dm, d1, wrench, self.rotor_efficiency)
        if held:
            # The ground carries the vehicle: only the rotors (and their energy) evolve.
            xn[: dyn.W1] = x[: dyn.W1]
        elif xn[dyn.Z] < 0.0:
            self._rest_on_ground(xn)
            held = True
        self.on_ground = held
        inv_h = 1.0 / h
        self.accel_m_s2 = ((xn[dyn.VX] - x[dyn.VX]) * inv_h, (xn[dyn.VY] - x[dyn.VY]) * inv_h,
                           (xn[dyn.VZ] - x[dyn.VZ]) * inv_h)
        self.x = xn
        self.steps += 1
        self.t_s = self.steps * h

    def _compiled_rk4_step(self, x: list[float], omega_cmd: Sequence[float], wrench: Sequence[float] | None,
                           wind: np.ndarray) -> list[float]:
        """:func:`sitl_plant.dynamics.rk4_step` in :mod:`sitl_plant.kernel`: the same floats, about 3x faster
        (4 us against 12 us a step, the conversions to and from arrays included). ``wind``: the step's
        disturbance at its start, middle and end (3, 6)."""
        p = self._params
        eff = self.rotor_efficiency
        of = self._kernel_prm_of
        if of is None or of[0] is not p or of[1] != eff:
            self._kernel_prm = kernel.physics_params(p, eff)
            self._kernel_prm_of = (p, eff)
        xn = np.empty(dyn.STATE_SIZE)
        assert kernel.rk4_step is not None
        kernel.rk4_step(np.array(x), np.array(omega_cmd if wrench is None else wrench, dtype=float), wrench is not None,
                        self._kernel_prm, self.dt_s, wind, xn)
        return xn.tolist()

    def _wind_sample(self, step: int) -> tuple[dyn.Vec6, dyn.Vec6, dyn.Vec6]:
        """Disturbance at the start, middle and end of step number ``step``; advances the wind."""
        w = self.wind
        h = self.dt_s
        tw = None if w.is_calm else self._wind_time(step)
        if tw is None:
            return dyn.NO_DISTURBANCE, dyn.NO_DISTURBANCE, dyn.NO_DISTURBANCE
        sample = (w.accel(tw), w.accel(tw + 0.5 * h), w.accel(tw + h))
        w.advance(tw, h)
        return sample

    def _wind_time(self, step: int) -> float | None:
        """The wind clock at step number ``step`` [s], or None before it starts.

        Counted in whole steps since the wind started, so it is the same float
        whenever (in simulated time) the wind was started.
        """
        t0 = self.wind_start_s
        if t0 is None:
            return None
        k = step - round(t0 / self.dt_s)
        return k * self.dt_s if k >= 0 else None

    @property
    def wind_now(self) -> tuple[float, float, float, float, float, float]:
        """The disturbance accelerations at the current time (zeros before the wind starts)."""
        tw = None if self.wind.is_calm else self._wind_time(self.steps)
        return dyn.NO_DISTURBANCE if tw is None else self.wind.accel(tw)

    def wind_samples(self, n: int) -> np.ndarray:
        """The disturbance of the next ``n`` steps, shape (n, 3, 6), without consuming them.

        A wind that is a pure function of time is computed in one compiled call
        (:func:`sitl_plant.kernel.wind_samples`). Any other (turbulence) is sampled step by step, and
        the samples stay pending, in order, until :meth:`commit_steps` or the next steps
        consume them, so it draws each step once.
        """
        timed = self._timed_wind(n)
        if timed is not None:
            return timed
        pending = self._wind_pending
        while len(pending) < n:
            pending.append(self._wind_sample(self.steps + len(pending)))
        return np.array(pending[:n], dtype=float)

    def _timed_wind(self, n: int) -> np.ndarray | None:
        """The disturbance of the next ``n`` steps (n, 3, 6) when nothing needs drawing for it: calm air,
        or (compiled) a wind that is a pure function of time with no samples pending. None otherwise."""
        if self.wind.is_calm or self.wind_start_s is None:
            if len(self._calm) < n:
                self._calm = np.zeros((n, 3, 6))
            return self._calm[:n]
        if self._wind_pending or kernel.wind_samples is None:
            return None
        if self._wind_terms_of is not self.wind:
            self._wind_terms = self.wind.terms()
            self._wind_terms_of = self.wind
        if self._wind_terms is None:
            return None
        out = np.empty((n, 3, 6))
        kernel.wind_samples(self._wind_terms, self.steps - round(self.wind_start_s / self.dt_s), self.dt_s, out)
        return out

    def commit_steps(self, k: int, state: list[float], accel: tuple[float, float, float]) -> None:
        """Accept ``k`` airborne steps computed elsewhere (the compiled kernel)."""
        del self._wind_pending[:k]
        self.x = state
        self.on_ground = False
        self.accel_m_s2 = accel
        self.steps += k
        self.t_s = self.steps * self.dt_s

    def run(self, omega_cmd: Sequence[float], duration_s: float) -> None:
        """Hold ``omega_cmd`` for ``duration_s`` (rounded to whole steps)."""
        for _ in range(round(duration_s / self.dt_s)):
            self.step(omega_cmd)

    @staticmethod
    def _rest_on_ground(x: list[float]) -> None:
        yaw = math.atan2(2.0 * (x[dyn.QW] * x[dyn.QZ] + x[dyn.QX] * x[dyn.QY]),
                         1.0 - 2.0 * (x[dyn.QY] ** 2 + x[dyn.QZ] ** 2))
        x[dyn.Z] = 0.0
        x[dyn.VX] = x[dyn.VY] = x[dyn.VZ] = 0.0
        x[dyn.P] = x[dyn.Q] = x[dyn.R] = 0.0
        x[dyn.QW], x[dyn.QX], x[dyn.QY], x[dyn.QZ] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)

    # Read-outs -----------------------------------------------------------------
    @property
    def position_m(self) -> tuple[float, float, float]:
        return self.x[dyn.X], self.x[dyn.Y], self.x[dyn.Z]

    @property
    def velocity_m_s(self) -> tuple[float, float, float]:
        return self.x[dyn.VX], self.x[dyn.VY], self.x[dyn.VZ]

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        return dyn.euler_from_quaternion(self.x[dyn.QW], self.x[dyn.QX], self.x[dyn.QY], self.x[dyn.QZ])

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return self.x[dyn.QW], self.x[dyn.QX], self.x[dyn.QY], self.x[dyn.QZ]

    @property
    def rates_rad_s(self) -> tuple[float, float, float]:
        return self.x[dyn.P], self.x[dyn.Q], self.x[dyn.R]

    @property
    def rotor_speeds_rad_s(self) -> tuple[float, float, float, float]:
        return self.x[dyn.W1], self.x[dyn.W2], self.x[dyn.W3], self.x[dyn.W4]

    @property
    def rotor_energy_j(self) -> float:
        """Mechanical energy the rotors have delivered since the start [J]."""
        return self.x[dyn.E_ROTOR]
