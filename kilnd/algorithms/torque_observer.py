"""RISE observer of the kiln load torque at the motor shaft (thesis eqs 52-62, errata 5, 6, 10).

Sign choice.  The thesis estimates the motor torque T_m from the speed with the load treated as
known.  On a PMDC drive the motor torque is measured (kt * i_a from the armature current sensor)
and the load (burden friction, bearings, kiln imbalance) is the unknown, so the roles swap:

    plant     J dw/dt    = T_motor - B w - T_load
    observer  J dwhat/dt = T_motor - B w - T_loadhat
    e = w - what,  e' = (T_loadhat - T_load)/J,  s = e' + e/tau

e' now carries +T_loadhat (the thesis has -T_mhat), so the RISE update carries a minus sign:

    T_loadhat' = -J [(k1+1) s + k2 sgn(e)]
    T_loadhat  = T0 - J [(k1+1)(e - e(t0) + (1/tau) int e) + k2 int sgn(e)]

which gives e'' + a e' + (a/tau) e = -T_load'/J - k2 sgn(e), a = k1+1.  rise.py has the
sampled-loop bound dt*a*(2 + dt/tau) < 4 and critically_damped_gains(w) -> (k1, tau).  Speed noise
reaches the estimate with gain J*a: pick a from the speed-noise level, not only from the speed.

J is the inertia seen at the motor shaft, J_eq = J_m + J_o/n^2 (eq 49, erratum 6); T_load is at the
motor shaft too (multiply by n for the kiln shell).  Pure-float code: it runs at up to 1 kHz.

Gaps.  While the motor torque (the armature current) is lost the caller does not step the
observer: a held current is a wrong input that it would read as a change of load.  The first
step after the gap is over the true elapsed time, with the inputs averaged over it as always,
unless it is longer than the sampled loop takes stably (max_step_s, the Jury bound
a dt (2 + dt/tau) < 4): then the observer restarts at the new sample from its last estimate (the
load moves slowly; the observer's memory, convergence_s, is a fraction of a second).
convergence_s (rise.convergence_time) is how long the estimate takes to settle after a restart.
"""

from __future__ import annotations

import math

from kilnd.algorithms.rise import convergence_time


class LoadTorqueObserver:
    """Load torque (N m, at the motor shaft) from measured shaft speed and motor torque."""

    def __init__(self, j_eq: float, k1: float, k2: float, tau: float, b_visc: float = 0.0) -> None:
        if not (j_eq > 0.0 and k1 > -1.0 and k2 >= 0.0 and tau > 0.0 and b_visc >= 0.0):
            raise ValueError("need j_eq > 0, k1 > -1, k2 >= 0, tau > 0, b_visc >= 0")
        self.j_eq = float(j_eq)
        self.a = float(k1) + 1.0
        self.k2 = float(k2)
        self.inv_tau = 1.0 / float(tau)
        self.b_visc = float(b_visc)
        self.restarted = False  # the last step restarted the observer (a gap too long to bridge)
        self._derive()
        self.reset(0.0)

    def _derive(self) -> None:
        tau = 1.0 / self.inv_tau
        self.convergence_s = convergence_time(self.a - 1.0, tau)
        # the longest step with a dt (2 + dt/tau) < 4: dt = tau (sqrt(1 + 4/(a tau)) - 1)
        self.max_step_s = tau * (math.sqrt(1.0 + 4.0 / (self.a * tau)) - 1.0)

    def reset(self, omega: float, torque0: float = 0.0) -> None:
        """Start with what := omega (e(t0) = 0), T_loadhat := torque0 and empty integrals."""
        self.omega_hat = float(omega)
        self.torque_hat = float(torque0)
        self.e = 0.0
        self._t0 = float(torque0)
        self._int_e = 0.0
        self._int_sgn = 0.0
        self._prev_omega: float | None = None
        self._prev_torque = 0.0

    def set_gains(self, k1: float | None = None, k2: float | None = None) -> None:
        """New gains from the next step, without a jump in the estimate: t0 absorbs the change."""
        a_new = self.a if k1 is None else float(k1) + 1.0
        k2_new = self.k2 if k2 is None else float(k2)
        x = self.e + self._int_e * self.inv_tau
        self._t0 -= self.j_eq * ((self.a - a_new) * x + (self.k2 - k2_new) * self._int_sgn)
        self.a, self.k2 = a_new, k2_new
        self._derive()

    def step(self, omega_meas: float, motor_torque: float, dt: float) -> float:
        """Advance by dt (the time since the last step, a gap included) with the new samples;
        returns the load-torque estimate (N m)."""
        self.restarted = restarted = dt >= self.max_step_s
        if restarted:
            self.reset(omega_meas, self.torque_hat)
            self._prev_omega, self._prev_torque = omega_meas, motor_torque
            return self.torque_hat
        prev_omega = self._prev_omega
        if prev_omega is None:
            prev_omega, prev_torque = omega_meas, motor_torque
        else:
            prev_torque = self._prev_torque
        # Measured inputs averaged over the step (both ends known); the estimate is held.
        tm = 0.5 * (prev_torque + motor_torque)
        w = 0.5 * (prev_omega + omega_meas)
        self._prev_omega, self._prev_torque = omega_meas, motor_torque
        j = self.j_eq
        self.omega_hat = omega_hat = self.omega_hat + dt * (tm - self.b_visc * w - self.torque_hat) / j
        e = omega_meas - omega_hat
        self.e = e
        self._int_e = int_e = self._int_e + dt * e
        self._int_sgn = int_sgn = self._int_sgn + dt * (1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0))
        self.torque_hat = torque = self._t0 - j * (self.a * (e + int_e * self.inv_tau) + self.k2 * int_sgn)
        return torque
