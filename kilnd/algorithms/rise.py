"""RISE (robust integral of the sign of the error) observer core, shared by the thermal observers.

A RISE observer estimates an unknown input u of a first-order model  x' = f(known) + u/S  from the
model error e = x_meas - x_hat (S is the plant's "inertia": R1*C2, C1 or J_eq). With the filtered
error  s = e' + e/tau  (erratum 10: tau configurable, the thesis silently uses tau = 1 s) the
update law and its realizable (integrated) form are

    u_hat' = S [(k1+1) s + k2 sgn(e)]
    u_hat  = u_hat(t0) + S [(k1+1)(e - e(t0) + (1/tau) int e) + k2 int sgn(e)]     (errata 2, 3, 5)

so the error obeys  e'' + a e' + (a/tau) e = u'/S - k2 sgn(e)  with a = k1+1 (units 1/s): a type-2
loop that tracks a ramping u with zero error; k2 only has to reject u''.  a and tau set the speed;
critically damped: a = 2w, tau = 2/w (double pole at -w).  For slow physical slices a < 1/s is
needed, i.e. -1 < k1 < 0: the thesis's k1 > 0 is an artifact of its 1 s time scale.

Sampled loop (model integrated over the step with u_hat held, integrals by the rectangle rule at the
new sample) with g = dt*a:  z^2 - (2 - g - g dt/tau) z + (1 - g) = 0, stable iff

    g (2 + dt/tau) < 4            (Jury test; implies g < 2)

Erratum 10 writes g = dt(k1+1)/tau; that equals dt(k1+1) only for tau = 1 s. The scaling here was
checked on the simulated sampled loop (tests/test_alg_thermal_observer.py).  Sensor noise on x
reaches u_hat with high-frequency gain S*a (erratum 10's S(k1+1)/tau, again at tau = 1).

Convergence.  The estimate's error eps = u - u_hat obeys the same linear part,
eps'' + a eps' + (a/tau) eps = u'' (differentiate the error equation once; k2 = 0), so how fast an
error left by a start or a lost input dies out is a property of a and tau alone (the plant's S
only sets which a and tau keep its noise out).  convergence_time() is the time after which the
response to an initial error (eps(0) = 1, eps'(0) = 0) stays within a fraction (5 %) of it: 4.74/w
for the critically damped pair of critically_damped_gains(w), about three time constants of the
slower pole of an overdamped pair.
"""

from __future__ import annotations

import math

import numpy as np


def rise_stability(dt: float, k1: float, tau: float) -> tuple[bool, float]:
    """Stability of the sampled linear RISE loop: returns (stable, g) with g = dt*(k1+1).

    Stable iff 0 < g and g*(2 + dt/tau) < 4 (see the module docstring for why g is not divided by
    tau as erratum 10 has it).
    """
    g = float(dt) * (float(k1) + 1.0)
    return bool(g > 0.0 and tau > 0.0 and g * (2.0 + dt / tau) < 4.0), g


def critically_damped_gains(bandwidth_rad_s):
    """(k1, tau) that place the linear error dynamics at a double pole at -bandwidth_rad_s
    (a = k1+1 = 2w, tau = 2/w); floats for a float, arrays for an array of bandwidths."""
    w = np.asarray(bandwidth_rad_s, dtype=float)
    if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
        raise ValueError("bandwidth must be finite and > 0")
    if w.ndim == 0:
        x = float(w)
        return 2.0 * x - 1.0, 2.0 / x
    return 2.0 * w - 1.0, 2.0 / w


def convergence_time(k1, tau, fraction: float = 0.05):
    """Time (s) after which the linear RISE error dynamics  eps'' + a eps' + (a/tau) eps = 0
    (a = k1 + 1) keep an initial error (eps(0) = 1, eps'(0) = 0) within +-fraction of it.
    Floats for floats, arrays for arrays (one per channel)."""
    a = np.asarray(k1, dtype=float) + 1.0
    tau = np.asarray(tau, dtype=float)
    if np.any(a <= 0.0) or np.any(tau <= 0.0) or not 0.0 < fraction < 1.0:
        raise ValueError("need k1 > -1, tau > 0 and 0 < fraction < 1")
    a_b, tau_b = np.broadcast_arrays(a, tau)
    out = np.array([_settle(float(x), float(y), fraction) for x, y in zip(a_b.ravel(), tau_b.ravel())])
    return float(out[0]) if a_b.ndim == 0 else out.reshape(a_b.shape)


