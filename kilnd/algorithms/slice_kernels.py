"""Per-slice kernels of the thermal step: one pass over the slices where the numpy code makes
~60 whole-array passes (kilnd.algorithms.jit: compiled by numba when it is installed, else
plain Python, which is how the tests run them without numba).

Each kernel does the arithmetic of its numpy counterpart in the same order, so compiled (no
fastmath: no reassociation, no FMA contraction) it gives the same bits; the one exception is a
step over a time of its own (a masked or gap step), whose filter coefficients come from libm's
exp/expm1 per slice rather than numpy's array functions (within an ulp, where numpy does not
use libm itself).

- ``ls_update``: TwoParameterLeastSquares.update (least_squares.py) on every channel or on a
  mask of them, each with its own dt.
- ``estimation_step``: SliceEstimation.step (slice_estimation.py), both estimators and the
  rule for bad samples and gaps, and ``estimation_outputs``: its information, which parameters
  are identified and their values (OnlineEstimation.step).
- ``rise_step``: RiseSliceObservers.step without a bridge (rise_slices.py): the T1 observer,
  its output filter and the heat-rate observer, frozen where a slice is not moving.

Layout: a least-squares estimator's state is one (13, N) array, rows ``LS_ROWS``.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.jit import kernel

LS_ROWS = ("th1", "th2", "p11", "p12", "p22", "f11", "f12", "f22", "z", "wf1", "wf2", "a_f", "eps")
_RIDGE = 1e-12
_TINY = float(np.finfo(float).tiny)
_NAN = math.nan


@kernel
def _nan_min(a, b):  # np.minimum: a NaN wins
    if a != a or b != b:
        return _NAN
    return a if a < b else b


@kernel
def _nan_max(a, b):  # np.maximum: a NaN wins
    if a != a or b != b:
        return _NAN
    return a if a > b else b


@kernel
def _foh(beta, dt):
    """(alpha, c1, c0) of least_squares._foh_coefficients for one dt."""
    h = beta * dt
    alpha = math.exp(-h)
    c = -math.expm1(-h) / h if h > 0.0 else 1.0
    return alpha, 1.0 - c, c - alpha


@kernel
def _ls_one(s, prev, i, y, w1, w2, dt, alpha, c1, c0, grow, decay, par, zoh1, zoh2):
    """One channel's step (TwoParameterLeastSquares._step). par: beta, gamma, k_ls, theta_min,
    forgetting, trace cap, info window (0: none)."""
    beta, gamma, k_ls, lo, forgetting, cap, window = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    z = s[8, i] * alpha + (c1 * y + c0 * prev[0, i])
    if zoh1:
        f1 = s[9, i] * alpha + (1.0 - alpha) * w1
    else:
        f1 = s[9, i] * alpha + (c1 * w1 + c0 * prev[1, i])
    if zoh2:
        f2 = s[10, i] * alpha + (1.0 - alpha) * w2
    else:
        f2 = s[10, i] * alpha + (c1 * w2 + c0 * prev[2, i])
    prev[0, i], prev[1, i], prev[2, i] = y, w1, w2
    a_f = (y - z) * beta
    th1, th2 = s[0, i], s[1, i]
    eps = (f1 * th1 + f2 * th2) - a_f
    p11, p12, p22 = s[2, i], s[3, i], s[4, i]
    if forgetting > 0.0:  # _forget
        scale = _nan_max(_nan_min(grow, cap / _nan_max(p11 + p22, 1e-300)), 1.0)
        p11 *= scale
        p12 *= scale
        p22 *= scale
    q1 = p11 * f1 + p12 * f2
    q2 = p12 * f1 + p22 * f2
    sv = f1 * q1 + f2 * q2
    w = (k_ls * dt) / (gamma * sv + 1.0)
    g = w / (w * sv + 1.0)
    gq1 = g * q1
    gq2 = g * q2
    p11 -= gq1 * q1
    p12 -= gq1 * q2
    p22 -= gq2 * q2
    # _keep_positive (np.maximum keeps a NaN). The clip on every channel: numpy's applies it only
    # where some p12 is near its bound, but it leaves every other one as it is (|p12| below the
    # bound by ~4e-12 of it), and branch-free it costs less than a mispredicted branch.
    if p11 < 1e-300:
        p11 = 1e-300
    if p22 < 1e-300:
        p22 = 1e-300
    lim = math.sqrt(p11 * p22) * (1.0 - 1e-12)
    p12 = _nan_min(_nan_max(p12, -lim), lim)
    th1 -= gq1 * eps
    th2 -= gq2 * eps
    # _project: onto theta >= theta_min in the P^-1 metric, then the corner; branch-free, a
    # coordinate inside its bound moves by 0 (x - r * 0 is x: theta > 0 there)
    if th1 != th1 or th2 != th2:
        th1 = th2 = _NAN
    else:
        v = th1 - lo
        v = v if v < 0.0 else 0.0
        th1 -= v
        th2 -= (p12 / p11) * v
        v = th2 - lo
        v = v if v < 0.0 else 0.0
        th2 -= v
        th1 -= (p12 / p22) * v
        th1 = th1 if th1 > lo else lo
        th2 = th2 if th2 > lo else lo
    f11, f12, f22 = s[5, i], s[6, i], s[7, i]
    if window > 0.0:
        f11 *= decay
        f12 *= decay
        f22 *= decay
    t = dt * f1
    f11 += t * f1
    f12 += t * f2
    f22 += (dt * f2) * f2
    s[0, i], s[1, i], s[2, i], s[3, i], s[4, i] = th1, th2, p11, p12, p22
    s[5, i], s[6, i], s[7, i], s[8, i], s[9, i], s[10, i] = f11, f12, f22, z, f1, f2
    s[11, i], s[12, i] = a_f, eps


@kernel
def _ls_channel(s, prev, i, y, w1, w2, dt, dt0, c0s, par, zoh1, zoh2):
    """One channel's step over its dt: the common dt0's coefficients c0s (alpha, c1, c0, grow,
    decay, computed as the numpy step does) where dt is dt0, else its own."""
    if dt == dt0:
        alpha, c1, c0, grow, decay = c0s[0], c0s[1], c0s[2], c0s[3], c0s[4]
    else:
        alpha, c1, c0 = _foh(par[0], dt)
        grow = math.exp(par[4] * dt)
        decay = math.exp(-dt / par[6]) if par[6] > 0.0 else 1.0
    _ls_one(s, prev, i, y, w1, w2, dt, alpha, c1, c0, grow, decay, par, zoh1, zoh2)


@kernel
def ls_update(s, prev, fresh, y, w1, w2, dts, move, masked, dt0, c0s, par, zoh1, zoh2):
    """TwoParameterLeastSquares.update: every channel over dt0 (masked False), or the channels
    in `move` over their dts (a channel not moving keeps its state and its samples are not
    read). A fresh channel (filters restarted without a sample) first takes its sample as the
    previous one."""
    for i in range(s.shape[1]):
        if masked:
            if not move[i]:
                continue
            dt = dts[i]
        else:
            dt = dt0
        if fresh[i]:
            prev[0, i], prev[1, i], prev[2, i] = y[i], w1[i], w2[i]
            fresh[i] = False
        _ls_channel(s, prev, i, y[i], w1[i], w2[i], dt, dt0, c0s, par, zoh1, zoh2)


@kernel
def _restart(s, prev, fresh, i, y, w1, w2):  # reset_filters of one channel, with its regressors
    fresh[i] = False
    s[8, i] = y
    s[9, i] = s[10, i] = s[11, i] = s[12, i] = 0.0
    prev[0, i], prev[1, i], prev[2, i] = y, w1, w2


@kernel
def _estimator(s, prev, fresh, last, counts, k, i, ok, y, w1, w2, t, max_gap, dt0, c0s, par, zoh1):
    """The rule for bad samples and gaps of estimator k at slice i (slice_estimation.py)."""
    lt = last[k, i]
    started = lt == lt
    if not ok:
        if started:
            counts[1, k, i] += 1
        return
    elapsed = t - lt
    if not started or elapsed > max_gap:
        if started:
            counts[2, k, i] += 1
        _restart(s, prev, fresh, i, y, w1, w2)
    else:
        if elapsed > 0.0:
            _ls_channel(s, prev, i, y, w1, w2, elapsed, dt0, c0s, par, zoh1, False)
        counts[0, k, i] += 1
    last[k, i] = t


@kernel
def estimation_step(
    s1,
    prev1,
    fresh1,
    s2,
    prev2,
    fresh2,
    last,
    counts,
    t,
    t1,
    t2,
    t3,
    q_w,
    ok3,
    ok4,
    scale,
    scaled,
    max_gap,
    dt0,
    c0s,
    par1,
    par2,
    zoh1,
    outputs,
    threshold,
    info,
    identified,
    values,
):
    """SliceEstimation.step: per slice and estimator (eq 3 on s1, eq 4 on s2) the rule for bad
    samples and gaps. counts (3, 2, N): steps, skipped, restarts of each estimator. dt0 (2,)
    and c0s (2, 5): each estimator's common dt and its coefficients. With outputs, then
    estimation_outputs' into info, identified, values, in the same pass."""
    c01, c02 = c0s[0], c0s[1]
    for i in range(s1.shape[1]):
        a1, b1 = q_w[i], t2[i] - t1[i]
        a2, b2 = t1[i] - t2[i], t3[i] - t2[i]
        if scaled:
            a1 *= scale[i, 0]
            b1 *= scale[i, 1]
            a2 *= scale[i, 2]
            b2 *= scale[i, 3]
        if (
            ok3[i]
            and ok4[i]
            and t - last[0, i] == dt0[0]
            and t - last[1, i] == dt0[1]
            and dt0[0] > 0.0
            and dt0[1] > 0.0
        ):
            if dt0[0] <= max_gap and dt0[1] <= max_gap:
                # the common case: both estimators step over the common dt, one after the other
                # with no branch between (the processor overlaps their chains of dependent
                # operations)
                d1, d2 = dt0[0], dt0[1]
                _ls_one(s1, prev1, i, t1[i], a1, b1, d1, c01[0], c01[1], c01[2], c01[3], c01[4], par1, zoh1, False)
                _ls_one(s2, prev2, i, t2[i], a2, b2, d2, c02[0], c02[1], c02[2], c02[3], c02[4], par2, False, False)
                counts[0, 0, i] += 1
                counts[0, 1, i] += 1
                last[0, i] = t
                last[1, i] = t
                if outputs:
                    _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values)
                continue
        _estimator(s1, prev1, fresh1, last, counts, 0, i, ok3[i], t1[i], a1, b1, t, max_gap, dt0[0], c01, par1, zoh1)
        _estimator(s2, prev2, fresh2, last, counts, 1, i, ok4[i], t2[i], a2, b2, t, max_gap, dt0[1], c02, par2, False)
        if outputs:
            _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values)


