"""Steady-state Kalman filter of N kiln slices: the alternative to the RISE T1 and q_w observers.

SliceKalman - inner-tube temperature T1 and wall heat rate q_w of N slices from measured T2, T3
(thermocouples) and T4 (shell surface, an input), on the RC model of rc_model.py (eqs 3-5):

    C1 dT1/dt = q_w - (T1 - T2)/R1                      (eq 3)
    C2 dT2/dt = (T1 - T2)/R1 - (T2 - T3)/R2             (eq 4)
    C3 dT3/dt = (T2 - T3)/R2 - (T3 - T4)/R3             (eq 5, T4 measured: an input; r_air unused)

q_w is not measured, so something has to be assumed about how the unknown moves.  Three models
(`model=`), each a linear state-space model with white process noise:

  "heat_random_walk"  x = [T1, T2, T3, q]    q' = w (density q_heat, W^2/s); T1 follows eq 3.
        The physics is kept whole: the unknown is the heat input, as in the plant, and T1 is the
        exact first-order response of the inner tube to it; q_hat and its std are a state.
        The default: the best T1 and q in every scenario measured (docs/benchmarks.md).
  "random_walk"       x = [T1, T2, T3]       T1' = w (density q_t1, K^2/s).  (issue 3 as written)
        Eq 3 then no longer constrains T1; q follows from it over each step,
            q_hat[k] = C1 (T1hat[k] - T1hat[k-1])/dt + mean over the step of (T1hat - T2hat)/R1,
        with its std from the covariance of the two successive estimates (Cov(e[k], e[k-1]) =
        (I - K H) F P[k-1]).  The difference of two filtered estimates is noisy (C1/dt amplifies
        the T1 estimate's step-to-step noise), and a heat-up ramp is tracked with a lag.
  "integrated_random_walk"  x = [T1, dT1/dt, T2, T3]   (dT1/dt)' = w (density q_rate, K^2/s^3).
        T1 tracks ramps without lag; q_hat = C1 dT1/dt + (T1 - T2)/R1 is linear in the state.

Measurement y = [T2, T3] with std sigma_tc each; the measured T4 enters linearly between the
samples (first-order hold, exact); its noise sigma_t4 (default sigma_tc) is added to the process
noise through the input matrices.

Steady state.  The gain is the steady-state (Riccati) gain of the model sampled at the nominal
dt, computed at construction (kilnd.algorithms.linalg: exact discretisation, Van Loan noise,
doubling).  The error covariance is carried per slice only while it is away from that steady
state - after reset() (large initial covariance), while a slice's measurements are invalid
(prediction only: its std grows) and until it has recovered - and then with the time-varying
(optimal) gain, which converges to the steady-state gain; a slice whose covariance is within
1e-6 (relative) of the steady state snaps to it and costs only the state update, done for all
slices by a few matrix products: one model's matrices for every slice when the slices share it
(identical slices: x F^T by BLAS), else the per-slice coefficients laid out slice-innermost
(structure of arrays), never batched products of tiny matrices.  A dt more than
dt_tolerance (10 %) away from the nominal selects (and caches, up to 8) the model and steady
state for that dt, quantised to 2 % steps.  A slice off the steady state costs more per step
than one on it.  A model error is not covered by the std (T1 is inferred from C2 dT2/dt):
identify C2 first (issue 3, item 3).

Measured figures of both (step cost, accuracy in the scenarios of tests/test_alg_kalman.py, the
comparison with RISE) are in docs/benchmarks.md, "Kalman filter scenarios".
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Literal

import numpy as np

from kilnd.algorithms import kalman_kernels
from kilnd.algorithms.linalg import discretize_foh, discretize_noise, steady_state_kalman
from kilnd.algorithms.rc_model import SliceRC

__all__ = ["SliceKalman", "ThermalModel"]

ThermalModel = Literal["heat_random_walk", "random_walk", "integrated_random_walk"]
_MODELS = ("heat_random_walk", "random_walk", "integrated_random_walk")
_CACHE = 8
_DT_GRID = math.log(1.02)  # off-nominal dt quantised to 2 % steps (model dt within 1 %)
_SNAP = 1e-6  # relative distance of P from the steady state at which a slice snaps to it
_SOA_MIN = 64  # slices from which per-slice models step as structure of arrays (below: batched)


def _c(x: np.ndarray) -> np.ndarray:
    """x as a C-contiguous float array (a kernel's argument type; a copy only if it is not)."""
    return np.ascontiguousarray(x, dtype=float)


def _per_slice(value, n: int, name: str, positive: bool = False) -> np.ndarray:
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (n,)))
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or (positive and np.any(arr <= 0.0)):
        raise ValueError(f"{name} must be finite and {'> 0' if positive else '>= 0'}")
    return arr


