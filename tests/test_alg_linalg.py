"""Matrix exponential, exact discretisation, Van Loan noise and the steady-state Kalman gain,
against analytic results."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.linalg import (
    discretize,
    discretize_foh,
    discretize_noise,
    expm,
    steady_state_kalman,
)


def _expm_eig(a: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eig(a)
    return (v * np.exp(w)[..., None, :] @ np.linalg.inv(v)).real


# ------------------------------------------------------------------------------------ expm
def test_expm_rotation_and_nilpotent():
    w, t = 2.0, 3.0
    r = expm(np.array([[0.0, -w], [w, 0.0]]) * t)
    np.testing.assert_allclose(r, [[math.cos(w * t), -math.sin(w * t)], [math.sin(w * t), math.cos(w * t)]], atol=1e-14)
    n = np.diag([1.0, 1.0, 1.0], k=1) * 5.0  # Jordan block: exp = I + N + N^2/2 + N^3/6
    ref = np.eye(4) + n + n @ n / 2 + n @ n @ n / 6
    np.testing.assert_allclose(expm(n), ref, rtol=1e-14)
    np.testing.assert_allclose(expm(np.zeros((3, 3))), np.eye(3), rtol=1e-15)


def test_expm_large_norm_and_stiff():
    # 1-norm 3000: 10 squarings; exp(-1000) underflows cleanly to 0
    a = np.diag([-1000.0, -1.0, 0.5])
    np.testing.assert_allclose(expm(a), np.diag(np.exp([-1000.0, -1.0, 0.5])), rtol=1e-12, atol=1e-300)
    a = np.array([[-50.0, 49.0], [0.0, -1.0]])  # non-normal
    e = np.exp([-50.0, -1.0])
    ref = np.array([[e[0], 49.0 * (e[1] - e[0]) / 49.0], [0.0, e[1]]])
    np.testing.assert_allclose(expm(a), ref, rtol=1e-12, atol=1e-20)


def test_expm_batched_matches_eigendecomposition_and_inverse():
    rng = np.random.default_rng(0)
    scales = np.array([1e-3, 0.3, 3.0, 30.0])[:, None, None]  # different squarings per matrix
    m = rng.standard_normal((4, 5, 5))
    sym = (m + np.swapaxes(m, 1, 2)) * scales
    w, v = np.linalg.eigh(sym)
    ref = np.einsum("bij,bj,bkj->bik", v, np.exp(w), v)
    got = expm(sym)
    assert got.shape == (4, 5, 5)
    rel = np.abs(got - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
    assert np.all(rel < 1e-12)
    a = rng.standard_normal((2, 3, 6, 6))  # general, two batch dimensions
    prod = expm(a) @ expm(-a)
    np.testing.assert_allclose(prod, np.broadcast_to(np.eye(6), prod.shape), atol=1e-11)
    np.testing.assert_allclose(expm(a), _expm_eig(a), rtol=1e-9, atol=1e-11)


def test_expm_rejects_bad_input():
    with pytest.raises(ValueError):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError):
        expm(np.array([[np.nan, 0.0], [0.0, 1.0]]))


# ------------------------------------------------------------------------------------ discretize
def test_discretize_analytic_cases():
    dt = 0.7
    f, g = discretize(np.zeros((1, 1)), np.ones((1, 1)), dt)  # integrator
    np.testing.assert_allclose([f[0, 0], g[0, 0]], [1.0, dt])
    f, g = discretize(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), dt)
    np.testing.assert_allclose(f, [[1.0, dt], [0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(g[:, 0], [dt**2 / 2, dt], atol=1e-15)
    a = np.array([0.5, 3.0, 400.0])  # batch of first-order lags x' = -a x + u, one stiff
    f, g = discretize(-a[:, None, None], np.ones((3, 1, 1)), dt)
    np.testing.assert_allclose(f[:, 0, 0], np.exp(-a * dt), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(g[:, 0, 0], -np.expm1(-a * dt) / a, rtol=1e-12)


def _simulate(a, b, x0, u_of_t, dt, n=4000):
    """RK4 reference of x' = A x + B u(t) over [0, dt]."""
    h = dt / n
    x = np.array(x0, dtype=float)
    f = lambda t, x: a @ x + b @ np.atleast_1d(u_of_t(t))
    for i in range(n):
        t = i * h
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_zoh_and_foh_match_simulation():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((3, 3)) - 2.0 * np.eye(3)
    b = rng.standard_normal((3, 2))
    x0, u0, u1 = rng.standard_normal(3), rng.standard_normal(2), rng.standard_normal(2)
    dt = 0.9
    f, g = discretize(a, b, dt)
    np.testing.assert_allclose(f @ x0 + g @ u0, _simulate(a, b, x0, lambda t: u0, dt), rtol=1e-9, atol=1e-12)
    f1, g0, g1 = discretize_foh(a, b, dt)
    ref = _simulate(a, b, x0, lambda t: u0 + (u1 - u0) * t / dt, dt)
    np.testing.assert_allclose(f1 @ x0 + g0 @ u0 + g1 @ u1, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(f1, f, rtol=1e-14)
    np.testing.assert_allclose(g0 + g1, g, rtol=1e-12, atol=1e-15)
    f, g0, g1 = discretize_foh(np.zeros((1, 1)), np.ones((1, 1)), 0.5)  # trapezoid rule
    np.testing.assert_allclose([g0[0, 0], g1[0, 0]], [0.25, 0.25])


def test_discretize_rejects_bad_dt_and_shapes():
    with pytest.raises(ValueError):
        discretize(np.eye(2), np.ones((2, 1)), 0.0)
    with pytest.raises(ValueError):
        discretize(np.eye(2), np.ones((3, 1)), 1.0)


# ------------------------------------------------------------------------------------ Van Loan
def test_noise_random_walk_integrated_random_walk_and_ou():
    q, dt = 2.5, 0.4
    np.testing.assert_allclose(discretize_noise(np.zeros((1, 1)), [[q]], dt), [[q * dt]])
    qd = discretize_noise(np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([0.0, q]), dt)
    np.testing.assert_allclose(qd, q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), rtol=1e-13)
    a = np.array([0.3, 5.0, 300.0])  # OU, one stiff (a dt = 120)
    qd = discretize_noise(-a[:, None, None], np.full((3, 1, 1), q), dt)
    np.testing.assert_allclose(qd[:, 0, 0], q * -np.expm1(-2 * a * dt) / (2 * a), rtol=1e-12)


