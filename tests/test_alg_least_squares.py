"""Least-squares RC estimation against the simulated thermal plant (thesis slice, dt = 0.1 s)."""

from __future__ import annotations

import numpy as np
import pytest

from kilnd.algorithms.least_squares import TwoParameterLeastSquares
from kilnd.algorithms.rc_least_squares import Layer2LeastSquares, ThermalLeastSquares
from kilnd.algorithms.rc_model import SliceRC
from sim_hardware.plant.thermal import ThermalPlant

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
AMB = 25.0
LS_ARGS = dict(beta=2.0, gamma=1.0, k_ls=1.0, p0=1.0, theta0=[1.0, 1.0])


def _excited(t: float) -> float:
    """Sinusoid plus a slow square wave around 100 W."""
    return 100.0 + 50.0 * np.sin(2 * np.pi * t / 10) + 30.0 * np.sign(np.sin(2 * np.pi * t / 37))


def _run(rc, q_of_t, t_end, dt=0.1, from_steady_state=False, **kw):
    plant = ThermalPlant(rc, AMB, AMB)
    if from_steady_state:
        t1, t2, t3, _ = rc.steady_state(np.asarray(q_of_t(0.0)) * np.ones(rc.n), AMB)
        plant.reset(np.column_stack([t1, t2, t3]))
    ls = ThermalLeastSquares(rc.n, **{**LS_ARGS, **kw})
    ls.reset(plant.t1)
    l2 = Layer2LeastSquares(rc.n, **{**LS_ARGS, **kw}, r1=rc.r1)
    l2.reset(plant.t2)
    for k in range(int(round(t_end / dt))):
        q = np.broadcast_to(q_of_t(k * dt), (rc.n,))
        plant.step(dt, q)
        ls.step(plant.t1, plant.t2, q, dt)
        l2.step(plant.t1, plant.t2, plant.t3, dt)
    return ls, l2


def test_converges_with_excited_heat_input():
    rc = SliceRC.from_values([THESIS])
    ls, l2 = _run(rc, _excited, 200.0)
    np.testing.assert_allclose(ls.theta[0], [1 / 0.4, 1 / (4.0 * 0.4)], rtol=0.01)
    assert ls.c1_hat[0] == pytest.approx(0.4, rel=0.01)
    assert ls.r1_hat[0] == pytest.approx(4.0, rel=0.01)
    assert l2.c2_hat[0] == pytest.approx(0.8, rel=0.01)
    assert l2.r2_hat[0] == pytest.approx(1.5, rel=0.01)
    assert ls.identified(1.0).all() and l2.identified(1.0).all()


def test_constant_heat_input_identifies_r1_but_not_c1():
    """Erratum 12: at a steady state W_f has one direction; only theta1/theta2 = R1 is fixed."""
    rc = SliceRC.from_values([THESIS])
    ls, _ = _run(rc, lambda _: 100.0, 100.0, from_steady_state=True)
    assert ls.r1_hat[0] == pytest.approx(4.0, rel=1e-3)
    assert abs(ls.c1_hat[0] - 0.4) > 0.1  # C1 is wherever theta0 put it
    np.testing.assert_array_equal(ls.identified(1.0), [[False, True]])
    info = ls.excitation()[0]
    assert info[1] > 1e6 * info[0]


def test_forgetting_window_forgets_the_heat_up_transient():
    """From ambient the heat-up excites C1 once; a finite window reports it fading afterwards."""
    rc = SliceRC.from_values([THESIS])
    ls_all, _ = _run(rc, lambda _: 100.0, 150.0)
    ls_win, _ = _run(rc, lambda _: 100.0, 150.0, info_window=10.0)
    assert ls_all.identified(1.0)[0, 0]
    assert not ls_win.identified(1.0)[0, 0] and ls_win.identified(1.0)[0, 1]


def test_vectorised_over_slices():
    rows = [THESIS, dict(THESIS, c1=0.8, r1=2.0), dict(THESIS, c1=0.2, r1=6.0, c2=1.2)]
    rc = SliceRC.from_values(rows)
    ls, l2 = _run(rc, _excited, 200.0)
    np.testing.assert_allclose(ls.c1_hat, rc.c1, rtol=0.02)
    np.testing.assert_allclose(ls.r1_hat, rc.r1, rtol=0.02)
    np.testing.assert_allclose(l2.c2_hat, rc.c2, rtol=0.02)
    np.testing.assert_allclose(l2.r2_hat, rc.r2, rtol=0.02)


def test_projection_keeps_parameters_positive():
    """Data that pull theta1 below zero (a sign-flipped heat input) stop at theta_min."""
    rc = SliceRC.from_values([THESIS])
    ls = ThermalLeastSquares(1, **LS_ARGS, theta_min=1e-3)
    plant = ThermalPlant(rc, AMB, AMB)
    ls.reset(plant.t1)
    for k in range(1000):
        q = _excited(k * 0.1)
        plant.step(0.1, q)
        ls.step(plant.t1, plant.t2, np.array([-q]), 0.1)
    assert np.all(ls.theta >= 1e-3)
    assert ls.theta[0, 0] == pytest.approx(1e-3, rel=0.05)  # held at the bound...
    assert np.all(ls.theta < 10.0)  # ...without running away along it
    assert np.isfinite(ls.c1_hat).all() and np.isfinite(ls.r1_hat).all()