class _Model:
    """Discrete model, steady-state gain and derived output rows for one dt (all batched)."""

    __slots__ = (
        "dt",
        "f",
        "g0",
        "g1",
        "qd",
        "k",
        "p_pred",
        "p_filt",
        "p_scale",
        "cross",
        "t1_std",
        "q_std",
        "c_q",
        "c_prev",
        "shared",
        "f_t",
        "g_t",
        "k_t",
    )

    def __init__(self, owner: SliceKalman, dt: float) -> None:
        self.dt = dt
        ac, bc, qc = owner._continuous()
        f, g0, g1 = discretize_foh(ac, bc, dt)
        qd = discretize_noise(ac, qc, dt)
        s4 = owner.sigma_t4[:, None, None] ** 2
        qd = qd + s4 * (g0 @ np.swapaxes(g0, 1, 2) + g1 @ np.swapaxes(g1, 1, 2))
        self.f, self.g0, self.g1 = f, g0[:, :, 0].copy(), g1[:, :, 0].copy()
        self.qd = qd
        self.k, self.p_pred, self.p_filt = steady_state_kalman(f, owner._h, qd, owner._r)
        self.p_scale = np.abs(self.p_filt).reshape(owner.n, -1).max(axis=1)
        eye = np.eye(owner._nx)
        # Cov(e[k], e[k-1]) at steady state, for the "random_walk" heat rate (a difference)
        self.cross = (eye - self.k @ owner._h) @ f @ self.p_filt
        self.c_q, self.c_prev = owner._q_rows(dt)
        self.t1_std = np.sqrt(self.p_filt[:, 0, 0])
        self.q_std = owner._q_std(self.c_q, self.c_prev, self.p_filt, self.p_filt, self.cross)
        # The steady-state step's coefficients (SliceKalman._step_steady): one set for all
        # slices when they share the model, else per slice with the slice index innermost.
        same = all(np.all(a == a[:1]) for a in (f, self.g0, self.g1, self.k, self.c_q, self.c_prev))
        self.shared = None
        if same:  # x F^T, (u[k-1], u[k]) G^T, (innovation) K^T, x c_q, x_prev c_prev
            g = np.stack([self.g0[0], self.g1[0]])
            self.shared = (f[0].T.copy(), g, self.k[0].T.copy(), self.c_q[0].copy(), self.c_prev[0].copy())
        self.f_t = np.ascontiguousarray(f.transpose(1, 2, 0))  # (nx, nx, N)
        self.g_t = np.ascontiguousarray(np.stack([self.g0.T, self.g1.T]))  # (2, nx, N)
        self.k_t = np.ascontiguousarray(self.k.transpose(2, 1, 0))  # (2, nx, N)


