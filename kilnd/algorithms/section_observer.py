"""RISE observers of the production kiln's sections: the inner temperature T_I of every section
from its measured shell temperature, fed its neighbours' measured shell temperatures (the
network of observers of thesis ch. 6), and the heat rate q into each section's lining.

The lab slice's observers (thermal_observer.py) on the section model (kiln_sections.py), with
T_I in the role of T1, T_s in that of T2, and the known rest of eq (S) - the loss to ambient and
the axial heat from the measured neighbours - in that of the T2 -> T3 term. Vectorised over N
sections; RISE core and its sampled stability: rise.py.

T_I observer, from eq (S) divided by C_s:
    dT_s_hat/dt = (T_I_hat - T_s)/(R_1 C_s) - (T_s - T_A)/(R_2 C_s)
                  + [rho_B,i-1 (T_s,i-1 - T_s) + rho_B,i (T_s,i+1 - T_s)] / C_s
    e = T_s - T_s_hat,  e' = (T_I - T_I_hat)/(R_1 C_s),  s = e' + e/tau
    T_I_hat = T_I_hat(t0) + R_1 C_s [(k1+1)(e - e(t0) + (1/tau) int e) + k2 int sgn(e)]

Heat-rate observer, from eq (I), driven by T_I_hat:
    dT_Im/dt = q_hat/C_I - (T_I_hat - T_s)/(R_1 C_I),  e = T_I_hat - T_Im
    q_hat = q_hat(t0) + C_I [(k11+1)(e - e(t0) + (1/tau) int e) + k22 int sgn(e)]

Discretisation as in the lab: the estimate held over the step, the measured inputs (own and
neighbours') averaged over it (trapezoid), then the error, the integrals and the estimate at the
new sample. A step longer than `dt_max` is split into equal substeps with the inputs
interpolated linearly, so a gap in the scanner's data cannot push the sampled loop past its
stability limit (rise.rise_stability at dt_max is checked with the config).
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.rise import RiseCore

__all__ = ["SectionObservers"]


def _neighbours(ts: np.ndarray, left: np.ndarray, right: np.ndarray) -> None:
    """left[i] = ts[i-1], right[i] = ts[i+1]; the ends take their own value (rho_B = 0 there)."""
    left[1:] = ts[:-1]
    left[0] = ts[0]
    right[:-1] = ts[1:]
    right[-1] = ts[-1]


class SectionObservers:
    """T_I_hat and q_hat of N sections from measured T_s (N,) each step.

    rc: the sections' parameters; k1, k2, tau: T_I gains; kq1, kq2, tau_q: q gains (scalars or
    (N,)); dt_max: the longest substep (s). Attributes after step(): ti_hat, q_hat (internal
    arrays: do not mutate)."""

    def __init__(self, rc: SectionRC, k1, k2, tau, kq1, kq2, tau_q, dt_max: float = math.inf) -> None:
        n = rc.n
        self.rc = rc
        self.dt_max = float(dt_max)
        if not self.dt_max > 0.0:
            raise ValueError("dt_max must be > 0")
        self._inv_r1cs = 1.0 / (rc.r1 * rc.c_s)
        self._inv_r2cs = 1.0 / (rc.r2 * rc.c_s)
        self._bl = rc.rho_left / rc.c_s
        self._br = rc.rho_right / rc.c_s
        self._inv_ci = 1.0 / rc.c_i
        self._inv_r1ci = 1.0 / (rc.r1 * rc.c_i)
        self._ti = RiseCore(rc.r1 * rc.c_s, k1, k2, tau)
        self._q = RiseCore(rc.c_i, kq1, kq2, tau_q)
        self.ts_hat = np.zeros(n)
        self.ti_model = np.zeros(n)
        self._ts_prev = np.zeros(n)
        self._ti_prev = np.zeros(n)
        self._amb_prev = 0.0
        self._m = np.zeros(n)
        self._m1 = np.zeros(n)
        self._left = np.zeros(n)
        self._right = np.zeros(n)
        self._rate = np.zeros(n)
        self._ts_sub = np.zeros(n)

    @property
    def ti_hat(self) -> np.ndarray:
        return self._ti.u

    @property
    def q_hat(self) -> np.ndarray:
        return self._q.u

    @property
    def cores(self) -> tuple[RiseCore, RiseCore]:
        """The T_I and q RISE cores (for a retune: RiseCore.set_gains)."""
        return self._ti, self._q

    def reset(self, ts, ambient: float, mask=None) -> None:
        """Start from the quasi-steady state of the measured shell (rc.quasi_steady) with
        T_s_hat := T_s and T_Im := T_I_hat (e(t0) = 0); with a bool mask only those sections."""
        ts = np.asarray(ts, dtype=float)
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        ti0, q0 = self.rc.quasi_steady(ts, ambient)
        self.ts_hat[sel] = ts[sel]
        self._ts_prev[sel] = ts[sel]
        self._ti.reset(ti0, 0.0, mask)
        self._q.reset(q0, 0.0, mask)
        self.ti_model[sel] = ti0[sel]
        self._ti_prev[sel] = ti0[sel]
        self._amb_prev = float(ambient)

    def step(self, ts, ambient: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt (s) to the new shell temperatures ts (N,) and ambient; returns
        (ti_hat, q_hat)."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        ts = np.asarray(ts, dtype=float)
        k = max(1, math.ceil(dt / self.dt_max - 1e-9))
        if k == 1:
            self._substep(ts, ambient, dt)
        else:
            ts0, a0, h = self._ts_prev.copy(), self._amb_prev, dt / k
            for j in range(1, k + 1):
                w = j / k
                np.multiply(ts0, 1.0 - w, out=self._ts_sub)
                self._ts_sub += w * ts
                self._substep(self._ts_sub, a0 + w * (ambient - a0), h)
        return self._ti.u, self._q.u

    def _substep(self, ts: np.ndarray, ambient: float, dt: float) -> None:
        m, left, right, rate = self._m, self._left, self._right, self._rate
        np.add(self._ts_prev, ts, out=m)
        m *= 0.5
        amb = 0.5 * (self._amb_prev + ambient)
        _neighbours(m, left, right)
        # rate = (T_I_hat - m)/(R1 Cs) - (m - T_A)/(R2 Cs) + axial from the measured neighbours
        np.subtract(self._ti.u, m, out=rate)
        rate *= self._inv_r1cs
        rate -= (m - amb) * self._inv_r2cs
        left -= m
        left *= self._bl
        right -= m
        right *= self._br
        rate += left
        rate += right
        self.ts_hat += dt * rate
        self._ts_prev[:] = ts
        self._amb_prev = ambient
        ti = self._ti.update(np.subtract(ts, self.ts_hat, out=rate), dt)
        # q: dT_Im/dt = q_hat/C_I - (T_I_hat - T_s)/(R1 C_I), inputs by the trapezoid
        m1 = self._m1
        np.add(self._ti_prev, ti, out=m1)
        m1 *= 0.5
        np.multiply(self._q.u, self._inv_ci, out=rate)
        rate -= (m1 - m) * self._inv_r1ci
        self.ti_model += dt * rate
        self._ti_prev[:] = ti
        self._q.update(np.subtract(ti, self.ti_model, out=rate), dt)