def test_covariance_stays_symmetric_positive_definite_at_coarse_steps():
    rng = np.random.default_rng(3)
    est = TwoParameterLeastSquares(4, beta=1.0, gamma=0.0, k_ls=50.0, p0=[1e3, 1e-2], theta0=[1.0, 1.0])
    est.reset_filters(np.zeros(4))
    y = np.zeros(4)
    for _ in range(3000):
        w1, w2 = rng.normal(0, 1e3, 4), rng.normal(0, 1e-2, 4)
        y = y + 5.0 * (2.0 * w1 + 3.0 * w2)
        est.update(y, w1, w2, 5.0)  # k_ls dt = 250: a naive Euler step would blow up
        p = np.stack([np.stack([est.p11, est.p12], 1), np.stack([est.p12, est.p22], 1)], 1)
        assert np.all(np.isfinite(p))
        assert np.all(np.linalg.eigvalsh(p) > 0.0)
    assert np.all(np.isfinite(est.theta))


def test_layer2_needs_r1_for_absolute_values():
    l2 = Layer2LeastSquares(1, **LS_ARGS)
    assert l2.r2_over_r1[0] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        _ = l2.c2_hat


# ---------------------------------------------------------------------------------------------
# lost samples: a masked update, per-channel dt, and the pipeline's gap rule
# ---------------------------------------------------------------------------------------------
def test_a_masked_update_freezes_the_others_and_steps_each_over_its_own_dt():
    """Channel 0 samples every 0.1 s; channel 1 misses every other sample, so each of its steps
    is 0.2 s: it must match an estimator that only ever saw its samples 0.2 s apart."""
    rc = SliceRC.from_values([THESIS] * 2)
    plant = ThermalPlant(rc, AMB, AMB)
    both = ThermalLeastSquares(2, **LS_ARGS)
    both.reset(plant.t1)
    alone = ThermalLeastSquares(1, **LS_ARGS)
    alone.reset(plant.t1[1:])
    for k in range(1000):
        q = np.full(2, _excited(k * 0.1))
        plant.step(0.1, q)
        t1, t2 = plant.t1.copy(), plant.t2.copy()
        if k % 2 == 0:  # channel 1's sample is lost: NaN, never read
            t1[1] = t2[1] = np.nan
            before = both.theta[1].copy(), both.p11[1], both.z[1]
            both.update(t1, q, t2 - t1, np.array([0.1, 0.0]), mask=np.array([True, False]))
            assert (both.theta[1].tolist(), both.p11[1], both.z[1]) == (before[0].tolist(), before[1], before[2])
        else:
            both.update(t1, q, t2 - t1, np.array([0.1, 0.2]))
            alone.step(t1[1:], t2[1:], q[1:], 0.2)
    # (the heat input is held over each 0.2 s step: a sampled square wave both ways)
    np.testing.assert_allclose(both.theta[1], alone.theta[0], rtol=1e-12)
    assert np.all(np.isfinite(both.theta))


def _gap_run(gap: float, compress: bool):
    """Three thesis slices at 10 Hz with 0.05 degC noise; slice 1 loses its inputs for `gap` s
    at t = 100 s. compress: the handling before the pipeline's rule, the step after the gap
    taking one period's dt (no restart). Returns times, the relative errors (steps, 3, 4) of
    [C1, R1, C2, R2] and the estimator."""
    from kilnd.algorithms.slice_estimation import SliceEstimation

    rc = SliceRC.from_values([THESIS] * 3)
    plant = ThermalPlant(rc, AMB, AMB)
    rng = np.random.default_rng(3)
    theta0 = [1 / 0.6, 1 / (6 * 0.6), 1 / (6 * 1.2), 1 / 1.2]  # 50 % off the truth
    est = SliceEstimation(3, 2.0, 1.0, 1.0, 1.0, theta0, max_gap_s=np.inf if compress else None)
    true = np.array([0.4, 4.0, 0.8, 1.5])
    at, dt, clock = 100.0, 0.1, 0.0
    t, err = [], []
    for k in range(2500):
        now = (k + 1) * dt
        q = np.full(3, _excited(now - dt))
        plant.step(dt, q)
        m1, m2, m3 = (x + 0.05 * rng.standard_normal(3) for x in (plant.t1, plant.t2, plant.t3))
        lost = at <= now < at + gap
        ok = np.array([True, not lost, True])
        if compress:
            if lost:
                continue
            clock += dt  # the skipped samples do not advance the estimator's time
            est.step(clock, m1, m2, m3, q, np.ones(3, bool), np.ones(3, bool))
        else:
            est.step(now, m1, m2, m3, q, ok, ok)
        t.append(now)
        err.append(est.parameters() / true - 1.0)
    return np.array(t), np.array(err), est


@pytest.mark.slow
@pytest.mark.parametrize("gap", [3.0, 30.0])
def test_across_a_gap_the_estimates_stay_as_good_as_the_undisturbed_slices(gap):
    t, err, est = _gap_run(gap, compress=False)
    after = t >= 100.0 + gap
    normal = np.sqrt(np.mean(err[after][:, [0, 2]] ** 2, axis=(0, 1)))  # per parameter
    assert np.all(np.max(np.abs(err[after, 1]), axis=0) < 3.0 * normal)
    assert est.restarts[:, 1].tolist() == [1, 1] and est.skipped[:, 1].tolist() == [int(gap * 10)] * 2
    assert est.restarts[:, [0, 2]].sum() == 0
    # The old handling (a gap read as one period): errors a hundred times the normal ones.
    t, err, _ = _gap_run(gap, compress=True)
    assert np.max(np.abs(err[t >= 100.0, 1]) / normal) > 20.0
