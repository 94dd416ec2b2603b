"""Small dense linear algebra for the Kalman filters: matrix exponential, exact discretisation of
linear models and of their process noise, and the steady-state (discrete algebraic Riccati) gain.

Everything is numpy only and batched: a leading shape (..., n, n) holds one matrix per slice.

expm(A)
    Scaling and squaring with the [13/13] Pade approximant (Higham 2005, "The scaling and squaring
    method for the matrix exponential revisited", Alg. 2.3 at its top degree): A is divided by
    2^s until its 1-norm is <= theta_13 = 5.37, r13(A/2^s) is squared s times.  s is chosen per
    matrix of the batch.  Accurate to about machine precision times the condition of the problem
    for the small (n <= 10) well-scaled matrices of an RC network or a drive.

discretize(Ac, Bc, dt)           zero-order hold:   x[k+1] = F x[k] + G u[k]
discretize_foh(Ac, Bc, dt)       first-order hold:  x[k+1] = F x[k] + G0 u[k] + G1 u[k+1]
    exact for an input held (ZOH) or linear (FOH) over the step, from one exponential of the
    augmented matrix [[A, B, 0], [0, 0, I/dt], [0, 0, 0]] dt (the upper-right blocks are the
    integrals of e^{A s} B; no inverse of A is needed, so singular A - integrators - is fine).

discretize_noise(Ac, Qc, dt)     Van Loan (1978): Qd = int_0^dt e^{A s} Qc e^{A^T s} ds
    the covariance a white process noise of spectral density Qc adds over one step, from
    expm([[-A, Qc], [0, A^T]] dt) = [[., M12], [0, M22]], Qd = M22^T M12.

steady_state_kalman(F, H, Qd, R)
    the stabilising solution of the filter Riccati equation
        P = F P F^T - F P H^T (H P H^T + R)^-1 H P F^T + Qd        (P = predicted covariance)
    by the structure-preserving doubling algorithm (Chu, Fan, Lin 2005): quadratic convergence,
    one doubling step = twice as many Riccati steps, so slow modes (a physical slice with hours
    of time constant sampled every second) converge in ~30 iterations where the plain recursion
    needs 10^5.  method="iterate" runs the plain recursion (a cross-check).  The result is
    verified: finite, Riccati residual small, and the filter's error dynamics (I - K H) F
    strictly stable; otherwise ValueError (a random walk that no measurement sees, or a mode
    the noise does not excite on the unit circle).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "expm",
    "discretize",
    "discretize_foh",
    "discretize_noise",
    "steady_state_kalman",
]

# Pade [13/13] numerator coefficients b_0..b_13 and the 1-norm bound theta_13 (Higham 2005, Table
# 2.3 and eq. 2.11).
_B13 = (
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
)
_THETA13 = 5.371920351148152


def _square_batch(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2]:
        raise ValueError(f"{name} must have shape (..., n, n), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def expm(a) -> np.ndarray:
    """Matrix exponential of a real (..., n, n) array (each trailing n x n matrix separately)."""
    arr = _square_batch(a, "A")
    shape = arr.shape
    n = shape[-1]
    m = arr.reshape(-1, n, n)
    norm1 = np.abs(m).sum(axis=-2).max(axis=-1)  # max column sum
    s = np.zeros(m.shape[0], dtype=int)
    big = norm1 > _THETA13
    s[big] = np.ceil(np.log2(norm1[big] / _THETA13)).astype(int)
    m = m / np.ldexp(1.0, s)[:, None, None]
    b = _B13
    eye = np.broadcast_to(np.eye(n), m.shape)
    a2 = m @ m
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = m @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    for i in range(int(s.max(initial=0))):
        sel = s > i
        r[sel] = r[sel] @ r[sel]
    return r.reshape(shape)


def _check_dt(dt) -> float:
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    return dt


def _batch_pair(ac, bc) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    a = _square_batch(ac, "Ac")
    b = np.asarray(bc, dtype=float)
    if b.ndim < 2 or b.shape[-2] != a.shape[-1]:
        raise ValueError(f"Bc must have shape (..., {a.shape[-1]}, m), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError("Bc must be finite")
    batch = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, batch + a.shape[-2:])
    b = np.broadcast_to(b, batch + b.shape[-2:])
    return a, b, batch


def discretize(ac, bc, dt) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: (F, G) = (e^{A dt}, int_0^dt e^{A s} ds B).

    ac (..., n, n), bc (..., n, m); leading dimensions broadcast.
    """
    dt = _check_dt(dt)
    a, b, batch = _batch_pair(ac, bc)
    n, k = a.shape[-1], b.shape[-1]
    aug = np.zeros(batch + (n + k, n + k))
    aug[..., :n, :n] = a * dt
    aug[..., :n, n:] = b * dt
    e = expm(aug)
    return e[..., :n, :n].copy(), e[..., :n, n:].copy()


