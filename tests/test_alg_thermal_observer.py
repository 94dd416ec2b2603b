"""T1 and heat-rate RISE observers against the simulated thermal plant's ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise import convergence_time, critically_damped_gains, rise_stability
from kilnd.algorithms.rise_slices import RiseSliceObservers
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


# ---------------------------------------------------------------------------------------------
# convergence time and lost inputs
# ---------------------------------------------------------------------------------------------
def test_convergence_time_is_when_an_error_has_died_down_to_five_percent():
    rc = SliceRC.from_values([THESIS])
    k1, tau = critically_damped_gains(0.5)
    t_conv = convergence_time(k1, tau)
    assert t_conv == pytest.approx(4.744 / 0.5, rel=1e-3)  # (1 + w t) e^(-w t) = 0.05
    # The observer from a 100 K wrong start on a slice at rest (it starts with the proportional
    # kick, so a little faster than eps'(0) = 0): within 5 % after t_conv, not long before it.
    plant = ThermalPlant(rc, AMB, AMB)
    t1, t2, t3, _ = rc.steady_state(np.array([100.0]), AMB)
    plant.reset(np.column_stack([t1, t2, t3]))
    obs = T1Observer(rc, k1, 0.0, tau)
    obs.reset(plant.t1 + 100.0, plant.t2, plant.t3)
    dt = 0.005
    err = []
    for _ in range(int(2 * t_conv / dt)):
        plant.step(dt, np.array([100.0]))
        err.append(obs.step(plant.t2, plant.t3, dt)[0] - plant.t1[0])
    t = dt * np.arange(1, len(err) + 1)
    err = np.abs(np.array(err))
    assert np.max(err[t >= t_conv]) < 5.0
    assert np.max(err[t >= 0.75 * t_conv]) > 5.0
    # an overdamped pair settles with its slow pole (~3 of its time constants), arrays per slice
    times = convergence_time(np.array([1.0, 3.0]), np.array([2.0, 100.0]))
    slow = (4.0 - np.sqrt(16.0 - 4.0 * 4.0 / 100.0)) / 2.0
    assert times[1] == pytest.approx(math.log(20.0) / slow, rel=0.05)
    assert times[0] < times[1]


def test_a_masked_step_freezes_the_other_slices_exactly():
    rc = SliceRC.from_values([THESIS] * 3)
    plant = ThermalPlant(rc, AMB, AMB)
    obs, qobs = T1Observer(rc, 1.0, 0.02, 2.0), HeatRateObserver(rc, 1.0, 0.0, 2.0)
    one, qone = (
        T1Observer(SliceRC.from_values([THESIS]), 1.0, 0.02, 2.0),
        HeatRateObserver(SliceRC.from_values([THESIS]), 1.0, 0.0, 2.0),
    )
    obs.reset(np.full(3, 300.0), plant.t2, plant.t3)
    qobs.reset(0.0, obs.t1_hat, plant.t2)
    one.reset(np.full(1, 300.0), plant.t2[:1], plant.t3[:1])
    qone.reset(0.0, one.t1_hat, plant.t2[:1])
    moving = np.array([True, False, False])
    frozen_t1, frozen_q = obs.t1_hat[1:].copy(), qobs.q_hat[1:].copy()
    for _ in range(300):
        plant.step(0.1, 100.0)
        t2, t3 = plant.t2.copy(), plant.t3.copy()
        t2[1:] = np.nan  # what a lost input reads: never seen by a frozen slice
        obs.step(t2, t3, 0.1, moving)
        qobs.step(obs.t1_hat, t2, 0.1, moving)
        one.step(plant.t2[:1], plant.t3[:1], 0.1)
        qone.step(one.t1_hat, plant.t2[:1], 0.1)
    np.testing.assert_array_equal(obs.t1_hat[1:], frozen_t1)
    np.testing.assert_array_equal(qobs.q_hat[1:], frozen_q)
    assert obs.t1_hat[0] == one.t1_hat[0] and qobs.q_hat[0] == qone.q_hat[0]  # as if alone


def _lost_input_run(dt=10.0, at=7200.0, gap=1800.0, hours=5.0):
    """Four lab slices heated from ambient, noise-free: 0 keeps its inputs; 1 loses T2 and T3
    for `gap` s and is frozen, then bridged (RiseSliceObservers); 2 is fed the held last values
    instead (what the thermal task did before); 3 is frozen and restarted when they return.
    Returns times and the T1 hat and q hat errors, (steps, 4)."""
    rc = SliceRC.from_values([LAB] * 4)
    plant = ThermalPlant(rc, AMB, AMB)
    obs = RiseSliceObservers(rc, (-0.999, 0.0, 4000.0), (-0.9995, 0.0, 8000.0), dt)
    obs.reset(plant.t2, plant.t3)
    held = (plant.t2[2], plant.t3[2])  # the last good values of slice 2
    t, e1, eq = [], [], []
    for k in range(int(hours * 3600 / dt)):
        now = (k + 1) * dt
        plant.step(dt, np.full(4, 900.0))
        t2, t3 = plant.t2.copy(), plant.t3.copy()
        lost = at <= now < at + gap
        if lost:
            t2[2], t3[2] = held
        else:
            held = (t2[2], t3[2])
        if now == at + gap:
            obs.reset(t2, t3, mask=np.array([False, False, False, True]))
        t1_hat, q_hat = obs.step(t2, t3, dt, np.array([True, not lost, True, not lost]))
        t.append(now)
        e1.append(t1_hat - plant.t1)
        eq.append(q_hat - plant.q_w)
    return np.array(t), np.array(e1), np.array(eq), obs


def test_a_slice_blind_for_30_minutes_is_bridged_over_the_true_elapsed_time():
    t, e1, eq, obs = _lost_input_run()
    back = t >= 7200.0 + 1800.0
    ref = np.max(np.abs(e1[back, 0]))  # the lab gains' own lag behind a heat-up
    assert 3.0 < ref < 20.0
    # Bridged with the inputs linear across the gap: as good as the slice that never lost them.
    assert np.max(np.abs(e1[back, 1] - e1[back, 0])) < 1.0
    assert np.max(np.abs(eq[back, 1] - eq[back, 0])) < 0.05 * np.max(np.abs(eq[back, 0])) + 5.0
    # Neither alternative is: held inputs are integrated as a slice that stopped heating, and a
    # restart repeats the start transient (the quasi-steady guess is far off mid heat-up).
    assert np.max(np.abs(e1[back, 2])) > 10 * ref
    assert np.max(np.abs(e1[back, 3])) > 10 * ref
    assert obs.gap[1] == 10.0 and obs.substep[1] == pytest.approx(100.0)  # 0.1 / (k1 + 1)


def test_a_slice_blind_for_longer_than_three_convergence_times_restarts():
    rc = SliceRC.from_values([THESIS] * 2)
    obs = RiseSliceObservers(rc, (1.0, 0.0, 2.0), (1.0, 0.0, 2.0), 0.1)
    t2, t3 = np.array([300.0, 300.0]), np.array([200.0, 200.0])
    obs.reset(t2, t3)
    frozen = np.array([True, False])
    steps = int(obs.restart_after[1] / 0.1) + 1
    for _ in range(steps):
        obs.step(t2, t3, 0.1, frozen)
    assert not obs.restarted.any()
    t2b, t3b = np.array([300.0, 500.0]), np.array([200.0, 260.0])
    t1_hat, q_hat = obs.step(t2b, t3b, 0.1, np.array([True, True]))
    assert obs.restarted.tolist() == [False, True]
    assert obs.gap[1] == pytest.approx(0.1 * (steps + 1))
    q0 = (500.0 - 260.0) / THESIS["r2"]  # the quasi-steady profile of the new sample
    assert q_hat[1] == pytest.approx(q0) and t1_hat[1] == pytest.approx(500.0 + THESIS["r1"] * q0)