@kernel
def _excitation(s, i):
    th1, th2 = s[0, i], s[1, i]
    a = (s[5, i] * th1) * th1
    b = (s[6, i] * th1) * th2
    c = (s[7, i] * th2) * th2
    rho = (a + c) * _RIDGE + _TINY
    a += rho
    c += rho
    det = a * c - b * b
    return det / c, det / ((a + c) + 2.0 * b)


@kernel
def _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values):
    x0, x1 = _excitation(s1, i)
    x2, x3 = _excitation(s2, i)
    info[i, 0], info[i, 1], info[i, 2], info[i, 3] = x0, x1, x2, x3
    ok1 = x1 > threshold
    ok = (x0 > threshold, ok1, x2 > threshold and ok1, x3 > threshold and ok1)
    a1, a2, b1, b2 = s1[0, i], s1[1, i], s2[0, i], s2[1, i]
    if scaled:
        a1 *= scale[i, 0]
        a2 *= scale[i, 1]
        b1 *= scale[i, 2]
        b2 *= scale[i, 3]
    r1 = a1 / a2
    r1b1 = r1 * b1
    v = (1.0 / a1, r1, 1.0 / r1b1, r1b1 / b2)
    for j in range(4):
        identified[i, j] = ok[j]
        values[i, j] = v[j] if ok[j] else _NAN