def discretize_foh(ac, bc, dt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact first-order-hold discretisation (input linear between the samples):
    x[k+1] = F x[k] + G0 u[k] + G1 u[k+1].  Returns (F, G0, G1); G0 + G1 is the ZOH G."""
    dt = _check_dt(dt)
    a, b, batch = _batch_pair(ac, bc)
    n, k = a.shape[-1], b.shape[-1]
    aug = np.zeros(batch + (n + 2 * k, n + 2 * k))
    aug[..., :n, :n] = a * dt
    aug[..., :n, n : n + k] = b * dt
    aug[..., n : n + k, n + k :] = np.eye(k)  # u' = (u[k+1] - u[k]) / dt, times dt
    e = expm(aug)
    g_zoh = e[..., :n, n : n + k]
    g1 = e[..., :n, n + k :]
    return e[..., :n, :n].copy(), g_zoh - g1, g1.copy()


def discretize_noise(ac, qc, dt) -> np.ndarray:
    """Van Loan: covariance added over dt by white noise of spectral density qc (..., n, n)
    through x' = A x + w; symmetric positive semidefinite.

    Van Loan's block [[-A, Qc], [0, A^T]] holds e^{+|lambda| dt} next to e^{-|lambda| dt}: for a
    stiff mode (the thesis slice's R3 C3 = 0.02 s sampled at 1 s) the products cancel
    catastrophically.  So the formula is applied over h = dt / 2^s with ||A h||_1 <= 1/2 and the
    result doubled s times, Qd(2h) = Qd(h) + F(h) Qd(h) F(h)^T (exact).
    """
    dt = _check_dt(dt)
    a = _square_batch(ac, "Ac")
    q = _square_batch(qc, "Qc")
    if q.shape[-1] != a.shape[-1]:
        raise ValueError("Qc must be n x n like Ac")
    batch = np.broadcast_shapes(a.shape[:-2], q.shape[:-2])
    a = np.broadcast_to(a, batch + a.shape[-2:])
    q = np.broadcast_to(q, batch + q.shape[-2:])
    n = a.shape[-1]
    norm = float(np.abs(a).sum(axis=-2).max(initial=0.0)) * dt
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    h = dt / 2.0**s
    aug = np.zeros(batch + (2 * n, 2 * n))
    aug[..., :n, :n] = -a * h
    aug[..., :n, n:] = q * h
    aug[..., n:, n:] = np.swapaxes(a, -1, -2) * h
    e = expm(aug)
    f = np.swapaxes(e[..., n:, n:], -1, -2)  # e^{A h}
    qd = _sym(f @ e[..., :n, n:])
    for _ in range(s):
        qd = _sym(qd + f @ qd @ np.swapaxes(f, -1, -2))
        f = f @ f
    return qd


def _scale(x: np.ndarray) -> np.ndarray:
    """Largest |entry| of each matrix of a (b, n, m) batch."""
    return np.abs(x).reshape(x.shape[0], -1).max(axis=1)


def _sym(x: np.ndarray) -> np.ndarray:
    return 0.5 * (x + np.swapaxes(x, -1, -2))


def steady_state_kalman(
    f, h, qd, r, tol: float = 1e-12, max_iter: int | None = None, method: str = "doubling"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady-state Kalman filter for x[k+1] = F x[k] + w (cov Qd), y = H x + v (cov R).

    Shapes F (..., n, n), H (..., p, n), Qd (..., n, n), R (..., p, p), batches broadcast.
    Returns (K, P_pred, P_filt): the measurement-update gain K = P_pred H^T (H P_pred H^T + R)^-1
    (x_filt = x_pred + K (y - H x_pred)), the predicted (a priori) and the filtered (a posteriori)
    error covariances.  R must be positive definite.

    method "doubling" (default, max_iter 100) or "iterate" (the Riccati recursion from P = Qd,
    max_iter 100000).  Convergence: relative change of P below tol.  Raises ValueError when the
    iteration does not converge or the result is not the stabilising solution (an unobservable
    random walk, a marginally stable mode without noise) - naming the batch entries that failed.
    """
    fa = _square_batch(f, "F")
    qa = _square_batch(qd, "Qd")
    ra = _square_batch(r, "R")
    ha = np.asarray(h, dtype=float)
    n, p = fa.shape[-1], ra.shape[-1]
    if ha.ndim < 2 or ha.shape[-2:] != (p, n) or not np.all(np.isfinite(ha)):
        raise ValueError(f"H must be finite with shape (..., {p}, {n}), got {ha.shape}")
    if qa.shape[-1] != n:
        raise ValueError("Qd must be n x n like F")
    batch = np.broadcast_shapes(fa.shape[:-2], ha.shape[:-2], qa.shape[:-2], ra.shape[:-2])
    fa = np.broadcast_to(fa, batch + (n, n)).reshape(-1, n, n)
    ha = np.broadcast_to(ha, batch + (p, n)).reshape(-1, p, n)
    qa = _sym(np.broadcast_to(qa, batch + (n, n)).reshape(-1, n, n))
    ra = _sym(np.broadcast_to(ra, batch + (p, p)).reshape(-1, p, p))
    if np.any(np.linalg.eigvalsh(ra) <= 0.0):
        raise ValueError("R must be positive definite")
    if np.any(np.linalg.eigvalsh(qa) < -1e-9 * _scale(qa)[:, None]):
        raise ValueError("Qd must be positive semidefinite")
    ht = np.swapaxes(ha, -1, -2)
    eye = np.broadcast_to(np.eye(n), fa.shape)

    converged = np.zeros(fa.shape[0], dtype=bool)
    if method == "doubling":
        iters = 100 if max_iter is None else int(max_iter)
        # X = A^T X (I + G X)^-1 A + Hq  with A = F^T, G = H^T R^-1 H, Hq = Qd  (X = P_pred)
        ak = np.swapaxes(fa, -1, -2).copy()
        gk = _sym(ht @ np.linalg.solve(ra, ha))
        xk = qa.copy()
        with np.errstate(all="ignore"):
            for _ in range(iters):
                w = eye + gk @ xk
                w_a = np.linalg.solve(w, ak)  # W^-1 A
                w_g = np.linalg.solve(w, gk)  # W^-1 G
                at = np.swapaxes(ak, -1, -2)
                x_new = _sym(xk + at @ xk @ w_a)
                gk = _sym(gk + ak @ w_g @ at)
                ak = ak @ w_a
                bad = ~np.all(np.isfinite(x_new.reshape(x_new.shape[0], -1)), axis=1)
                change = _scale(x_new - xk)
                converged = ~bad & (change <= tol * np.maximum(_scale(x_new), 1e-300))
                xk = x_new
                if converged.all() or bad.all():
                    break
        p_pred = xk
    elif method == "iterate":
        iters = 100000 if max_iter is None else int(max_iter)
        p_pred = qa.copy()
        ft = np.swapaxes(fa, -1, -2)
        with np.errstate(all="ignore"):
            for _ in range(iters):
                s = ha @ p_pred @ ht + ra
                k = np.swapaxes(np.linalg.solve(s, ha @ p_pred), -1, -2)
                p_filt = p_pred - k @ ha @ p_pred
                p_new = _sym(fa @ p_filt @ ft + qa)
                change = _scale(p_new - p_pred)
                converged = change <= tol * np.maximum(_scale(p_new), 1e-300)
                p_pred = p_new
                if converged.all() or not np.all(np.isfinite(p_pred)):
                    break
    else:
        raise ValueError(f"method must be 'doubling' or 'iterate', got {method!r}")

    idx = np.flatnonzero(~converged)
    if idx.size:
        raise ValueError(
            f"Riccati iteration did not converge for batch entries {idx.tolist()} "
            "(a state that no measurement observes and that does not decay - e.g. an unmeasured "
            "random walk - or tol too tight for max_iter)"
        )
    s = ha @ p_pred @ ht + ra
    k = np.swapaxes(np.linalg.solve(s, ha @ p_pred), -1, -2)  # P H^T S^-1 (S, P symmetric)
    p_filt = _sym(p_pred - k @ ha @ p_pred)
    closed = (eye - k @ ha) @ fa
    rho = np.abs(np.linalg.eigvals(closed)).max(axis=-1)
    unstable = np.flatnonzero(~(rho < 1.0 - 1e-12))
    if unstable.size:
        raise ValueError(
            f"Riccati solution is not stabilising for batch entries {unstable.tolist()} "
            f"(spectral radius of (I - K H) F = {rho[unstable].tolist()}): the model is not "
            "detectable from the measurements or the noise does not reach a marginal mode"
        )
    residual = fa @ p_filt @ np.swapaxes(fa, -1, -2) + qa - p_pred
    if np.any(_scale(residual) > 1e-6 * np.maximum(_scale(p_pred), 1e-300)):
        raise ValueError("Riccati solution failed its residual check (ill-conditioned model)")
    out_shape = batch
    return (k.reshape(out_shape + (n, p)), p_pred.reshape(out_shape + (n, n)), p_filt.reshape(out_shape + (n, n)))
