"""RISE observers for the unmeasured inner-tube temperature T1 and the wall heat rate q_w.

Vectorised over N slices; all arrays have shape (N,).  RISE core and its stability: rise.py.

T1 observer (thesis eqs 22-28 with errata 1, 2, 3, 10), from eq 4 divided by C2:
    T2hat' = (T1hat - T2)/(R1 C2) - (T2 - T3)/(R2 C2)
    e = T2 - T2hat,  e' = (T1 - T1hat)/(R1 C2),  s = e' + e/tau
    T1hat  = T1hat(t0) + R1 C2 [(k1+1)(e - e(t0) + (1/tau) int e) + k2 int sgn(e)]

Heat-rate observer (eqs 29-35 with erratum 4): T1 is not measured, so the T1 observer's output is
the "measurement" of a second model built on eq 3:
    T1m' = qhat/C1 - (T1hat - T2)/(R1 C1)
    e = T1hat - T1m,  e' ~ (q_w - qhat)/C1
    qhat = qhat(t0) + C1 [(k11+1)(e - e(t0) + (1/tau) int e) + k22 int sgn(e)]

Discretisation: the model is advanced with the estimate held over the step (it is only known at the
sample) and the measured inputs averaged over the step (trapezoid: both ends are known), then the
error and the integrals are updated at the new sample, then the estimate.
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise import RiseCore


class _HeldInputs:
    """Previous samples of the measured inputs, for the trapezoidal step average."""

    def __init__(self, n: int, count: int) -> None:
        self.prev = np.zeros((count, n))
        self.avg = np.zeros((count, n))
        self.primed = np.zeros((count, n), dtype=bool)

    def set(self, i: int, value, sel=slice(None)) -> None:
        if sel.__class__ is slice and sel == slice(None) and value.__class__ is np.ndarray:
            np.copyto(self.prev[i], value)  # every step's call: a plain copy
        else:
            self.prev[i, sel] = np.broadcast_to(np.asarray(value, dtype=float), self.prev[i].shape)[sel]
        self.primed[i, sel] = True

    def advance(self, i: int, value: np.ndarray, mask: np.ndarray | None) -> None:
        """The new sample becomes the previous one (of the moving slices only)."""
        if mask is None:
            self.set(i, value)
        else:
            np.copyto(self.prev[i], value, where=mask & self.primed[i])

    def average(self, i: int, value: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        if not self.primed[i].all():  # no earlier sample: hold the first one (of a moving slice)
            fill = ~self.primed[i] if mask is None else ~self.primed[i] & mask
            np.copyto(self.prev[i], value, where=fill)
            self.primed[i] |= fill
        np.add(self.prev[i], value, out=self.avg[i])
        self.avg[i] *= 0.5
        return self.avg[i]


def _frozen_where(mask: np.ndarray, x0, x1, dt, held: _HeldInputs):
    """Inputs and step for a masked step: a frozen slice sees its last inputs again over a step
    of zero length, which leaves every part of its state as it was (and keeps a NaN it may be
    reading out of the arithmetic)."""
    return (
        np.where(mask, x0, held.prev[0]),
        np.where(mask, x1, held.prev[1]),
        np.where(mask, dt, 0.0),
    )


def _selection(mask) -> slice | np.ndarray:
    return slice(None) if mask is None else np.asarray(mask, dtype=bool)


class T1Observer:
    """Inner-tube temperature T1hat from measured T2, T3 (thesis eq 4)."""

    def __init__(self, rc: SliceRC, k1, k2, tau) -> None:
        r1c2 = rc.r1 * rc.c2
        self._inv_r1c2 = 1.0 / r1c2
        self._inv_r2c2 = 1.0 / (rc.r2 * rc.c2)
        self._core = RiseCore(r1c2, k1, k2, tau)
        self._in = _HeldInputs(rc.n, 2)
        self.t2_hat = np.zeros(rc.n)
        self._rate = np.zeros(rc.n)

    @property
    def e(self) -> np.ndarray:
        """Model error T2 - T2hat at the last step."""
        return self._core.e

    @property
    def t1_hat(self) -> np.ndarray:
        return self._core.u

    def reset(self, t1_hat0, t2, t3=None, mask: np.ndarray | None = None) -> None:
        """Start from the guess t1_hat0 with T2hat := T2 (so e(t0) = 0) and empty integrals;
        with a bool mask (N,) only those slices restart (arguments are still full length)."""
        sel = _selection(mask)
        self.t2_hat[sel] = np.broadcast_to(np.asarray(t2, dtype=float), self.t2_hat.shape)[sel]
        self._core.reset(t1_hat0, 0.0, mask)
        self._in.set(0, t2, sel)
        if t3 is not None:
            self._in.set(1, t3, sel)
        else:
            self._in.primed[1, sel] = False

    def step(self, t2: np.ndarray, t3: np.ndarray, dt, mask: np.ndarray | None = None) -> np.ndarray:
        """Advance by dt (a float, or one per slice) with new samples T2, T3; returns T1hat
        (internal array: do not mutate).  With a bool mask (N,) only those slices move: the
        others are frozen (model, integrals, last inputs, estimate), whatever their inputs."""
        if mask is not None:
            t2, t3, dt = _frozen_where(mask, t2, t3, dt, self._in)
        m2 = self._in.average(0, t2, mask)
        m3 = self._in.average(1, t3, mask)
        # rate = (T1hat - T2)/(R1C2) - (T2 - T3)/(R2C2)
        np.subtract(self._core.u, m2, out=self._rate)
        self._rate *= self._inv_r1c2
        self._rate -= (m2 - m3) * self._inv_r2c2
        self.t2_hat += dt * self._rate
        self._in.advance(0, t2, mask)
        self._in.advance(1, t3, mask)
        return self._core.update(np.subtract(t2, self.t2_hat, out=self._rate), dt, mask)


class HeatRateObserver:
    """Wall heat rate qhat (W) from the T1 observer's output and measured T2 (thesis eq 3)."""

    def __init__(self, rc: SliceRC, k11, k22, tau) -> None:
        self._inv_c1 = 1.0 / rc.c1
        self._inv_r1c1 = 1.0 / (rc.r1 * rc.c1)
        self._core = RiseCore(rc.c1, k11, k22, tau)
        self._in = _HeldInputs(rc.n, 2)
        self.t1_model = np.zeros(rc.n)
        self._rate = np.zeros(rc.n)

    @property
    def e(self) -> np.ndarray:
        """Model error T1hat - T1m at the last step."""
        return self._core.e

    @property
    def q_hat(self) -> np.ndarray:
        return self._core.u

    def reset(self, q_hat0, t1_hat, t2=None, mask: np.ndarray | None = None) -> None:
        """Start from the guess q_hat0 with T1m := T1hat (e(t0) = 0) and empty integrals;
        with a bool mask (N,) only those slices restart (arguments are still full length)."""
        sel = _selection(mask)
        self.t1_model[sel] = np.broadcast_to(np.asarray(t1_hat, float), self.t1_model.shape)[sel]
        self._core.reset(q_hat0, 0.0, mask)
        self._in.set(0, t1_hat, sel)
        if t2 is not None:
            self._in.set(1, t2, sel)
        else:
            self._in.primed[1, sel] = False

    def step(self, t1_hat: np.ndarray, t2: np.ndarray, dt, mask: np.ndarray | None = None) -> np.ndarray:
        """Advance by dt (a float, or one per slice); returns qhat in W (internal array: do not
        mutate).  With a bool mask (N,) only those slices move (see T1Observer.step)."""
        if mask is not None:
            t1_hat, t2, dt = _frozen_where(mask, t1_hat, t2, dt, self._in)
        m1 = self._in.average(0, t1_hat, mask)
        m2 = self._in.average(1, t2, mask)
        # rate = qhat/C1 - (T1hat - T2)/(R1C1)
        np.multiply(self._core.u, self._inv_c1, out=self._rate)
        self._rate -= (m1 - m2) * self._inv_r1c1
        self.t1_model += dt * self._rate
        self._in.advance(0, t1_hat, mask)
        self._in.advance(1, t2, mask)
        return self._core.update(np.subtract(t1_hat, self.t1_model, out=self._rate), dt, mask)