def test_noise_stiff_network_is_accurate_and_positive():
    """Thesis slice (R3 C3 = 0.02 s) with T1 a random walk, sampled at 1 s: plain Van Loan
    cancels catastrophically here (e^{+53} next to e^{-53}); the doubled form must not."""
    g1, g2, g3 = 1 / 4.0, 1 / 1.5, 1 / 0.1
    a = np.array([[0.0, 0.0, 0.0], [g1 / 0.8, -(g1 + g2) / 0.8, g2 / 0.8], [0.0, g2 / 0.2, -(g2 + g3) / 0.2]])
    qc = np.diag([10.0, 0.0, 0.0])
    qd = discretize_noise(a, qc, 1.0)
    assert np.all(np.linalg.eigvalsh(qd) > -1e-12)
    # reference: sum of exactly propagated sub-steps Qd(h) ~ h Qc + ..., h = 1 ms (midpoint)
    n = 1000
    h = 1.0 / n
    e = _expm_eig(a * h)
    step = _expm_eig(a * h / 2)
    acc = np.zeros((3, 3))
    m = step.copy()
    for _ in range(n):
        acc += m @ qc @ m.T * h
        m = e @ m
    np.testing.assert_allclose(qd, acc, rtol=1e-5, atol=1e-10)


# ------------------------------------------------------------------------------------ Riccati
def test_scalar_random_walk_closed_form():
    q, r = np.array([0.3, 4.0, 1e-4]), np.array([2.0, 0.1, 1.0])
    k, p, pf = steady_state_kalman(np.ones((3, 1, 1)), np.ones((3, 1, 1)), q[:, None, None], r[:, None, None])
    p_ref = (q + np.sqrt(q * q + 4 * q * r)) / 2  # P = P - P^2/(P+r) + q
    np.testing.assert_allclose(p[:, 0, 0], p_ref, rtol=1e-12)
    np.testing.assert_allclose(k[:, 0, 0], p_ref / (p_ref + r), rtol=1e-12)
    np.testing.assert_allclose(pf[:, 0, 0], p_ref * r / (p_ref + r), rtol=1e-12)