class SliceKalman:
    """Kalman estimate of T1 and q_w for N slices (see the module docstring).

    rc: the slices' RC parameters (r_air is not used: T4 is measured).  dt: nominal sample time
    (s).  sigma_tc: thermocouple noise std (degC, scalar or (N,), > 0).  Noise densities (scalar
    or (N,)): q_heat (W^2/s, model "heat_random_walk"), q_t1 (K^2/s, "random_walk"; in the
    other models an optional extra random walk on T1, default 0), q_rate (K^2/s^3,
    "integrated_random_walk").  sigma_t4: noise of the T4 input (default sigma_tc).  t1_std0,
    q_std0: initial std after reset (default 300 K and t1_std0/R1).

    Attributes (N,), updated in place by step(): t1_hat, q_hat, t1_std, q_std, t2_hat, t3_hat,
    at_steady_state (bool: the slice runs on the steady-state gain).  Properties: gain (the
    nominal steady-state K, (N, nx, 2)), steady_t1_std, steady_q_std.
    """

    def __init__(
        self,
        rc: SliceRC,
        dt: float,
        sigma_tc,
        model: ThermalModel = "heat_random_walk",
        q_t1=None,
        q_rate=None,
        q_heat=None,
        *,
        sigma_t4=None,
        t1_std0=300.0,
        q_std0=None,
        dt_tolerance: float = 0.1,
        kernels: bool = False,
    ) -> None:
        if model not in _MODELS:
            raise ValueError(f"model must be one of {_MODELS}, got {model!r}")
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError("dt must be finite and > 0")
        if not 0.0 <= dt_tolerance < 1.0:
            raise ValueError("dt_tolerance must be in [0, 1)")
        n = rc.n
        self.rc = rc
        self.model = model
        self.n = n
        self.dt = dt
        self.dt_tolerance = float(dt_tolerance)
        self.sigma_tc = _per_slice(sigma_tc, n, "sigma_tc", positive=True)
        self.sigma_t4 = self.sigma_tc.copy() if sigma_t4 is None else _per_slice(sigma_t4, n, "sigma_t4")
        need = {
            "heat_random_walk": ("q_heat", q_heat),
            "random_walk": ("q_t1", q_t1),
            "integrated_random_walk": ("q_rate", q_rate),
        }[model]
        if need[1] is None:
            raise ValueError(f"model {model!r} needs {need[0]} (see {need[0]}_from_change)")
        self.q_t1 = _per_slice(0.0 if q_t1 is None else q_t1, n, "q_t1")
        self.q_rate = _per_slice(0.0 if q_rate is None else q_rate, n, "q_rate")
        self.q_heat = _per_slice(0.0 if q_heat is None else q_heat, n, "q_heat")
        self.t1_std0 = _per_slice(t1_std0, n, "t1_std0", positive=True)
        self.q_std0 = self.t1_std0 / rc.r1 if q_std0 is None else _per_slice(q_std0, n, "q_std0", positive=True)

        # state layout: index of T1, T2, T3 and of the extra state (q or dT1/dt)
        if model == "heat_random_walk":
            self._nx, self._i2, self._i3, self._ix = 4, 1, 2, 3
        elif model == "random_walk":
            self._nx, self._i2, self._i3, self._ix = 3, 1, 2, -1
        else:
            self._nx, self._i2, self._i3, self._ix = 4, 2, 3, 1
        nx = self._nx
        h = np.zeros((2, nx))
        h[0, self._i2] = h[1, self._i3] = 1.0
        self._h = np.broadcast_to(h, (n, 2, nx)).copy()
        self._r = np.zeros((n, 2, 2))
        self._r[:, 0, 0] = self._r[:, 1, 1] = self.sigma_tc**2
        self._models: OrderedDict[float, _Model] = OrderedDict()
        self._nominal = self._get_model(dt)
        self._cur = self._nominal

        # preallocated state and scratch; the state (N, nx) a view of (nx, N) rows, what the
        # compiled steady step takes (kernels: kalman_kernels.steady_rows, four states, one model)
        self._x = np.zeros((nx, n)).T
        self._x_rows = tuple(self._x.T)
        self.kernels = bool(kernels) and nx == 4
        self._x_prev = np.zeros((n, nx))
        self._xp = np.zeros((n, nx))
        self._p = self._nominal.p_filt.copy()
        self._p_prev = self._p.copy()
        self._cross = self._nominal.cross.copy()
        self._u_prev = np.zeros(n)
        self._y = np.zeros((n, 2))
        self._innov = np.zeros((n, 2, 1))
        self._corr = np.zeros((n, nx, 1))
        self._tmp = np.zeros((n, nx))
        self._u2 = np.zeros((n, 2))  # (u[k-1], u[k]) and the innovation, for the steady step
        self._e2 = np.zeros((n, 2))
        self._valid = np.ones(n, dtype=bool)
        self.at_steady_state = np.ones(n, dtype=bool)
        self.t1_hat = np.zeros(n)
        self.q_hat = np.zeros(n)
        self.t2_hat = np.zeros(n)
        self.t3_hat = np.zeros(n)
        self.t1_std = self._nominal.t1_std.copy()
        self.q_std = self._nominal.q_std.copy()

    def warm_up(self) -> None:
        """Compile the steady step's kernel (or load it from numba's cache) on scratch copies."""
        if not self.kernels:
            return
        z = np.zeros(self.n)
        rows = tuple(r.copy() for r in self._x_rows)
        m = (np.zeros((4, 4)), np.zeros((2, 4)), np.zeros((2, 4)), np.zeros(4))
        kalman_kernels.steady_rows(rows, z.copy(), z, z, z, *m, self._i2, self._i3, *(z.copy() for _ in range(4)))

    # ------------------------------------------------------------------------------- model
    def _continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rc, n, nx = self.rc, self.n, self._nx
        g1, g2, g3 = 1.0 / rc.r1, 1.0 / rc.r2, 1.0 / rc.r3
        i1, i2, i3, ix = 0, self._i2, self._i3, self._ix
        a = np.zeros((n, nx, nx))
        b = np.zeros((n, nx, 1))
        qc = np.zeros((n, nx, nx))
        a[:, i2, i1] = g1 / rc.c2
        a[:, i2, i2] = -(g1 + g2) / rc.c2
        a[:, i2, i3] = g2 / rc.c2
        a[:, i3, i2] = g2 / rc.c3
        a[:, i3, i3] = -(g2 + g3) / rc.c3
        b[:, i3, 0] = g3 / rc.c3
        qc[:, i1, i1] = self.q_t1
        if self.model == "heat_random_walk":
            a[:, i1, i1] = -g1 / rc.c1
            a[:, i1, i2] = g1 / rc.c1
            a[:, i1, ix] = 1.0 / rc.c1
            qc[:, ix, ix] = self.q_heat
        elif self.model == "integrated_random_walk":
            a[:, i1, ix] = 1.0
            qc[:, ix, ix] = self.q_rate
        return a, b, qc

    def _q_rows(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """q_hat = c_q . x[k] + c_prev . x[k-1] (c_prev = 0 unless model "random_walk")."""
        rc, n, nx = self.rc, self.n, self._nx
        c = np.zeros((n, nx))
        cp = np.zeros((n, nx))
        g1 = 1.0 / rc.r1
        if self.model == "heat_random_walk":
            c[:, self._ix] = 1.0
        elif self.model == "integrated_random_walk":
            c[:, 0] = g1
            c[:, self._ix] = rc.c1
            c[:, self._i2] = -g1
        else:  # C1 (T1[k] - T1[k-1])/dt + (trapezoid of T1 - T2)/R1
            c[:, 0] = rc.c1 / dt + 0.5 * g1
            c[:, self._i2] = -0.5 * g1
            cp[:, 0] = -rc.c1 / dt + 0.5 * g1
            cp[:, self._i2] = -0.5 * g1
        return c, cp

    def _q_std(self, c, cp, p, p_prev, cross) -> np.ndarray:
        cr, cc = c[:, None, :], c[:, :, None]
        var = (cr @ p @ cc)[:, 0, 0]
        if self.model == "random_walk":
            cpc = cp[:, :, None]
            var = var + (cp[:, None, :] @ p_prev @ cpc)[:, 0, 0] + 2.0 * (cr @ cross @ cpc)[:, 0, 0]
        return np.sqrt(np.maximum(var, 0.0))

    def _get_model(self, dt: float) -> _Model:
        if abs(dt - self.dt) <= self.dt_tolerance * self.dt and self._models:
            return self._nominal
        key = self.dt * math.exp(_DT_GRID * round(math.log(dt / self.dt) / _DT_GRID))
        m = self._models.get(key)
        if m is None:
            m = _Model(self, key)
            self._models[key] = m
            if len(self._models) > _CACHE:
                for k in self._models:  # evict the oldest that is not the nominal model
                    if k != self.dt:
                        del self._models[k]
                        break
        self._models.move_to_end(key)
        return m

    # ------------------------------------------------------------------------------- public
    @property
    def gain(self) -> np.ndarray:
        """Steady-state gain at the nominal dt, (N, nx, 2); state order: see model."""
        return self._nominal.k

    @property
    def steady_t1_std(self) -> np.ndarray:
        """T1 std (degC) the filter settles at with valid measurements at the nominal dt."""
        return self._nominal.t1_std

    @property
    def steady_q_std(self) -> np.ndarray:
        """q_w std (W) at the nominal steady state."""
        return self._nominal.q_std

    def reset(self, t2, t3, t4, t1_0=None, q_0=None, mask=None) -> None:
        """Start from T2, T3 as measured and, unless guessed, the quasi-steady profile
        q = (T2 - T3)/R2, T1 = T2 + R1 q; covariance diag(t1_std0^2, sigma_tc^2, sigma_tc^2,
        q_std0^2 or (q_std0/C1)^2 for dT1/dt).  Arguments are (N,) or scalars; with a bool mask
        (N,) only those slices restart."""
        n, rc = self.n, self.rc
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)

        def full(v) -> np.ndarray:
            return np.array(np.broadcast_to(np.asarray(v, dtype=float), (n,)))

        t2, t3, t4 = full(t2), full(t3), full(t4)
        if not (np.all(np.isfinite(t2[sel])) and np.all(np.isfinite(t3[sel])) and np.all(np.isfinite(t4[sel]))):
            raise ValueError("reset needs finite T2, T3, T4 for the slices it restarts")
        q0 = (t2 - t3) / rc.r2 if q_0 is None else full(q_0)
        t1 = t2 + rc.r1 * q0 if t1_0 is None else full(t1_0)
        x = np.zeros((n, self._nx))
        x[:, 0] = t1
        x[:, self._i2] = t2
        x[:, self._i3] = t3
        p = np.zeros((n, self._nx, self._nx))
        p[:, 0, 0] = self.t1_std0**2
        p[:, self._i2, self._i2] = p[:, self._i3, self._i3] = self.sigma_tc**2
        if self.model == "heat_random_walk":
            x[:, self._ix] = q0
            p[:, self._ix, self._ix] = self.q_std0**2
        elif self.model == "integrated_random_walk":
            x[:, self._ix] = (q0 - (t1 - t2) / rc.r1) / rc.c1
            p[:, self._ix, self._ix] = (self.q_std0 / rc.c1) ** 2
        self._x[sel] = x[sel]
        self._x_prev[sel] = x[sel]
        self._p[sel] = p[sel]
        self._p_prev[sel] = p[sel]
        self._cross[sel] = 0.0
        self._u_prev[sel] = t4[sel]
        self.at_steady_state[sel] = False
        self.t1_hat[sel] = t1[sel]
        self.t2_hat[sel] = t2[sel]
        self.t3_hat[sel] = t3[sel]
        self.q_hat[sel] = q0[sel]
        self.t1_std[sel] = self.t1_std0[sel]
        self.q_std[sel] = self.q_std0[sel]

    def step(self, t2, t3, t4, dt: float, valid=None, input_valid=None) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt (s) to the new samples T2, T3, T4 (N,) and return (t1_hat, q_hat).

        valid: bool (N,) or None (all).  A slice that is not valid, or has a non-finite sample,
        is predicted only: its std grows.  Its last good T4 is held unless input_valid (bool (N,))
        says its T4 is good: a measured input still drives the prediction while the
        measurements are lost.  Returned arrays are the filter's attributes (do not mutate them)."""
        m = self._cur if self._cur.dt == dt else self._get_model(float(dt))
        if m is not self._cur:
            self._cur = m
            self.at_steady_state[:] = False  # converge to this dt's steady state
        t2 = np.asarray(t2, dtype=float)
        t3 = np.asarray(t3, dtype=float)
        u = np.asarray(t4, dtype=float)
        ok = self._valid
        np.isfinite(t2, out=ok)
        ok &= np.isfinite(t3)
        ok &= np.isfinite(u)
        if valid is not None:
            ok &= valid
        all_ok = bool(ok.all())
        if all_ok and self.at_steady_state.all():
            return self._step_steady(m, t2, t3, u)
        y = self._y
        y[:, 0] = t2
        y[:, 1] = t3
        if not all_ok:
            u_ok = ok if input_valid is None else np.isfinite(u) & input_valid
            u = np.where(u_ok, u, self._u_prev)
            y[~ok] = 0.0
        x, xp = self._x, self._xp
        if self.model == "random_walk":
            self._x_prev[:] = x
        # prediction x- = F x + G0 u[k-1] + G1 u[k]
        np.matmul(m.f, x[:, :, None], out=self._corr)
        np.multiply(m.g0, self._u_prev[:, None], out=xp)
        xp += self._corr[:, :, 0]
        np.multiply(m.g1, u[:, None], out=self._tmp)
        xp += self._tmp
        self._u_prev[:] = u
        i2, i3 = self._i2, self._i3
        inn = self._innov
        inn[:, 0, 0] = y[:, 0] - xp[:, i2]
        inn[:, 1, 0] = y[:, 1] - xp[:, i3]
        self._step_covariance(m, ok)
        self.t1_hat[:] = x[:, 0]
        self.t2_hat[:] = x[:, i2]
        self.t3_hat[:] = x[:, i3]
        if self.model == "random_walk":
            np.einsum("ni,ni->n", m.c_q, x, out=self.q_hat)
            self.q_hat += np.einsum("ni,ni->n", m.c_prev, self._x_prev)
        else:
            np.einsum("ni,ni->n", m.c_q, x, out=self.q_hat)
        return self.t1_hat, self.q_hat

    def _step_steady(self, m: _Model, t2: np.ndarray, t3: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every slice valid and on the steady-state gain: x = x- + K (y - H x-), with
        x- = F x + G0 u[k-1] + G1 u[k], as matrix products over all slices at once."""
        x, xp, up, tmp, u2, e2 = self._x, self._xp, self._u_prev, self._tmp, self._u2, self._e2
        i2, i3 = self._i2, self._i3
        if self.kernels and m.shared is not None:
            f_t, g, k_t, c_q = m.shared[:4]
            kalman_kernels.steady_rows(
                self._x_rows, up, _c(t2), _c(t3), _c(u), f_t, g, k_t, c_q, i2, i3, self.t1_hat, self.t2_hat,
                self.t3_hat, self.q_hat,
            )  # fmt: skip
            return self.t1_hat, self.q_hat
        if self.model == "random_walk":
            self._x_prev[:] = x
        u2[:, 0] = up
        u2[:, 1] = u
        if m.shared is not None:
            f_t, g, k_t, c_q, c_prev = m.shared
            np.matmul(x, f_t, out=xp)
            np.matmul(u2, g, out=tmp)
            xp += tmp
            np.subtract(t2, xp[:, i2], out=e2[:, 0])
            np.subtract(t3, xp[:, i3], out=e2[:, 1])
            np.matmul(e2, k_t, out=tmp)
            np.add(xp, tmp, out=x)
        elif self.n < _SOA_MIN:  # few slices: batched products of their own matrices
            np.matmul(m.f, x[:, :, None], out=self._corr)
            np.multiply(m.g0, up[:, None], out=xp)
            xp += self._corr[:, :, 0]
            np.multiply(m.g1, u[:, None], out=tmp)
            xp += tmp
            inn = self._innov
            np.subtract(t2, xp[:, i2], out=inn[:, 0, 0])
            np.subtract(t3, xp[:, i3], out=inn[:, 1, 0])
            np.matmul(m.k, inn, out=self._corr)
            np.add(xp, self._corr[:, :, 0], out=x)
        else:
            xs = np.einsum("ijn,nj->in", m.f_t, x)  # (nx, N)
            xs += m.g_t[0] * up
            xs += m.g_t[1] * u
            e_2 = t2 - xs[i2]
            e_3 = t3 - xs[i3]
            xs += m.k_t[0] * e_2
            xs += m.k_t[1] * e_3
            x[:] = xs.T
        up[:] = u
        self.t1_hat[:] = x[:, 0]
        self.t2_hat[:] = x[:, i2]
        self.t3_hat[:] = x[:, i3]
        if m.shared is not None:
            np.matmul(x, m.shared[3], out=self.q_hat)
            if self.model == "random_walk":
                self.q_hat += self._x_prev @ m.shared[4]
        else:
            np.einsum("ni,ni->n", m.c_q, x, out=self.q_hat)
            if self.model == "random_walk":
                self.q_hat += np.einsum("ni,ni->n", m.c_prev, self._x_prev)
        return self.t1_hat, self.q_hat

    def _step_covariance(self, m: _Model, ok: np.ndarray) -> None:
        """Time-varying (optimal) step for all slices: prediction for all, update for the valid
        ones; slices back at the steady state snap to it."""
        x, xp, ss = self._x, self._xp, self.at_steady_state
        p_prev = self._p_prev
        p_prev[:] = self._p
        p_pred = m.f @ p_prev @ np.swapaxes(m.f, 1, 2)
        p_pred += m.qd
        i2, i3 = self._i2, self._i3
        ph = p_pred[:, :, [i2, i3]]  # P H^T, (N, nx, 2)
        s = ph[:, [i2, i3], :] + self._r  # H P H^T + R
        k = np.swapaxes(np.linalg.solve(s, np.swapaxes(ph, 1, 2)), 1, 2)  # P H^T S^-1
        np.multiply(k, ok[:, None, None], out=k)  # invalid: no update
        x[:] = xp
        x += (k @ self._innov)[:, :, 0]
        p_new = p_pred - k @ np.swapaxes(ph, 1, 2)
        p_new += np.swapaxes(p_new, 1, 2)
        p_new *= 0.5
        if self.model == "random_walk":  # Cov(e[k], e[k-1]) = (I - K H) F P[k-1]
            fp = m.f @ p_prev
            self._cross[:] = fp - k @ fp[:, [i2, i3], :]
        # snap slices that have reached the steady state
        dist = np.abs(p_new - m.p_filt).reshape(self.n, -1).max(axis=1)
        ss[:] = ok & (dist <= _SNAP * m.p_scale)
        if ss.any():
            p_new[ss] = m.p_filt[ss]
            self._cross[ss] = m.cross[ss]
        self._p[:] = p_new
        np.sqrt(p_new[:, 0, 0], out=self.t1_std)
        self.q_std[:] = self._q_std(m.c_q, m.c_prev, p_new, p_prev, self._cross)