def _settle(a: float, tau: float, fraction: float) -> float:
    disc = complex(a * a - 4.0 * a / tau) ** 0.5
    r1, r2 = (-a + disc) / 2.0, (-a - disc) / 2.0
    decay = -max(r1.real, r2.real)  # the slower pole's rate, 1/s
    t = np.linspace(0.0, (math.log(1.0 / fraction) + 8.0) / decay, 20001)
    if abs(r1 - r2) <= 1e-9 * abs(r1):  # a double pole: (1 - r t) e^(r t)
        eps = (1.0 - r1.real * t) * np.exp(r1.real * t)
    else:
        eps = ((r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1)).real
    outside = np.nonzero(np.abs(eps) > fraction)[0]
    return float(t[min(outside[-1] + 1, len(t) - 1)]) if outside.size else 0.0


def _per_slice(value, n: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


class RiseCore:
    """Vectorised realizable RISE estimate u_hat for N channels (state updated in place)."""

    def __init__(self, scale: np.ndarray, k1, k2, tau) -> None:
        n = int(np.shape(scale)[0])
        self.scale = _per_slice(scale, n, "scale")
        self.a = _per_slice(k1, n, "k1") + 1.0
        tau_arr = _per_slice(tau, n, "tau")
        self.k2 = _per_slice(k2, n, "k2")
        if np.any(self.a <= 0.0) or np.any(tau_arr <= 0.0) or np.any(self.k2 < 0.0):
            raise ValueError("RISE gains need k1 > -1, tau > 0, k2 >= 0")
        self.inv_tau = 1.0 / tau_arr
        self.e = np.zeros(n)
        self.u = np.zeros(n)
        self._e0 = np.zeros(n)
        self._u0 = np.zeros(n)
        self._int_e = np.zeros(n)
        self._int_sgn = np.zeros(n)
        self._tmp = np.zeros(n)

    def reset(self, u0, e0=0.0, mask: np.ndarray | None = None) -> None:
        """Restart at u_hat = u0 with e(t0) = e0; with a bool mask (N,) only those channels."""
        n = self.u.shape[0]
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        u0 = np.broadcast_to(np.asarray(u0, dtype=float), (n,))[sel]
        e0 = np.broadcast_to(np.asarray(e0, dtype=float), (n,))[sel]
        self._u0[sel] = u0
        self.u[sel] = u0
        self._e0[sel] = e0
        self.e[sel] = e0
        self._int_e[sel] = 0.0
        self._int_sgn[sel] = 0.0

    def set_gains(self, k1=None, k2=None) -> None:
        """New gains from the next step, without a jump in u_hat: u0 absorbs the change."""
        a_new = self.a if k1 is None else _per_slice(k1, self.a.shape[0], "k1") + 1.0
        k2_new = self.k2 if k2 is None else _per_slice(k2, self.k2.shape[0], "k2")
        x = self.e - self._e0 + self._int_e * self.inv_tau
        self._u0 += self.scale * ((self.a - a_new) * x + (self.k2 - k2_new) * self._int_sgn)
        self.a = np.array(a_new, dtype=float)
        self.k2 = np.array(k2_new, dtype=float)

    def update(self, e: np.ndarray, dt, mask: np.ndarray | None = None) -> np.ndarray:
        """Take the new model error e (N,), advance the integrals by dt (a float, or one per
        channel), recompute and return u_hat.  With a bool mask (N,) only those channels move:
        the others keep their state and their u_hat exactly."""
        if mask is not None:
            e = np.where(mask, e, self.e)
            dt = np.where(mask, dt, 0.0)
        self.e[:] = e
        self._int_e += dt * self.e
        np.sign(self.e, out=self._tmp)
        self._int_sgn += dt * self._tmp
        # u = u0 + S [a (e - e0 + int_e / tau) + k2 int_sgn]
        np.multiply(self._int_e, self.inv_tau, out=self._tmp)
        self._tmp += self.e
        self._tmp -= self._e0
        self._tmp *= self.a
        self._tmp += self.k2 * self._int_sgn
        np.multiply(self.scale, self._tmp, out=self.u)
        self.u += self._u0
        return self.u
