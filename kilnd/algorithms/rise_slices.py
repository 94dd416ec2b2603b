"""The two RISE observers of N slices run as one: T1 hat (eq 4) and, fed by it, q hat (eq 3),
with what to do while a slice's inputs are bad.

A slice whose T2 or T3 is bad is frozen: neither observer moves (model copy, integrals, last
inputs, estimate), because a held input fed to a continuous-time observer is a wrong input it
integrates (a heat-up seen through a held T2 looks like a slice that stopped heating). The dt of
each step is accumulated while frozen, so when the inputs return the observer knows how long it
was blind, and integrates over that true elapsed time:

- in one step when the gap is shorter than the substep h (the normal case, a gap of one period
  included);
- else in ceil(gap / h) substeps with the inputs linear between the last sample before the gap
  and the first after it (the first-order hold each step already assumes between two samples),
  h = max(dt_nominal, 0.1 / max(a, sqrt(a/tau))) over both observers: at most a tenth of the
  fastest pole of the error dynamics, so the substeps follow the continuous-time observer
  (g = h a <= 0.1, far inside the sampled loop's bound g (2 + h/tau) < 4);
- a slice blind for longer than `restart_after` (three times its convergence time) restarts from
  the quasi-steady profile of the new sample, as at the start: by then the observer would have
  forgotten its state before the gap anyway, and a straight line across such a gap is no input.

Why bridge rather than restart after an ordinary gap: the observer's memory is its convergence
time (hours on a physical slice, see rise.convergence_time); a restart throws away that state
and repeats the start transient, while bridging only adds the error of the straight line across
the gap, which the error dynamics then remove in the same convergence time. One big step over
the gap is neither: with g = gap * a beyond the sampled loop's bound it is unstable, and within
it the estimate still jumps by the proportional gain S*a times the model error the gap built up.

Output filter: where the gains set one (`filter_rad_s` > 0; the derived defaults of a slow slice
do, kilnd.algorithms.gains) T1 hat is low-passed outside the observer's loop before it is
published and fed to the q observer — our addition to the thesis's observer. It is frozen and
bridged with the observers.

Convergence (s, per slice): `convergence_t1` for T1 hat (the observer's, plus the output filter's
settling); `convergence_q` for q hat, which is fed by T1 hat and so settles after it (the sum of
the two observers' times).
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms import rise_kernels
from kilnd.algorithms.gains import OutputFilter
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise import convergence_time
from kilnd.algorithms.thermal_observer import HeatRateObserver, T1Observer

RESTART_AFTER = 3.0  # convergence times of blindness after which a slice restarts
FILTER_SETTLE = float(np.log(20.0))  # a first-order lag is within 5 % after ln(20) time constants
SUBSTEP_POLE_FRACTION = 0.1  # substep h <= this / the fastest pole of the error dynamics


def _c(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return x if x.flags.c_contiguous else np.ascontiguousarray(x)


class RiseSliceObservers:
    """T1 hat and q hat of N slices; gains (k1, k2, tau) per observer, scalars or (N,); the
    output filter's corner `filter_rad_s` (0: none), scalar or (N,)."""

    def __init__(self, rc: SliceRC, t1_gains, q_gains, dt: float, filter_rad_s=0.0, kernels: bool = False) -> None:
        if not dt > 0.0:
            raise ValueError("dt must be > 0")
        self.rc = rc
        self.dt = float(dt)
        self.t1 = T1Observer(rc, *t1_gains)
        self.t1_filter = OutputFilter(np.broadcast_to(np.asarray(filter_rad_s, dtype=float), (rc.n,)))
        self.q = HeatRateObserver(rc, *q_gains)
        self._pending = np.zeros(rc.n)  # time since each slice last moved
        self.gap = np.zeros(rc.n)  # at the last step: the time each moving slice was blind for
        self.restarted = np.zeros(rc.n, dtype=bool)  # at the last step
        # kernels: a step as rise_kernels.rise_prepare + rise_step (one pass over the slices,
        # the same results); the state of both observers and the filter is one array for it.
        self.kernels = bool(kernels)
        self._pack()
        self._moving = np.zeros(rc.n, dtype=bool)
        self._rows_of: np.ndarray | None = None  # the constants _row_tuples was made with
        self._row_tuples: tuple = ()
        self._derive()

    def _pack(self) -> None:
        """The observers' state as rows of one (15, N) array, their held inputs as rows of
        (4, N) ones (the layout of the RISE kernels, rise_kernels.py); the numpy path runs on the
        same arrays."""
        n = self.rc.n
        t1c, qc = self.t1._core, self.q._core
        core = ("e", "u", "_e0", "_u0", "_int_e", "_int_sgn")
        owners = [(self.t1, "t2_hat"), *((t1c, k) for k in core), (self.q, "t1_model"), *((qc, k) for k in core)]
        owners.append((self.t1_filter, "y"))
        self._state = np.zeros((len(owners), n))
        for row, (obj, name) in zip(self._state, owners):
            row[:] = getattr(obj, name)
            setattr(obj, name, row)
        self._prev = np.zeros((4, n))
        self._primed = np.zeros((4, n), dtype=bool)
        for j, held in enumerate((self.t1._in, self.q._in)):
            self._prev[2 * j : 2 * j + 2] = held.prev
            self._primed[2 * j : 2 * j + 2] = held.primed
            held.prev, held.primed = self._prev[2 * j : 2 * j + 2], self._primed[2 * j : 2 * j + 2]

    def _derive(self) -> None:
        """Convergence times and substeps from the gains (again after a change of gains)."""
        rates = []
        times = []
        for core in (self.t1._core, self.q._core):
            a, tau = core.a, 1.0 / core.inv_tau
            times.append(convergence_time(a - 1.0, tau))
            rates.append(np.maximum(a, np.sqrt(a / tau)))
        wf = self.t1_filter.rad_s
        with np.errstate(divide="ignore"):
            lag = np.where(wf > 0.0, FILTER_SETTLE / np.where(wf > 0.0, wf, 1.0), 0.0)
        self.convergence_t1 = times[0] + lag
        self.convergence_q = self.convergence_t1 + times[1]
        self.restart_after = RESTART_AFTER * self.convergence_q
        self.substep = np.maximum(self.dt, SUBSTEP_POLE_FRACTION / np.maximum(rates[0], rates[1]))
        t1, q = self.t1, self.q
        consts = []
        for obs, k1, k2 in ((t1, t1._inv_r1c2, t1._inv_r2c2), (q, q._inv_c1, q._inv_r1c1)):
            c = obs._core
            consts += [k1, k2, c.scale, c.a, c.k2, c.inv_tau]
        self._consts = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (self.rc.n,)) for v in consts])
        gains = self._consts[list(rise_kernels.SHARED_GAINS)]
        # the gains, if every slice has the same (rise_kernels.rise_rows_shared); else None
        self._gains = tuple(float(v) for v in gains[:, 0]) if np.all(gains == gains[:, :1]) else None

    @property
    def t1_hat(self) -> np.ndarray:
        return self.t1_filter.y

    @property
    def q_hat(self) -> np.ndarray:
        return self.q.q_hat

    def set_gains(self, observer: str, k1=None, k2=None) -> None:
        """New gains for "t1" or "q" from the next step, without a jump in the estimate."""
        (self.t1 if observer == "t1" else self.q)._core.set_gains(k1=k1, k2=k2)
        self._derive()

    def reset(self, t2, t3, mask: np.ndarray | None = None) -> None:
        """Start from the quasi-steady profile: the heat crossing R2 also crossed R1, so
        T1 ~ T2 + R1 (T2 - T3)/R2 and q_w ~ (T2 - T3)/R2.  With a mask only those slices."""
        t2 = np.asarray(t2, dtype=float)
        t3 = np.asarray(t3, dtype=float)
        q0 = (t2 - t3) / self.rc.r2
        self.t1.reset(t2 + self.rc.r1 * q0, t2, t3, mask=mask)
        self.t1_filter.reset(self.t1.t1_hat, mask=mask)
        self.q.reset(q0, self.t1_filter.y, t2, mask=mask)
        sel = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self._pending[sel] = 0.0

    def step(self, t2: np.ndarray, t3: np.ndarray, dt: float, moving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt; slices not `moving` (bool (N,): their inputs are bad) are frozen, the
        others integrate over the time since they last moved.  Returns (t1_hat, q_hat),
        internal arrays."""
        if self.kernels:
            return self._step_kernel(t2, t3, float(dt), moving)
        self._pending += dt
        moving = np.asarray(moving, dtype=bool)
        elapsed = self._pending
        np.copyto(self.gap, elapsed)
        self.restarted[:] = moving & (elapsed > self.restart_after)
        if self.restarted.any():
            self.reset(t2, t3, mask=self.restarted)
            moving = moving & ~self.restarted
        n_sub = np.where(moving, np.ceil(elapsed / self.substep - 1e-9), 0).astype(int)
        if n_sub.max(initial=0) <= 1:
            if moving.all() and np.all(elapsed == dt):  # the common case: one step for all
                t1_hat = self.t1_filter.step(self.t1.step(t2, t3, dt), dt)
                q_hat = self.q.step(t1_hat, t2, dt)
            else:
                t1_hat = self.t1_filter.step(self.t1.step(t2, t3, elapsed, moving), elapsed, moving)
                q_hat = self.q.step(t1_hat, t2, elapsed, moving)
        else:
            t1_hat, q_hat = self._bridge(t2, t3, elapsed, moving, n_sub)
        self._pending[moving | self.restarted] = 0.0
        return t1_hat, q_hat

    def _step_kernel(self, t2, t3, dt: float, moving) -> tuple[np.ndarray, np.ndarray]:
        t2, t3 = _c(t2), _c(t3)
        moving = np.asarray(moving, dtype=bool)
        moving = moving if moving.flags.c_contiguous else np.ascontiguousarray(moving)
        mv = self._moving
        restarts, bridge, uniform = rise_kernels.rise_prepare(
            self._pending, self.gap, self.restarted, moving, mv, dt, self.restart_after, self.substep
        )
        if restarts:
            self.reset(t2, t3, mask=self.restarted)
        if bridge:  # a gap longer than a substep: the numpy bridge on the same state (rare)
            n_sub = np.where(mv, np.ceil(self._pending / self.substep - 1e-9), 0).astype(int)
            out = self._bridge(t2, t3, self._pending, mv.copy(), n_sub)
            self._pending[mv | self.restarted] = 0.0
            return out
        f = self.t1_filter
        f_alpha = f.gain(dt) if uniform else f.gain(self._pending)
        if uniform:  # the common case: every slice over dt, on the state's rows
            st, prev, primed, consts = self._rows()
            if self._gains is None:
                rise_kernels.rise_rows(st, prev, primed, consts, t2, t3, dt, f_alpha, f.active, self._pending)
            else:
                rise_kernels.rise_rows_shared(
                    st, prev, primed, consts, self._gains, t2, t3, dt, f_alpha, f.active, self._pending
                )
            return self.t1_filter.y, self.q.q_hat
        rise_kernels.rise_step(
            self._state, self._prev, self._primed, self._consts, t2, t3, dt, self._pending, mv, not uniform,
            f_alpha, f.active, self._pending,
        )  # fmt: skip
        return self.t1_filter.y, self.q.q_hat

    def _rows(self) -> tuple[tuple[np.ndarray, ...], ...]:
        """The state, held inputs, primed flags and constants as tuples of their rows (what
        rise_kernels.rise_rows takes; the constants' again after a change of gains): with gains
        shared by every slice, only the constants of the slices' own (rise_rows_shared)."""
        if self._rows_of is not self._consts:
            consts = self._consts if self._gains is None else self._own_consts()
            self._row_tuples = tuple(tuple(a) for a in (self._state, self._prev, self._primed, consts))
            self._rows_of = self._consts
        return self._row_tuples

    def _own_consts(self) -> np.ndarray:
        own = [k for k in range(self._consts.shape[0]) if k not in rise_kernels.SHARED_GAINS]
        return self._consts[own]

    def warm_up(self) -> None:
        """Compile the kernels (or load them from numba's cache) on scratch copies of the state."""
        if not self.kernels:
            return
        n = self.rc.n
        flags = [np.zeros(n, dtype=bool) for _ in range(3)]
        pending = self._pending.copy()
        rise_kernels.rise_prepare(
            pending, pending.copy(), flags[0], flags[1], flags[2], self.dt, self.restart_after, self.substep
        )
        rise_kernels.rise_step(
            self._state.copy(), self._prev.copy(), self._primed.copy(), self._consts, pending, pending, self.dt,
            pending, flags[1], True, self.t1_filter.gain(self.dt).copy(), self.t1_filter.active, pending.copy(),
        )  # fmt: skip
        st, prev, primed = (tuple(a.copy()) for a in (self._state, self._prev, self._primed))
        f_alpha = self.t1_filter.gain(self.dt).copy()
        active = self.t1_filter.active
        rise_kernels.rise_rows(
            st, prev, primed, tuple(self._consts), pending, pending, self.dt, f_alpha, active, pending.copy()
        )
        # both variants: a change of gains may switch between them, and a compile then would hold
        # the interpreter (the drive's loop) for seconds
        gains = (1.0,) * len(rise_kernels.SHARED_GAINS) if self._gains is None else self._gains
        rise_kernels.rise_rows_shared(
            st, prev, primed, tuple(self._own_consts()), gains, pending, pending, self.dt, f_alpha, active,
            pending.copy(),
        )  # fmt: skip

    def _bridge(self, t2, t3, elapsed, moving, n_sub) -> tuple[np.ndarray, np.ndarray]:
        """Substeps over each moving slice's gap, its inputs linear from the last sample before
        it to this one (the T1 observer's last inputs are the q observer's T2 too)."""
        p2, p3 = self.t1._in.prev[0].copy(), self.t1._in.prev[1].copy()
        n = np.maximum(n_sub, 1)
        h = elapsed / n
        t1_hat, q_hat = self.t1_filter.y, self.q.q_hat
        for j in range(1, int(n_sub.max()) + 1):
            active = moving & (n_sub >= j)
            f = j / n
            x2 = p2 + (t2 - p2) * f
            x3 = p3 + (t3 - p3) * f
            t1_hat = self.t1_filter.step(self.t1.step(x2, x3, h, active), h, active)
            q_hat = self.q.step(t1_hat, x2, h, active)
        return t1_hat, q_hat
