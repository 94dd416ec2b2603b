"""T1 and heat-rate RISE observers against the simulated thermal plant's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise import critically_damped_gains, rise_stability
from kilnd.algorithms.thermal_observer import HeatRateObserver, T1Observer
from sim_hardware.plant.thermal import ThermalPlant

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
LAB = dict(r1=0.62, c1=10800.0, r2=0.58, c2=24100.0, r3=5e-4, c3=7500.0, r_air=0.22)
AMB = 25.0


def _run(rc, q_of_t, dt, t_end, gains=(1.0, 0.02, 2.0), t1_guess=300.0, noise=0.0, q_gains=None, seed=0):
    """Plant + observers; returns times and (T1hat - T1), (qhat - q) histories, shape (steps, N)."""
    plant = ThermalPlant(rc, AMB, AMB)
    obs = T1Observer(rc, *gains)
    obs.reset(np.full(rc.n, t1_guess), plant.t2, plant.t3)
    qobs = None
    if q_gains is not None:
        qobs = HeatRateObserver(rc, *q_gains)
        qobs.reset(np.zeros(rc.n), obs.t1_hat, plant.t2)
    rng = np.random.default_rng(seed)
    steps = int(round(t_end / dt))
    t = np.arange(1, steps + 1) * dt
    e1 = np.zeros((steps, rc.n))
    eq = np.zeros((steps, rc.n))
    for k in range(steps):
        q = q_of_t(k * dt)
        plant.step(dt, q)
        t2 = plant.t2 + noise * rng.standard_normal(rc.n)
        t3 = plant.t3 + noise * rng.standard_normal(rc.n)
        t1_hat = obs.step(t2, t3, dt)
        e1[k] = t1_hat - plant.t1
        if qobs is not None:
            eq[k] = qobs.step(t1_hat, t2, dt) - q
    return t, e1, eq


def test_t1_observer_converges_on_thesis_slice_from_wrong_guess():
    rc = SliceRC.from_values([THESIS])
    t, e1, _ = _run(rc, lambda _: 100.0, 0.1, 90.0, t1_guess=300.0)  # true T1(0) = 25 degC
    assert abs(e1[0, 0]) > 150.0  # it really starts wrong
    settled = t >= 60.0
    assert np.max(np.abs(e1[settled])) < 0.1


def test_t1_observer_bounded_with_half_degree_noise():
    rc = SliceRC.from_values([THESIS])
    t, e1, _ = _run(rc, lambda _: 100.0, 0.1, 120.0, noise=0.5)
    settled = e1[t >= 40.0, 0]
    # R1 C2 = 3.2 s turns T2 noise into T1 noise (about R1 C2 (k1+1)); it must not drift or grow
    assert abs(np.mean(settled)) < 1.0
    assert np.std(settled) < 5.0
    assert np.max(np.abs(settled)) < 20.0
    first, last = np.std(settled[: len(settled) // 2]), np.std(settled[len(settled) // 2 :])
    assert last < 1.5 * first


def test_t1_observer_vectorised_matches_single_slice_runs():
    rows = [THESIS, dict(THESIS, r1=2.0, c2=1.5), dict(THESIS, c1=1.0, r2=3.0, r_air=1.0)]
    rc = SliceRC.from_values(rows)
    q = np.array([100.0, 60.0, 150.0])
    gains = (np.array([1.0, 2.0, 0.5]), 0.02, np.array([2.0, 1.0, 3.0]))
    t, e_all, _ = _run(rc, lambda _: q, 0.1, 90.0, gains=gains)
    assert np.max(np.abs(e_all[t >= 60.0])) < 0.1  # every slice converges
    for i, row in enumerate(rows):
        _, e_one, _ = _run(
            SliceRC.from_values([row]), lambda _: q[i : i + 1], 0.1, 90.0, gains=(gains[0][i], 0.02, gains[2][i])
        )
        np.testing.assert_allclose(e_all[:, i], e_one[:, 0], rtol=0, atol=1e-9)


def _sampled_loop_diverges(dt: float, a: np.ndarray, tau: float) -> np.ndarray:
    """Observer on a constant-T1 plant (T2 stepped exactly), one gain per slice."""
    n = a.shape[0]
    rc = SliceRC.from_values([THESIS] * n)
    t1, t3 = 500.0, 100.0
    lam = 1.0 / (rc.r1 * rc.c2) + 1.0 / (rc.r2 * rc.c2)
    t2_ss = (t1 / (rc.r1 * rc.c2) + t3 / (rc.r2 * rc.c2)) / lam
    t2 = np.full(n, 300.0)
    obs = T1Observer(rc, a - 1.0, 0.0, tau)
    obs.reset(np.full(n, 400.0), t2, np.full(n, t3))
    decay = np.exp(-lam * dt)
    with np.errstate(all="ignore"):  # the unstable ones overflow, by design
        for _ in range(1500):
            t2 = t2_ss + (t2 - t2_ss) * decay
            t1_hat = obs.step(t2, np.full(n, t3), dt)
    return ~(np.abs(t1_hat - t1) < 1.0)


@pytest.mark.parametrize("tau", [0.5, 1.0, 3.0])
def test_rise_stability_bound_matches_the_sampled_loop(tau):
    dt = 0.1
    a_crit = 4.0 / (dt * (2.0 + dt / tau))  # bound g (2 + dt/tau) < 4 with g = dt (k1+1)
    a = a_crit * np.array([0.5, 0.9, 0.97, 1.03, 1.1, 1.5])
    diverged = _sampled_loop_diverges(dt, a, tau)
    predicted_unstable = np.array([not rise_stability(dt, ai - 1.0, tau)[0] for ai in a])
    np.testing.assert_array_equal(diverged, [False, False, False, True, True, True])
    np.testing.assert_array_equal(predicted_unstable, diverged)
    if tau != 1.0:
        # erratum 10 as printed (g = dt (k1+1)/tau) misplaces the bound by the factor tau
        erratum = np.array([(dt * ai / tau) * (2.0 + dt / tau) >= 4.0 for ai in a])
        assert not np.array_equal(erratum, diverged)


def test_rise_stability_returns_per_sample_gain():
    assert rise_stability(0.1, 1.0, 2.0) == (True, pytest.approx(0.2))
    assert rise_stability(1.0, 3.0, 1.0)[0] is False


def test_heat_rate_observer_converges_and_tracks_a_step():
    rc = SliceRC.from_values([THESIS])
    t, e1, eq = _run(rc, lambda s: 100.0 if s < 60.0 else 150.0, 0.1, 120.0, q_gains=(1.0, 0.0, 2.0))
    assert abs(eq[0, 0]) > 50.0  # starts at qhat = 0
    assert np.max(np.abs(eq[(t >= 40.0) & (t < 60.0)])) < 0.5
    assert np.max(np.abs(eq[t >= 90.0])) < 0.5  # the 50 W step is tracked
    assert np.max(np.abs(eq[(t >= 62.0) & (t < 64.0)])) > 1.0  # ...and was seen as a transient


def test_thesis_slice_at_one_second_sampling():
    rc = SliceRC.from_values([THESIS])
    t, e1, eq = _run(rc, lambda _: 100.0, 1.0, 120.0, gains=(0.0, 0.0, 4.0), q_gains=(0.0, 0.0, 4.0))
    assert np.max(np.abs(e1[t >= 80.0])) < 0.2
    assert np.max(np.abs(eq[t >= 80.0])) < 0.5


@pytest.mark.slow
def test_physical_lab_slice_with_recommended_gains():
    """Hours-long R1 C2: a < 1/s (k1 < 0) and tau of ~1000 s; dt = 1 s, 0.1 degC noise."""
    rc = SliceRC.from_values([LAB])
    k1, tau = critically_damped_gains(1e-3)
    k11, tau_q = critically_damped_gains(5e-4)
    assert -1.0 < k1 < 0.0
    t, e1, eq = _run(
        rc, lambda _: 800.0, 1.0, 5 * 3600.0, gains=(k1, 0.0, tau), t1_guess=AMB, q_gains=(k11, 0.0, tau_q), noise=0.1
    )
    late = t >= 3 * 3600.0
    # T1 is still rising (by ~1000 degC over the run); noise gain R1 C2 (k1+1) = 30
    assert abs(np.mean(e1[late])) < 2.5 and np.std(e1[late]) < 5.0
    assert abs(np.mean(eq[late])) < 20.0 and np.std(eq[late]) < 50.0  # of 800 W


def test_rejects_gains_without_a_stable_linear_part():
    rc = SliceRC.from_values([THESIS])
    with pytest.raises(ValueError):
        T1Observer(rc, -1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        HeatRateObserver(rc, 1.0, 0.0, 0.0)


def test_masked_reset_restarts_only_the_selected_slices():
    rc = SliceRC.from_values([THESIS] * 3)
    plant = ThermalPlant(rc, AMB, AMB)
    obs, ref = T1Observer(rc, 1.0, 0.02, 2.0), T1Observer(rc, 1.0, 0.02, 2.0)
    qobs = HeatRateObserver(rc, 1.0, 0.0, 2.0)
    for o in (obs, ref):
        o.reset(np.full(3, 300.0), plant.t2, plant.t3)
    qobs.reset(0.0, obs.t1_hat, plant.t2)
    mask = np.array([False, True, False])
    for k in range(900):
        if k == 300:
            obs.reset(np.full(3, -999.0), plant.t2, mask=mask)
            qobs.reset(np.full(3, -999.0), obs.t1_hat, mask=mask)
            assert obs.t1_hat[1] == -999.0 and obs.t1_hat[0] == ref.t1_hat[0]
            assert qobs.q_hat[1] == -999.0 and abs(qobs.q_hat[0] - 100.0) < 1.0
        plant.step(0.1, 100.0)
        obs.step(plant.t2, plant.t3, 0.1)
        ref.step(plant.t2, plant.t3, 0.1)
        qobs.step(obs.t1_hat, plant.t2, 0.1)
    np.testing.assert_array_equal(obs.t1_hat[~mask], ref.t1_hat[~mask])
    assert np.max(np.abs(obs.t1_hat - plant.t1)) < 0.1  # the restarted slice converged again
    assert np.max(np.abs(qobs.q_hat - 100.0)) < 0.5