@kernel
def estimation_outputs(s1, s2, scale, scaled, threshold, info, identified, values):
    """OnlineEstimation.step's outputs: info (N, 4) (excitation), identified (N, 4) (above the
    threshold, C2 and R2 only with R1) and values (N, 4) [C1, R1, C2, R2], NaN where not
    identified."""
    for i in range(s1.shape[1]):
        _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values)


@kernel
def rise_prepare(pending, gap, restarted, moving, mv, dt, restart_after, substep):
    """The start of RiseSliceObservers.step: dt added to each slice's pending time (its gap);
    which moving slices restart (blind for longer than restart_after) and which move (mv).
    Returns (restarts, whether a slice needs substeps (a bridge), whether every slice moves
    over dt (the unmasked step))."""
    restarts = 0
    bridge = False
    uniform = True
    for i in range(pending.shape[0]):
        pending[i] += dt
        e = pending[i]
        gap[i] = e
        r = moving[i] and e > restart_after[i]
        restarted[i] = r
        m = moving[i] and not r
        mv[i] = m
        if r:
            restarts += 1
        if m and math.ceil(e / substep[i] - 1e-9) > 1.0:
            bridge = True
        if not m or e != dt:
            uniform = False
    return restarts, bridge, uniform


# -- RISE ---------------------------------------------------------------------------------------
# Observer state: (15, N) rows. T1 observer: t2_hat, then its core's e, u, e0, u0, int_e, int_sgn;
# heat-rate observer: t1_model, core e, u, e0, u0, int_e, int_sgn; the filter's y.
# Held inputs (4, N): prev T2, T3 (T1 observer), prev T1 hat, T2 (q observer), primed (4, N) bool.
# Constants (12, N): T1 observer inv_r1c2, inv_r2c2, scale, a, k2, inv_tau; q observer inv_c1,
# inv_r1c1, scale, a, k2, inv_tau.