@pytest.mark.parametrize("lam", [0.01, 0.5, 3.0])
def test_alpha_beta_filter_closed_form(lam):
    """Position measured, discrete white-noise acceleration Q = sa^2 G G^T (G = [dt^2/2, dt]):
    Kalata's tracking index lam = sa dt^2 / sv fixes the steady gains (alpha, beta = K1 dt):
    beta = 2 (2 - alpha) - 4 sqrt(1 - alpha) and lam^2 = beta^2 / (1 - alpha)."""
    dt, sv = 0.1, 0.5
    sa = lam * sv / dt**2
    gam = np.array([[dt**2 / 2], [dt]])
    f = np.array([[1.0, dt], [0.0, 1.0]])
    k, _, _ = steady_state_kalman(f, np.array([[1.0, 0.0]]), sa**2 * gam @ gam.T, [[sv**2]])
    alpha, beta = k[0, 0], k[1, 0] * dt
    assert beta == pytest.approx(2 * (2 - alpha) - 4 * math.sqrt(1 - alpha), rel=1e-9)
    assert beta**2 / (1 - alpha) == pytest.approx(lam**2, rel=1e-9)


def test_doubling_matches_the_riccati_recursion_batched():
    rng = np.random.default_rng(2)
    b, n, p = 6, 4, 2
    a = rng.standard_normal((b, n, n))
    a = 0.99 * a / np.abs(np.linalg.eigvals(a)).max(axis=1)[:, None, None]  # stable
    a[0] = np.array([[1.0, 0.1, 0, 0], [0, 1.0, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 0.3]])  # marginal
    h = rng.standard_normal((b, p, n))
    w = rng.standard_normal((b, n, n))
    qd = w @ np.swapaxes(w, 1, 2) * 0.1
    r = np.broadcast_to(np.eye(p) * 0.5, (b, p, p))
    k1, p1, f1 = steady_state_kalman(a, h, qd, r)
    k2, p2, f2 = steady_state_kalman(a, h, qd, r, tol=1e-13, method="iterate")
    np.testing.assert_allclose(p1, p2, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(k1, k2, rtol=1e-7, atol=1e-12)
    # fixed point and optimality: P_filt = (I - K H) P_pred, P_pred = F P_filt F^T + Q
    np.testing.assert_allclose(a @ f1 @ np.swapaxes(a, 1, 2) + qd, p1, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(f1, p1 - k1 @ h @ p1, rtol=1e-10, atol=1e-12)


def test_slow_mode_converges_by_doubling():
    """A random walk seen through a noisy sensor sampled much faster than the filter moves
    (gain 1e-4): ~10^5 Riccati steps, a few dozen doublings."""
    q, r = 1e-8, 1.0
    k, p, _ = steady_state_kalman(np.eye(1), np.eye(1), [[q]], [[r]])
    p_ref = (q + math.sqrt(q * q + 4 * q * r)) / 2
    assert p[0, 0] == pytest.approx(p_ref, rel=1e-10)
    with pytest.raises(ValueError, match="did not converge"):
        steady_state_kalman(np.eye(1), np.eye(1), [[q]], [[r]], method="iterate", max_iter=1000)


def test_undetectable_or_unexcited_models_are_refused():
    with pytest.raises(ValueError, match="did not converge|not stabilising"):
        # a random walk that no measurement sees
        steady_state_kalman(np.eye(2), [[1.0, 0.0]], np.eye(2) * 0.1, [[1.0]])
    with pytest.raises(ValueError, match=r"entries \[1\]"):  # names the failing slice
        steady_state_kalman(np.stack([np.diag([1.0, 0.5]), np.eye(2)]), [[1.0, 0.0]], np.eye(2) * 0.1, [[1.0]])
    with pytest.raises(ValueError, match="not stabilising"):
        # a constant without process noise: the gain decays to 0, no stabilising solution
        steady_state_kalman(np.eye(1), np.eye(1), [[0.0]], [[1.0]])
    with pytest.raises(ValueError, match="positive definite"):
        steady_state_kalman(np.eye(1), np.eye(1), [[1.0]], [[0.0]])
    # an unobservable but stable mode is fine (detectable)
    k, p, _ = steady_state_kalman(np.diag([1.0, 0.5]), [[1.0, 0.0]], np.eye(2) * 0.1, [[1.0]])
    assert p[1, 1] == pytest.approx(0.1 / (1 - 0.25))
    assert k[1, 0] == pytest.approx(0.0, abs=1e-12)
