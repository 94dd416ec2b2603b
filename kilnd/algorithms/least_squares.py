"""Continuous least-squares estimation of slice RC parameters (thesis eqs 6-21, errata 8, 9, 12).

Generic two-parameter form, vectorised over N slices:  a_m = y' = W theta,  W = [w1, w2].

    filtered derivative  a_f = beta (y - z),  z' = beta (y - z)   (erratum 9: s beta/(s+beta) y)
    filtered regressor   W_f' = beta (W - W_f),  W_f(t0) = 0,  z(t0) = y(t0)  (a_f = W_f theta)
    prediction error     eps = W_f thetahat - a_f  (= -W_f thetatilde, erratum 8)
    m = 1 + gamma W_f P W_f^T
    thetahat' = -k_ls P W_f^T eps / m
    P'        = -k_ls P W_f^T W_f P / m          (erratum 8: the same m, scalar k_ls)
    projection thetahat_i >= theta_min > 0 in the P^-1 metric (1/theta stays finite, eq 20)

Models:
    ThermalLeastSquares (eq 3):  y = T1, W = [q_w, T2 - T1], theta = [1/C1, 1/(R1 C1)]
                                 C1 = 1/theta1, R1 = theta1/theta2                         (eq 20)
    Layer2LeastSquares  (eq 4):  y = T2, W = [T1 - T2, T3 - T2], theta = [1/(R1 C2), 1/(R2 C2)]
                                 C2 = 1/(R1 theta1), R2 = R1 theta1/theta2 (R1 from eq 3's LS)

Discretisation: the filters are stepped exactly for inputs linear over the step (first-order hold),
or held over it (zero-order hold, for an actuator's heat input).
Over one step the normalised gain w = k_ls dt/m is held and d(P^-1)/dt = w W_f^T W_f/dt is
integrated exactly, which is the weighted recursive LS step (Sherman-Morrison): P stays symmetric
positive definite for any dt, and the theta step uses the updated P (unconditionally stable).

Excitation (erratum 12, condition 21): the information F = int W_f^T W_f dt (optionally with an
exponential forgetting window) is accumulated.  With a constant q_w the slice settles, W_f points
along one fixed direction and F has rank one: the ratio theta1/theta2 (R1) is fixed by the data but
1/theta1 (C1) is not.  excitation() reports, per physical parameter, the information about its
logarithm, 1/(u^T F_log^-1 u) with F_log = D F D, D = diag(thetahat) (a small ridge keeps the
rank-one case finite): units (a_f units)^2 s.  A parameter is identified when this exceeds
sigma_af^2 t_corr / rel_err^2 (residual noise of a_f, its correlation time, wanted rel. error).
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms import slice_kernels

_RIDGE = 1e-12  # relative ridge on F_log: far below any real excitation, far above round-off
_TINY = float(np.finfo(float).tiny)


def _c(x) -> np.ndarray:
    """x as a C-contiguous float array (a kernel's argument type; a copy only if it is not)."""
    x = np.asarray(x, dtype=float)
    return x if x.flags.c_contiguous else np.ascontiguousarray(x)


def _foh_coefficients(beta: float, dt):
    """x1 = alpha x0 + c1 u1 + c0 u0 solves x' = beta (u - x) exactly for u linear over dt (a
    float, or an array of dt > 0)."""
    if isinstance(dt, float | int) or np.ndim(dt) == 0:
        h = beta * float(dt)
        alpha = math.exp(-h)
        c = -math.expm1(-h) / h if h > 0.0 else 1.0
        return alpha, 1.0 - c, c - alpha
    bh = beta * np.asarray(dt, dtype=float)
    alpha_a = np.exp(-bh)
    c_a = -np.expm1(-bh) / bh
    return alpha_a, 1.0 - c_a, c_a - alpha_a


class TwoParameterLeastSquares:
    """Normalised continuous LS for y' = w1 theta1 + w2 theta2 on N channels (state in place)."""

    def __init__(
        self,
        n,
        beta,
        gamma,
        k_ls,
        p0,
        theta0,
        theta_min=1e-9,
        info_window=None,
        forgetting=0.0,
        zoh=(False, False),
        kernels: bool = False,
    ) -> None:
        if not (beta > 0.0 and gamma >= 0.0 and k_ls > 0.0 and theta_min > 0.0 and forgetting >= 0.0):
            raise ValueError("need beta > 0, gamma >= 0, k_ls > 0, theta_min > 0, forgetting >= 0")
        if info_window is not None and not info_window > 0.0:
            raise ValueError("info_window must be > 0 s or None")
        self.n = int(n)
        self.beta, self.gamma, self.k_ls = float(beta), float(gamma), float(k_ls)
        self.theta_min = float(theta_min)
        self.info_window = info_window
        self.forgetting = float(forgetting)  # 1/s; keeps P from shrinking to zero in a long run
        self._p0 = np.broadcast_to(np.asarray(p0, dtype=float), (2,)).copy()
        self._theta0 = np.broadcast_to(np.asarray(theta0, dtype=float), (self.n, 2)).copy()
        if np.any(self._p0 <= 0.0) or np.any(self._theta0 < self.theta_min):
            raise ValueError("p0 must be > 0 and theta0 >= theta_min")
        # The state is one (11, N) array (slice_kernels.LS_ROWS), each quantity a contiguous row:
        # theta (N, 2) is a view of its first two rows; P and F as their three distinct entries
        # (cheaper and clearer than (N, 2, 2) einsums).
        self._state = np.zeros((11, self.n))
        self._theta_rows = self._state[0:2]
        self.theta = self._theta_rows.T
        self.p11, self.p12, self.p22 = self._state[2:5]
        self.f11, self.f12, self.f22 = self._state[5:8]
        self.z, self.wf1, self.wf2 = self._state[8:11]
        # a_f and the residual eps of the last numpy step: not state (no step reads them), kept
        # for the residual history of the offline tool (slice_estimation's keep_residuals, numpy
        # only); the kernels do not write them, so they stay as the last numpy step left them.
        self.a_f, self.eps = np.zeros((2, self.n))
        self._prev = np.zeros((3, self.n))  # y, w1, w2 at the last sample
        # A regressor flagged zoh is an input held over the step that ends at the sample it comes
        # with (a heat input applied by an actuator); the others are interpolated linearly.
        self._zoh = tuple(bool(v) for v in zoh)
        self._fresh = np.ones(self.n, dtype=bool)  # filters (re)started: no previous sample yet
        self._any_fresh = True
        # Scratch of a step (no allocation per step at scale): two temporaries, then
        # P W_f^T (q1, q2), W_f P W_f^T (s), the gains w and g, g P W_f^T (gq1, gq2).
        self._tmp = np.zeros((9, self.n))
        self._inside = np.zeros(self.n, dtype=bool)
        # kernels: the step as slice_kernels.ls_update (one pass over the channels, same results)
        self.kernels = bool(kernels)
        self._par = np.array(
            [
                self.beta,
                self.gamma,
                self.k_ls,
                self.theta_min,
                self.forgetting,
                float(self._p0.sum()),
                info_window or 0.0,
            ]
        )
        self._c0s = np.zeros(5)
        self._c_dt = math.nan
        self.reset_filters(np.zeros(self.n))
        self.reset_estimate()

    def reset(self, y: np.ndarray, keep_estimate: bool = False) -> None:
        """The filters restarted at the output sample y (reset_filters); the estimate, P and the
        information too unless keep_estimate."""
        self.reset_filters(y)
        if not keep_estimate:
            self.reset_estimate()

    def reset_estimate(self) -> None:
        """theta := theta0, P := diag(p0), information := 0."""
        self.theta[:] = self._theta0
        self.p11[:], self.p12[:], self.p22[:] = self._p0[0], 0.0, self._p0[1]
        for f in (self.f11, self.f12, self.f22):
            f.fill(0.0)

    def reset_filters(self, y: np.ndarray, mask: np.ndarray | None = None, w=None) -> None:
        """z := y (a_f = 0), W_f := 0: consistent, so a_f = W_f theta holds from the start. With
        the regressors w = (w1, w2) of the same sample the next step interpolates from it (exact);
        without, it holds its own sample over the step. With a bool mask (N,) only those channels
        (the estimate, P and the information are kept either way)."""
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        np.copyto(self.z, y, where=sel)
        for x in (self.wf1, self.wf2, self.a_f, self.eps):
            x[sel] = 0.0
        if w is None:
            self._fresh |= sel
        else:
            for i, v in enumerate((y, w[0], w[1])):
                np.copyto(self._prev[i], v, where=sel)
            self._fresh &= ~sel
        self._any_fresh = bool(self._fresh.any())

    def update(self, y: np.ndarray, w1: np.ndarray, w2: np.ndarray, dt, mask: np.ndarray | None = None) -> np.ndarray:
        """Advance by dt (a float, or one per channel: the time since its last update) with the
        new samples; returns thetahat (N, 2), internal array. With a bool mask (N,) only those
        channels move: the others keep every part of their state (their samples are not read)."""
        if self.kernels:
            return self._update_kernel(y, w1, w2, dt, mask)
        if mask is not None or not (isinstance(dt, float | int) or np.ndim(dt) == 0):
            return self._update_masked(y, w1, w2, dt, mask)
        if dt <= 0.0:
            return self.theta
        return self._step(y, w1, w2, dt)

    def _step(self, y: np.ndarray, w1: np.ndarray, w2: np.ndarray, dt) -> np.ndarray:
        """The update of every channel, dt > 0 a float or one per channel. In place, into the
        scratch rows (the same arithmetic, in the same order, as the equations read)."""
        if self._any_fresh:  # channels whose filters restarted: their first samples
            for i, v in enumerate((y, w1, w2)):
                np.copyto(self._prev[i], v, where=self._fresh)
            self._fresh[:] = False
            self._any_fresh = False
        alpha, c1, c0 = _foh_coefficients(self.beta, dt)
        t, u, q1, q2, s, w, g, gq1, gq2 = self._tmp
        prev = self._prev
        for x, new, old, zoh in (
            (self.z, y, prev[0], False),
            (self.wf1, w1, prev[1], self._zoh[0]),
            (self.wf2, w2, prev[2], self._zoh[1]),
        ):
            x *= alpha
            if zoh:
                np.multiply(1.0 - alpha, new, out=t)
            else:
                np.multiply(c1, new, out=t)
                np.multiply(c0, old, out=u)
                t += u
            x += t
        np.copyto(prev[0], y)
        np.copyto(prev[1], w1)
        np.copyto(prev[2], w2)
        np.subtract(y, self.z, out=self.a_f)
        self.a_f *= self.beta
        f1, f2 = self.wf1, self.wf2
        th1, th2 = self._theta_rows
        eps = self.eps
        np.multiply(f1, th1, out=eps)  # eps = W_f theta - a_f
        eps += np.multiply(f2, th2, out=t)
        eps -= self.a_f
        if self.forgetting > 0.0:
            self._forget(dt)
        np.multiply(self.p11, f1, out=q1)  # q = P W_f^T
        q1 += np.multiply(self.p12, f2, out=t)
        np.multiply(self.p12, f1, out=q2)
        q2 += np.multiply(self.p22, f2, out=t)
        np.multiply(f1, q1, out=s)  # s = W_f P W_f^T >= 0
        s += np.multiply(f2, q2, out=t)
        np.multiply(self.gamma, s, out=w)  # w = k_ls dt / (1 + gamma s)
        w += 1.0
        np.divide(self.k_ls * dt, w, out=w)
        np.multiply(w, s, out=g)  # g = w / (1 + w s)
        g += 1.0
        np.divide(w, g, out=g)
        np.multiply(g, q1, out=gq1)
        np.multiply(g, q2, out=gq2)
        self.p11 -= np.multiply(gq1, q1, out=t)
        self.p12 -= np.multiply(gq1, q2, out=t)
        self.p22 -= np.multiply(gq2, q2, out=t)
        self._keep_positive()
        th1 -= np.multiply(gq1, eps, out=t)
        th2 -= np.multiply(gq2, eps, out=t)
        self._project()
        if self.info_window is not None:
            decay = np.exp(-dt / self.info_window)
            self.f11 *= decay
            self.f12 *= decay
            self.f22 *= decay
        np.multiply(dt, f1, out=t)  # F += dt W_f^T W_f
        self.f11 += np.multiply(t, f1, out=u)
        self.f12 += np.multiply(t, f2, out=u)
        np.multiply(dt, f2, out=t)
        t *= f2
        self.f22 += t
        return self.theta

    def coefficients(self, dt: float) -> np.ndarray:
        """(alpha, c1, c0, grow, decay) of a step over dt as the numpy step computes them (the
        kernels' common dt; cached for the last dt)."""
        if dt != self._c_dt:
            ok = dt > 0.0
            alpha, c1, c0 = _foh_coefficients(self.beta, dt) if ok else (math.nan,) * 3
            grow = float(np.exp(self.forgetting * dt)) if ok and self.forgetting > 0.0 else 1.0
            decay = float(np.exp(-dt / self.info_window)) if ok and self.info_window is not None else 1.0
            self._c0s[:] = alpha, c1, c0, grow, decay
            self._c_dt = dt
        return self._c0s

    def _update_kernel(self, y, w1, w2, dt, mask) -> np.ndarray:
        if mask is None and (isinstance(dt, float | int) or np.ndim(dt) == 0):
            if dt <= 0.0:
                return self.theta
            dt0, dts, move, masked = float(dt), self._tmp[0], self._inside, False
        else:
            dts = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, dtype=float), (self.n,)))
            move = dts > 0.0 if mask is None else np.asarray(mask, dtype=bool) & (dts > 0.0)
            if not move.any():
                return self.theta
            dt0, masked = math.nan, True
        slice_kernels.ls_update(
            self._state,
            self._prev,
            self._fresh,
            _c(y),
            _c(w1),
            _c(w2),
            dts,
            move,
            masked,
            dt0,
            self.coefficients(dt0),
            self._par,
            self._zoh[0],
            self._zoh[1],
        )
        if self._any_fresh:
            self._any_fresh = bool(self._fresh.any())
        return self.theta

    _STATE = ("theta", "p11", "p12", "p22", "f11", "f12", "f22", "z", "wf1", "wf2", "a_f", "eps")

    def _update_masked(self, y, w1, w2, dt, mask) -> np.ndarray:
        """The update of the moving channels only: the others' state is put back as it was, and
        their samples (possibly NaN) are replaced by their last ones so no NaN enters."""
        dt = np.broadcast_to(np.asarray(dt, dtype=float), (self.n,))
        move = dt > 0.0 if mask is None else np.asarray(mask, dtype=bool) & (dt > 0.0)
        if not move.any():
            return self.theta
        keep = ~move
        saved = [getattr(self, k)[keep].copy() for k in self._STATE]
        prev = self._prev[:, keep].copy()
        fresh = self._fresh & keep
        y, w1, w2 = (np.where(move, v, self._prev[i]) for i, v in enumerate((y, w1, w2)))
        self._fresh &= move
        self._any_fresh = bool(self._fresh.any())
        self._step(y, w1, w2, np.where(move, dt, 1.0))
        for k, v in zip(self._STATE, saved):
            getattr(self, k)[keep] = v
        self._prev[:, keep] = prev
        self._fresh |= fresh
        self._any_fresh = bool(self._fresh.any())
        return self.theta

    def _project(self) -> None:
        # Projection onto theta_i >= theta_min in the metric of P^-1 (Goodwin & Sin): a violated
        # coordinate is set on its bound and the other moves by -P_ji/P_ii of the violation, the
        # minimiser of the LS cost on the bound.  A plain clamp ignores the correlation in P and
        # lets a correlated estimate run away along the bound.
        th1, th2, lo = self._theta_rows[0], self._theta_rows[1], self.theta_min
        low = self._theta_rows.min()
        if low >= lo:  # on or inside the bounds (the common case): nothing moves
            return
        if low != low:  # a NaN (only from NaN inputs): it spreads as the whole formula has it
            v = np.minimum(th1 - lo, 0.0)
            th1 -= v
            th2 -= (self.p12 / self.p11) * v
            v = np.minimum(th2 - lo, 0.0)
            th2 -= v
            th1 -= (self.p12 / self.p22) * v
            np.maximum(self._theta_rows, lo, out=self._theta_rows)
            return
        # Only the channels that violate a bound move (the others' v is 0).
        i = np.flatnonzero(th1 < lo)
        v = th1[i] - lo
        th1[i] -= v
        th2[i] -= (self.p12[i] / self.p11[i]) * v
        i = np.flatnonzero(th2 < lo)
        v = th2[i] - lo
        th2[i] -= v
        th1[i] -= (self.p12[i] / self.p22[i]) * v
        np.maximum(self._theta_rows, lo, out=self._theta_rows)  # both bounds active: the corner

    def _forget(self, dt: float) -> None:
        # P^-1 decays at the forgetting rate; cap the trace at trace(P0) so P cannot wind up.
        grow = np.exp(self.forgetting * dt)
        cap = float(self._p0.sum())
        scale = np.minimum(grow, cap / np.maximum(self.p11 + self.p22, 1e-300))
        scale = np.maximum(scale, 1.0)
        self.p11 *= scale
        self.p12 *= scale
        self.p22 *= scale

    def _keep_positive(self) -> None:
        # Exact arithmetic keeps P > 0; guard the round-off of a long run.
        tiny = 1e-300
        np.maximum(self.p11, tiny, out=self.p11)
        np.maximum(self.p22, tiny, out=self.p22)
        # |p12| <= sqrt(p11 p22) (1 - 1e-12), checked first without the square root: p12^2
        # below p11 p22 (1 - 1e-11) (less 1e-290, so an underflow takes the exact way) leaves
        # p12 as the clip would. The clip only on a near-singular P.
        t, u = self._tmp[0], self._tmp[1]
        np.multiply(self.p11, self.p22, out=u)
        u *= 1.0 - 1e-11
        u -= 1e-290
        if np.less(np.multiply(self.p12, self.p12, out=t), u, out=self._inside).all():
            return
        lim = np.sqrt(self.p11 * self.p22) * (1.0 - 1e-12)
        np.clip(self.p12, -lim, lim, out=self.p12)

    def excitation(self, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) information about [log(1/theta1), log(theta1/theta2)]: the capacitance and the
        resistance of the model (C1, R1 for eq 3; C2, R2 for eq 4). Into `out` (N, 2) if given."""
        th1, th2 = self._theta_rows
        a, b, c, rho, det, t = self._tmp[:6]
        np.multiply(self.f11, th1, out=a)
        a *= th1
        np.multiply(self.f12, th1, out=b)
        b *= th2
        np.multiply(self.f22, th2, out=c)
        c *= th2
        np.add(a, c, out=rho)  # rho = ridge (a + c) + tiny
        rho *= _RIDGE
        rho += _TINY
        a += rho
        c += rho
        np.multiply(a, c, out=det)  # det = a c - b^2
        det -= np.multiply(b, b, out=t)
        out = np.empty((self.n, 2)) if out is None else out
        np.divide(det, c, out=out[:, 0])  # u = [1, 0]
        np.add(a, c, out=rho)
        rho += np.multiply(2.0, b, out=t)
        np.divide(det, rho, out=out[:, 1])  # u = [1, -1]
        return out

    def identified(self, threshold: float) -> np.ndarray:
        """(N, 2) bool: [capacitance, resistance] identified, i.e. excitation() > threshold."""
        return self.excitation() > threshold