@kernel
def _sign(x):  # np.sign (NaN stays NaN), without a branch on the sign of noise
    s = (1.0 if x > 0.0 else 0.0) - (1.0 if x < 0.0 else 0.0)  # (selects, not branches)
    return s if x == x else x


@kernel
def rise_step(st, prev, primed, c, t2, t3, dt0, elapsed, moving, masked, f_alpha, f_active, pending):
    """RiseSliceObservers.step of every slice in one step (no bridge): over dt0 (masked False),
    or each moving slice over its elapsed time and the others frozen (numpy's masked step: its
    last inputs again over a step of zero length, its model errors kept). f_alpha (N,): the
    output filter's gain over the step. A slice that moved has nothing pending.

    Written as loads, arithmetic on locals, stores (no helper taking arrays): the compiled loop
    keeps a slice's state in registers."""
    for i in range(st.shape[1]):
        go = moving[i] or not masked
        p2, p3, q1, q2 = prev[0, i], prev[1, i], prev[2, i], prev[3, i]
        if go:
            x2, x3 = t2[i], t3[i]
            dt = elapsed[i] if masked else dt0
            if not primed[0, i]:  # no earlier sample: the first one held over the step
                p2 = x2
                primed[0, i] = True
            if not primed[1, i]:
                p3 = x3
                primed[1, i] = True
        else:
            x2, x3, dt = p2, p3, 0.0
        # T1 observer: the model over the step, its error, the RISE estimate (rise.RiseCore)
        m2 = (p2 + x2) * 0.5
        m3 = (p3 + x3) * 0.5
        u1 = st[2, i]
        t2h = st[0, i] + dt * ((u1 - m2) * c[0, i] - (m2 - m3) * c[1, i])
        e1 = x2 - t2h if go else st[1, i]
        ie1 = st[5, i] + dt * e1
        is1 = st[6, i] + dt * _sign(e1)
        u1 = c[2, i] * ((((ie1 * c[5, i]) + e1) - st[3, i]) * c[3, i] + c[4, i] * is1) + st[4, i]
        # output filter (a slice without one has f_alpha 1: y + (x - y), as numpy has it)
        y = st[14, i]
        if not f_active:
            if go:
                y = u1
        else:
            d = (u1 - y) * f_alpha[i]
            if not go:
                d *= 0.0
            y += d
        # heat-rate observer, fed by the filtered T1 hat
        if go:
            x1, xq = y, x2
            if not primed[2, i]:
                q1 = x1
                primed[2, i] = True
            if not primed[3, i]:
                q2 = xq
                primed[3, i] = True
        else:
            x1, xq = q1, q2
        m1 = (q1 + x1) * 0.5
        mq = (q2 + xq) * 0.5
        uq = st[9, i]
        t1m = st[7, i] + dt * (uq * c[6, i] - (m1 - mq) * c[7, i])
        eq = x1 - t1m if go else st[8, i]
        ieq = st[12, i] + dt * eq
        isq = st[13, i] + dt * _sign(eq)
        uq = c[8, i] * ((((ieq * c[11, i]) + eq) - st[10, i]) * c[9, i] + c[10, i] * isq) + st[11, i]
        st[0, i], st[1, i], st[2, i], st[5, i], st[6, i] = t2h, e1, u1, ie1, is1
        st[7, i], st[8, i], st[9, i], st[12, i], st[13, i], st[14, i] = t1m, eq, uq, ieq, isq, y
        if go:
            prev[0, i], prev[1, i], prev[2, i], prev[3, i] = x2, x3, x1, xq
            pending[i] = 0.0
