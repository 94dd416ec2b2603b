"""The least-squares pipeline (kilnd.algorithms.slice_estimation over least_squares) against a
plain reference written here: one slice and one estimator at a time in Python floats, straight
from the equations and the pipeline's rule for bad samples and gaps. The vectorised pipeline
(fast paths, buffers, masked steps) must give the same numbers on a run with dropouts, whole
missed cycles, short gaps it bridges and long ones after which it restarts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_estimation import SliceEstimation
from sim_hardware.plant.thermal import ThermalPlant

RIDGE = 1e-12


class RefEstimator:
    """One two-parameter estimator of one slice (least_squares.py's equations, scalar)."""

    def __init__(self, beta, gamma, k_ls, p0, theta0, theta_min, zoh1):
        self.beta, self.gamma, self.k, self.lo, self.zoh1 = beta, gamma, k_ls, theta_min, zoh1
        self.th = list(theta0)
        self.p = [p0, 0.0, p0]  # p11, p12, p22
        self.f = [0.0, 0.0, 0.0]
        self.last = math.nan
        self.steps = self.skipped = self.restarts = self.projected = 0

    def restart(self, y, w1, w2):
        self.z, self.wf1, self.wf2 = y, 0.0, 0.0
        self.prev = (y, w1, w2)

    def update(self, y, w1, w2, dt):
        h = self.beta * dt
        alpha = math.exp(-h)
        c = -math.expm1(-h) / h
        c1, c0 = 1.0 - c, c - alpha
        py, p1, p2 = self.prev
        self.z = self.z * alpha + (c1 * y + c0 * py)
        self.wf1 = self.wf1 * alpha + ((1.0 - alpha) * w1 if self.zoh1 else c1 * w1 + c0 * p1)
        self.wf2 = self.wf2 * alpha + (c1 * w2 + c0 * p2)
        self.prev = (y, w1, w2)
        a_f = (y - self.z) * self.beta
        f1, f2 = self.wf1, self.wf2
        th1, th2 = self.th
        eps = f1 * th1 + f2 * th2 - a_f
        p11, p12, p22 = self.p
        q1 = p11 * f1 + p12 * f2
        q2 = p12 * f1 + p22 * f2
        s = f1 * q1 + f2 * q2
        w = (self.k * dt) / (1.0 + self.gamma * s)
        g = w / (1.0 + w * s)
        p11 = max(p11 - g * q1 * q1, 1e-300)
        p22 = max(p22 - g * q2 * q2, 1e-300)
        lim = math.sqrt(p11 * p22) * (1.0 - 1e-12)
        p12 = min(max(p12 - g * q1 * q2, -lim), lim)
        th1 -= g * q1 * eps
        th2 -= g * q2 * eps
        self.projected += th1 < self.lo or th2 < self.lo
        v = min(th1 - self.lo, 0.0)  # projection in the P^-1 metric, then the corner
        th1 -= v
        th2 -= (p12 / p11) * v
        v = min(th2 - self.lo, 0.0)
        th2 -= v
        th1 -= (p12 / p22) * v
        self.th = [max(th1, self.lo), max(th2, self.lo)]
        self.p = [p11, p12, p22]
        self.f = [self.f[0] + dt * f1 * f1, self.f[1] + dt * f1 * f2, self.f[2] + dt * f2 * f2]

    def sample(self, t, ok, y, w1, w2, max_gap):
        """The pipeline's rule: step over the true time since the last step, restart after a
        gap longer than max_gap, start at the first usable sample."""
        started = not math.isnan(self.last)
        if not ok:
            self.skipped += started
            return
        if not started or t - self.last > max_gap:
            self.restarts += started
            self.restart(y, w1, w2)
        elif t - self.last > 0.0:
            self.update(y, w1, w2, t - self.last)
            self.steps += 1
        self.last = t

    def excitation(self):
        th1, th2 = self.th
        a, b, c = self.f[0] * th1 * th1, self.f[1] * th1 * th2, self.f[2] * th2 * th2
        rho = RIDGE * (a + c) + np.finfo(float).tiny
        a, c = a + rho, c + rho
        det = a * c - b * b
        return [det / c, det / (a + c + 2.0 * b)]


def reference_run(samples, n, beta, gamma, k_ls, p0, theta0, scale, q_w_held, threshold, theta_min):
    max_gap = 0.5 / beta
    est = [
        (
            RefEstimator(beta, gamma, k_ls[0], p0, theta0[i, :2], theta_min, q_w_held),
            RefEstimator(beta, gamma, k_ls[1], p0, theta0[i, 2:], theta_min, False),
        )
        for i in range(n)
    ]
    out = []
    for t, t1, t2, t3, q, ok3, ok4 in samples:
        rows = []
        for i, (e3, e4) in enumerate(est):
            s = scale[i]
            e3.sample(t, ok3[i], t1[i], q[i] * s[0], (t2[i] - t1[i]) * s[1], max_gap)
            e4.sample(t, ok4[i], t2[i], (t1[i] - t2[i]) * s[2], (t3[i] - t2[i]) * s[3], max_gap)
            a1, a2 = e3.th[0] * s[0], e3.th[1] * s[1]
            b1, b2 = e4.th[0] * s[2], e4.th[1] * s[3]
            r1 = a1 / a2
            params = [1.0 / a1, r1, 1.0 / (r1 * b1), r1 * b1 / b2]
            info = e3.excitation() + e4.excitation()
            ok = [x > threshold for x in info]
            ok[2] &= ok[1]
            ok[3] &= ok[1]
            rows.append((params, info, ok))
        out.append(rows)
    counts = [[[getattr(e, k) for e in pair] for pair in est] for k in ("steps", "skipped", "restarts", "projected")]
    return out, counts


def samples_with_dropouts(n, seconds, dt, seed):
    """A plant of n slices heated by a varying heat rate, sampled every dt with jitter; samples
    are lost per input (NaN, flagged), whole cycles are missed in short and long runs."""
    rng = np.random.default_rng(seed)
    thesis = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
    rc = SliceRC.from_values([{k: v * rng.uniform(0.7, 1.3) for k, v in thesis.items()} for _ in range(n)])
    plant = ThermalPlant(rc, 25.0, 25.0)
    t = 0.0
    out = []
    gap_left = 0
    while t < seconds:
        h = dt * rng.uniform(0.9, 1.1)
        q = 100.0 + 50.0 * np.sin(2 * np.pi * t / 10 + np.arange(n)) + 30.0 * np.sign(np.sin(2 * np.pi * t / 37))
        plant.step(h, q)
        t += h
        if gap_left:
            gap_left -= 1
            continue
        if rng.random() < 0.02:  # a missed run of cycles: 1-2 bridged, 3-8 a restart
            gap_left = int(rng.integers(1, 9))
        vals = [plant.t1 + rng.normal(0, 0.01, n), plant.t2 + rng.normal(0, 0.01, n), plant.t3.copy()]
        good = [rng.random(n) > 0.05 for _ in range(3)]
        if rng.random() < 0.3:  # most cycles have every input good (the pipeline's fast path)
            good = [np.ones(n, dtype=bool)] * 3
        for v, g in zip(vals, good):
            v[~g] = np.nan
        ok1, ok2, ok3 = good
        out.append((t, *vals, q.copy(), ok1 & ok2, ok1 & ok2 & ok3))
    return out, rc


@pytest.mark.parametrize(
    ("scaled", "q_w_held", "seed", "theta_min"),
    # (theta_min above some of the parameters: estimates held on the bound by the projection)
    [(False, True, 1, 1e-9), (True, False, 2, 0.9), (False, True, 3, 0.4)],
)
def test_pipeline_matches_the_plain_reference(scaled, q_w_held, seed, theta_min):
    n = 6
    samples, rc = samples_with_dropouts(n, 60.0, 0.1, seed)
    beta, gamma, k_ls, p0, threshold = 2.0, 1.0, (1.0, 3.0), 1.0, 1e-3
    truth = np.stack([1.0 / rc.c1, 1.0 / (rc.r1 * rc.c1), 1.0 / (rc.r1 * rc.c2), 1.0 / (rc.r2 * rc.c2)], axis=1)
    scale = truth * 1.3 if scaled else np.ones((n, 4))
    theta0 = truth / scale * 2.0
    ref, counts = reference_run(samples, n, beta, gamma, k_ls, p0, theta0, scale, q_w_held, threshold, theta_min)
    kw = dict(q_w_held=q_w_held, theta_min=theta_min)
    ls = SliceEstimation(n, beta, gamma, k_ls, p0, theta0, scale if scaled else None, **kw)
    restarted = 0
    for (t, t1, t2, t3, q, ok3, ok4), rows in zip(samples, ref):
        ls.step(t, t1, t2, t3, q, ok3, ok4)
        params, info, ok = (np.array([r[j] for r in rows]) for j in range(3))
        np.testing.assert_allclose(ls.parameters(), params, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(ls.excitation(), info, rtol=1e-12, atol=0.0)
        np.testing.assert_array_equal(ls.identified(threshold), ok)
        restarted = ls.restarts.sum()
    assert restarted > 0  # the run had long gaps: restarts, and short ones bridged
    np.testing.assert_array_equal(ls.steps.T, counts[0])
    np.testing.assert_array_equal(ls.skipped.T, counts[1])
    np.testing.assert_array_equal(ls.restarts.T, counts[2])
    assert np.all(ls.skipped > 0)
    assert (np.sum(counts[3]) > 0) == (theta_min > 1e-9)
