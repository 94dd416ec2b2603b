"""DriveKalman - load torque at the motor shaft from the measured speed and the motor torque k_t i_a
(two states, pure-float step for 1 kHz).

Nothing heavy in the loop: the model (matrix exponential) and its steady-state gain (Riccati) are
computed at construction on a grid of sample times: 0.5x to 3x the nominal on a fine log grid (the
gain within ~1e-4 of the exact one), coarser down to 0.002x (a short cycle after a late one) and
up to 64x (an overrun), ~80 models, ~0.1 s; below 0.002x linear towards dt = 0.  A step whose dt
differs from the last one interpolates the 6 numbers the steady-state step uses - pure float
work.  The model's structure keeps the other entries fixed for every dt (F[1] = [0, 1], G[1] = 0:
the load is a random walk).  The noise and steady-state covariance are interpolated too, but only
when the covariance path runs (and the published std on a dt change).  Only a dt beyond the grid
(a stall of more than 64 periods) computes its model in the step (then cached).
Step cost with 15 % dt jitter: docs/benchmarks.md, benchmarks/drive_kalman.py.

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
# The grid of sample times, in units of the nominal dt: dt r^i with r = 1.05 over 0.5 .. 3 (the
# nominal one of them), extended by r = 1.25 down to 0.002 (a short cycle after a late one) and
# by r = 1.2 up to 64 (an overrun). Below it: linear towards dt = 0 (F = I, G = K = Qd = 0).
_FINE = (0.5, 3.0, 1.05)
_BELOW = (0.002, 1.25)
_ABOVE = (64.0, 1.2)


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

    Steady state: the gain is the steady-state gain at the step's dt, interpolated in a table
    made at construction (module docstring).  The 2x2 covariance is carried only off the steady
    state: after reset(..., torque_std0=...) (time-varying gain: a fast start from an unknown
    load) and after a skipped (non-finite) speed sample, until it is back within 1e-6 of the
    steady state.  Attributes: torque_hat, omega_hat, torque_std, omega_std; gain (k_omega,
    k_torque) at the nominal dt; bandwidth_rad_s (natural frequency of the steady-state error
    dynamics).  dt_tolerance is kept for compatibility and not used (every dt has its gain).
    precompute False leaves the table out (for analyses such as `response`, not for a loop).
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
        precompute: bool = True,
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
        # precompute False (an analysis of the filter, not a loop): no table, every other dt
        # computes its model when it comes.
        self._grid_lo = self._grid_hi = math.nan
        if precompute:
            self._build_table()
        self._use(self._nominal)
        self._dt_last = self.dt
        self._iv: tuple[tuple[float, ...], tuple[float, ...], float] | None = None
        self.reset(0.0)

    def _build_table(self) -> None:
        """Grid points (see _FINE, _BELOW, _ABOVE) and, per interval, the coefficients at its left
        end and their slopes per second of dt."""
        lo, hi, r = _FINE
        i0, i1 = math.floor(math.log(lo) / math.log(r)), math.ceil(math.log(hi) / math.log(r))
        fine = [self.dt * r**i for i in range(i0, i1 + 1)]
        n_below = math.ceil(math.log(fine[0] / (self.dt * _BELOW[0])) / math.log(_BELOW[1]))
        n_above = math.ceil(math.log(self.dt * _ABOVE[0] / fine[-1]) / math.log(_ABOVE[1]))
        start = fine[0] / _BELOW[1] ** n_below
        # (last dt, first dt, 1/log(ratio), index of its first interval, intervals)
        self._segments: list[tuple[float, float, float, int, int]] = [
            (fine[0], start, 1.0 / math.log(_BELOW[1]), 0, n_below),
            (fine[-1], fine[0], 1.0 / math.log(r), n_below, len(fine) - 1),
            (fine[-1] * _ABOVE[1] ** n_above, fine[-1], 1.0 / math.log(_ABOVE[1]), n_below + len(fine) - 1, n_above),
        ]
        points = (
            [start * _BELOW[1] ** j for j in range(n_below)]
            + fine
            + [fine[-1] * _ABOVE[1] ** j for j in range(1, n_above + 1)]
        )
        rows = [self._nominal if abs(p / self.dt - 1.0) < 1e-12 else self._exact(p) for p in points]
        for c in rows:  # the structure the lean step relies on (a random-walk load)
            if not (c[2] == 0.0 and abs(c[3] - 1.0) < 1e-12 and c[6] == 0.0 and c[7] == 0.0):
                raise AssertionError("DriveKalman: F[1] = [0, 1] and G[1] = 0 expected")
        self._grid_lo, self._grid_hi = points[0], points[-1]
        first = rows[0]
        zero = (1.0, 0.0, 0.0, 1.0) + (0.0,) * 9 + first[13:]  # dt -> 0; P as at the first point
        self._table0 = (0.0, zero, tuple((v1 - v0) / points[0] for v0, v1 in zip(zero, first)))
        self._table = []
        for i in range(len(points) - 1):
            x, y = rows[i], rows[i + 1]
            inv = 1.0 / (points[i + 1] - points[i])
            self._table.append((points[i], x, tuple((v1 - v0) * inv for v0, v1 in zip(x, y))))

    def _exact(self, dt: float) -> tuple[float, ...]:
        """The exact coefficients for dt, not kept in the cache (it is for dt beyond the grid)."""
        had = self._cache.pop(dt, None)
        c = self._coefficients(dt)
        self._cache.pop(dt, None)
        if had is not None:
            self._cache[dt] = had
        return c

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

    def _use(self, c: tuple[float, ...]) -> None:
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

    def response(self, w) -> tuple[np.ndarray, np.ndarray]:
        """(from the speed, from the motor torque): the steady-state filter's torque_hat per unit
        of each input at the angular frequencies w (rad/s), at the nominal dt:
        x[k] = (I - K H)(F x[k-1] + G0 u[k-1] + G1 u[k]) + K y[k]."""
        c = self._nominal
        f = np.array([[c[0], c[1]], [c[2], c[3]]])
        g0, g1 = np.array([c[4], c[6]]), np.array([c[5], c[7]])
        k = np.array([c[8], c[9]])
        ikh = np.eye(2) - np.outer(k, [1.0, 0.0])
        a = ikh @ f
        zi = np.exp(-1j * np.asarray(w, dtype=float) * self.dt)  # z^-1
        m = np.eye(2)[None, :, :] - a[None, :, :] * zi[:, None, None]
        from_u = (ikh @ g1)[None, :] + (ikh @ g0)[None, :] * zi[:, None]
        rhs = np.stack([np.broadcast_to(k, (len(zi), 2)), from_u], axis=2)
        x = np.linalg.solve(m, rhs.astype(complex))
        return x[:, 1, 0], x[:, 1, 1]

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

    def _select(self, dt: float) -> None:
        """The steady-state step's coefficients for dt: interpolated in the table, or beyond it
        (or without one) the exact ones."""
        self._dt_last = dt
        if dt <= self._grid_hi:  # NaN without a table: never
            row = self._table0  # below the grid: towards dt = 0 (a dt <= 0 no runner hands: F = I)
            if dt >= self._grid_lo:
                for top, lo, inv_log, first, n in self._segments:
                    if dt <= top:
                        row = self._table[first + min(max(int(math.log(dt / lo) * inv_log), 0), n - 1)]
                        break
            t0, b, sl = row
            u = max(dt, 0.0) - t0
            self._f00 = b[0] + sl[0] * u
            self._f01 = b[1] + sl[1] * u
            self._g00 = b[4] + sl[4] * u
            self._g01 = b[5] + sl[5] * u
            self._k0 = b[8] + sl[8] * u
            self._k1 = b[9] + sl[9] * u
            self._iv = (b, sl, u)
            if self._at_ss:  # the std this dt's steady state has
                self.omega_std = math.sqrt(b[13] + sl[13] * u)
                self.torque_std = math.sqrt(b[15] + sl[15] * u)
        else:
            self._use(self._nominal if not dt > 0.0 else self._coefficients(dt))
            self._iv = None
            if self._at_ss:
                self.omega_std, self.torque_std = math.sqrt(self._s00), math.sqrt(self._s11)

    def step(self, omega_meas: float, motor_torque: float, dt: float) -> float:
        """Advance by dt with the new speed sample (rad/s) and motor torque (N m); returns the
        load-torque estimate (N m at the motor shaft).  A non-finite speed sample is skipped
        (prediction only, the std grows)."""
        if dt != self._dt_last:
            self._select(dt)
        up = self._u_prev
        if up is None:
            up = motor_torque
        if motor_torque - motor_torque != 0.0:  # non-finite: hold the last good one
            motor_torque = up
        self._u_prev = motor_torque
        t = self.torque_hat
        # F[1] = [0, 1], G[1] = 0 (a random-walk load): the torque's prediction is itself.
        wp = self._f00 * self.omega_hat + self._f01 * t + self._g00 * up + self._g01 * motor_torque
        e = omega_meas - wp
        if self._at_ss and e - e == 0.0:  # steady state and a finite sample: the 1 kHz path
            self.omega_hat = wp + self._k0 * e
            self.torque_hat = t + self._k1 * e
            return self.torque_hat
        iv = self._iv
        if iv is not None:  # the rest of the table's row, for the covariance path
            b, sl, u = iv
            self._q00 = b[10] + sl[10] * u
            self._q01 = b[11] + sl[11] * u
            self._q11 = b[12] + sl[12] * u
            self._s00 = b[13] + sl[13] * u
            self._s01 = b[14] + sl[14] * u
            self._s11 = b[15] + sl[15] * u
        self._step_covariance(wp, t, e)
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
