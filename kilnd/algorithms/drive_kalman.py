"""DriveKalman - load torque at the motor shaft from the measured speed and the motor torque k_t i_a
(two states, pure-float step for 1 kHz).

Measured figures of both (step cost, accuracy in the scenarios of tests/test_alg_kalman.py, the
comparison with RISE) are in docs/benchmarks.md, "Kalman filter scenarios".
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Literal

import numpy as np

from kilnd.algorithms.linalg import discretize_foh, discretize_noise, steady_state_kalman

__all__ = ["DriveKalman"]

_CACHE = 8
_DT_GRID = math.log(1.02)  # off-nominal dt quantised to 2 % steps (model dt within 1 %)


class DriveKalman:
    """Load torque (N m at the motor shaft) from measured speed and motor torque k_t i_a.

        J dw/dt = T_motor - B w - T_load,  T_load' = w (density q_torque),  y = w + v

    j_eq (kg m2) and b_visc (N m s/rad) at the motor shaft; dt nominal sample time (s);
    sigma_omega speed-measurement noise std (rad/s, > 0); q_torque load random-walk density
    ((N m)^2/s: q_torque_from_change, q_torque_for_bandwidth); sigma_motor_torque optional noise
    of the measured motor torque (N m).

    input_hold: how the motor torque runs between the samples k and k+1.  "next" (default): at
    the value sampled at k+1 - a current-mode amplifier settles the current commanded at k well
    within the step (its loop crosses over near 1 kHz), so the current sampled at k+1 is the one
    that flowed; "linear": a ramp between the samples; "previous": held at the sample k.  At
    100 Hz with a 2 Hz speed loop after a load step, "linear" leaves a lag of dT_m/dt * dt/2
    (~5 % of full load for 160 ms), "next" none.

    Steady state: the gain is the steady-state gain at the nominal dt (precomputed floats; a dt
    more than dt_tolerance off selects a cached model for it).  The 2x2 covariance is carried
    only off the steady state: after reset(..., torque_std0=...) (time-varying gain: a fast
    start from an unknown load) and after a skipped (non-finite) speed sample, until it is back
    within 1e-6 of the steady state.  Attributes: torque_hat, omega_hat, torque_std, omega_std;
    gain (k_omega, k_torque) at the nominal dt; bandwidth_rad_s (natural frequency of the
    steady-state error dynamics).
    """

    def __init__(
        self,
        j_eq: float,
        b_visc: float,
        dt: float,
        sigma_omega: float,
        q_torque: float,
        *,
        sigma_motor_torque: float = 0.0,
        input_hold: Literal["next", "linear", "previous"] = "next",
        dt_tolerance: float = 0.1,
    ) -> None:
        if not (
            j_eq > 0.0
            and b_visc >= 0.0
            and dt > 0.0
            and sigma_omega > 0.0
            and q_torque > 0.0
            and sigma_motor_torque >= 0.0
            and 0.0 <= dt_tolerance < 1.0
        ):
            raise ValueError(
                "need j_eq > 0, b_visc >= 0, dt > 0, sigma_omega > 0, q_torque > 0,"
                " sigma_motor_torque >= 0, 0 <= dt_tolerance < 1"
            )
        if input_hold not in ("next", "linear", "previous"):
            raise ValueError("input_hold must be 'next', 'linear' or 'previous'")
        self.j_eq, self.b_visc = float(j_eq), float(b_visc)
        self.dt = float(dt)
        self.sigma_omega, self.q_torque = float(sigma_omega), float(q_torque)
        self.sigma_motor_torque = float(sigma_motor_torque)
        self.input_hold = input_hold
        self.dt_tolerance = float(dt_tolerance)
        self._r = self.sigma_omega**2
        self._cache: OrderedDict[float, tuple[float, ...]] = OrderedDict()
        self._nominal = self._coefficients(self.dt)
        self._use(self._nominal, self.dt * (1.0 - dt_tolerance), self.dt * (1.0 + dt_tolerance))
        self.reset(0.0)

    def _coefficients(self, dt: float) -> tuple[float, ...]:
        c = self._cache.get(dt)
        if c is not None:
            self._cache.move_to_end(dt)
            return c
        j, b = self.j_eq, self.b_visc
        ac = np.array([[-b / j, -1.0 / j], [0.0, 0.0]])
        bc = np.array([[1.0 / j], [0.0]])
        f, g0, g1 = discretize_foh(ac, bc, dt)
        if self.input_hold == "next":
            g0, g1 = np.zeros_like(g0), g0 + g1
        elif self.input_hold == "previous":
            g0, g1 = g0 + g1, np.zeros_like(g1)
        qd = discretize_noise(ac, np.diag([0.0, self.q_torque]), dt)
        st = self.sigma_motor_torque
        qd = qd + st * st * (g0 @ g0.T + g1 @ g1.T)
        h = np.array([[1.0, 0.0]])
        k, _, p = steady_state_kalman(f, h, qd, np.array([[self._r]]))
        c = (
            float(f[0, 0]),
            float(f[0, 1]),
            float(f[1, 0]),
            float(f[1, 1]),
            float(g0[0, 0]),
            float(g1[0, 0]),
            float(g0[1, 0]),
            float(g1[1, 0]),
            float(k[0, 0]),
            float(k[1, 0]),
            float(qd[0, 0]),
            float(qd[0, 1]),
            float(qd[1, 1]),
            float(p[0, 0]),
            float(p[0, 1]),
            float(p[1, 1]),
        )
        self._cache[dt] = c
        if len(self._cache) > _CACHE:
            self._cache.popitem(last=False)
        return c

    def _use(self, c: tuple[float, ...], lo: float, hi: float) -> None:
        (
            self._f00,
            self._f01,
            self._f10,
            self._f11,
            self._g00,
            self._g01,
            self._g10,
            self._g11,
            self._k0,
            self._k1,
            self._q00,
            self._q01,
            self._q11,
            self._s00,
            self._s01,
            self._s11,
        ) = c
        self._dt_lo, self._dt_hi = lo, hi
        self._ss_torque_std = math.sqrt(self._s11)
        self._ss_omega_std = math.sqrt(self._s00)

    @property
    def gain(self) -> tuple[float, float]:
        """Steady-state gain (k_omega, k_torque) at the nominal dt."""
        return self._nominal[8], self._nominal[9]

    @property
    def bandwidth_rad_s(self) -> float:
        """Natural frequency of the steady-state error dynamics at the nominal dt (rad/s)."""
        f = np.array([[self._nominal[0], self._nominal[1]], [self._nominal[2], self._nominal[3]]])
        k = np.array([[self._nominal[8]], [self._nominal[9]]])
        z = np.linalg.eigvals((np.eye(2) - k @ np.array([[1.0, 0.0]])) @ f)
        return float(np.max(np.abs(np.log(z.astype(complex))))) / self.dt

    def reset(self, omega: float, torque0: float = 0.0, torque_std0: float | None = None) -> None:
        """Start at omega_hat = omega, torque_hat = torque0.  torque_std0 None: on the
        steady-state gain from the start; a std (N m): the covariance starts at
        diag(sigma_omega^2, torque_std0^2) and the time-varying gain converges from it."""
        self.omega_hat = float(omega)
        self.torque_hat = float(torque0)
        self._u_prev: float | None = None
        if torque_std0 is None:
            self._at_ss = True
            self._p00, self._p01, self._p11 = self._s00, self._s01, self._s11
        else:
            if not torque_std0 > 0.0:
                raise ValueError("torque_std0 must be > 0")
            self._at_ss = False
            self._p00, self._p01, self._p11 = self._r, 0.0, float(torque_std0) ** 2
        self.torque_std = math.sqrt(self._p11)
        self.omega_std = math.sqrt(self._p00)

    @property
    def at_steady_state(self) -> bool:
        return self._at_ss

    def _retune(self, dt: float) -> None:
        if abs(dt - self.dt) <= self.dt_tolerance * self.dt:
            c = self._nominal
            lo, hi = self.dt * (1.0 - self.dt_tolerance), self.dt * (1.0 + self.dt_tolerance)
        else:
            n = round(math.log(dt / self.dt) / _DT_GRID)
            c = self._coefficients(self.dt * math.exp(_DT_GRID * n))
            lo = self.dt * math.exp(_DT_GRID * (n - 0.5))
            hi = self.dt * math.exp(_DT_GRID * (n + 0.5))
        if c is not self._nominal or lo != self._dt_lo:
            self._at_ss = False  # converge to this dt's steady state
        self._use(c, lo, hi)

    def step(self, omega_meas: float, motor_torque: float, dt: float) -> float:
        """Advance by dt with the new speed sample (rad/s) and motor torque (N m); returns the
        load-torque estimate (N m at the motor shaft).  A non-finite speed sample is skipped
        (prediction only, the std grows)."""
        if not self._dt_lo <= dt <= self._dt_hi:
            self._retune(dt)
        up = self._u_prev
        if up is None:
            up = motor_torque
        if motor_torque - motor_torque != 0.0:  # non-finite: hold the last good one
            motor_torque = up
        self._u_prev = motor_torque
        w, t = self.omega_hat, self.torque_hat
        wp = self._f00 * w + self._f01 * t + self._g00 * up + self._g01 * motor_torque
        tp = self._f10 * w + self._f11 * t + self._g10 * up + self._g11 * motor_torque
        e = omega_meas - wp
        if self._at_ss and e - e == 0.0:  # steady state and a finite sample: the 1 kHz path
            self.omega_hat = wp + self._k0 * e
            self.torque_hat = tp + self._k1 * e
            return self.torque_hat
        self._step_covariance(wp, tp, e)
        return self.torque_hat

    def _step_covariance(self, wp: float, tp: float, e: float) -> None:
        f00, f01, f10, f11 = self._f00, self._f01, self._f10, self._f11
        p00, p01, p11 = self._p00, self._p01, self._p11
        # P- = F P F^T + Q
        a00 = f00 * p00 + f01 * p01
        a01 = f00 * p01 + f01 * p11
        a10 = f10 * p00 + f11 * p01
        a11 = f10 * p01 + f11 * p11
        m00 = a00 * f00 + a01 * f01 + self._q00
        m01 = a00 * f10 + a01 * f11 + self._q01
        m11 = a10 * f10 + a11 * f11 + self._q11
        if e - e == 0.0:
            s = m00 + self._r
            k0, k1 = m00 / s, m01 / s
            wp += k0 * e
            tp += k1 * e
            m00, m01, m11 = m00 - k0 * m00, m01 - k0 * m01, m11 - k1 * m01
            tol = 1e-6 * max(self._s00, abs(self._s01), self._s11)
            if abs(m00 - self._s00) <= tol and abs(m01 - self._s01) <= tol and abs(m11 - self._s11) <= tol:
                self._at_ss = True
                m00, m01, m11 = self._s00, self._s01, self._s11
        else:
            self._at_ss = False
        self._p00, self._p01, self._p11 = m00, m01, m11
        self.omega_hat, self.torque_hat = wp, tp
        self.torque_std = math.sqrt(m11)
        self.omega_std = math.sqrt(m00)
