"""Per-slice kernels of the thermal step's least-squares estimator: one pass over the slices
where the numpy code makes ~60 whole-array passes (kilnd.algorithms.jit: compiled by numba when
it is installed, else plain Python, which is how the tests run them without numba).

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
- ``estimation_rows`` and ``estimation_outputs_rows``: the same when every slice steps over the
  common dt, on the state's rows (vectorised: row_kernel).

The RISE observers' kernels are in kilnd.algorithms.rise_kernels.

Layout: a least-squares estimator's state is one (11, N) array, rows ``LS_ROWS``. The numpy
step's a_f and residual are not state (no step reads them): the kernels do not compute them.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.algorithms.jit import kernel, row_kernel

LS_ROWS = ("th1", "th2", "p11", "p12", "p22", "f11", "f12", "f22", "z", "wf1", "wf2")
_RIDGE = 1e-12
_TINY = float(np.finfo(float).tiny)
_NAN = math.nan


@kernel
def _nan_min(a, b):  # np.minimum (a NaN wins), one select: no branch for LLVM to thread
    return a if (a < b) | (a != a) else b


@kernel
def _nan_max(a, b):  # np.maximum (a NaN wins)
    return a if (a > b) | (a != a) else b


@kernel
def _foh(beta, dt):
    """(alpha, c1, c0) of least_squares._foh_coefficients for one dt."""
    h = beta * dt
    alpha = math.exp(-h)
    c = -math.expm1(-h) / h if h > 0.0 else 1.0
    return alpha, 1.0 - c, c - alpha


@kernel
def _ls_math(z, f1, f2, th1, th2, p11, p12, p22, f11, f12, f22, py, pw1, pw2, y, w1, w2, dt, c, par, zoh1, zoh2):
    """One channel's step (TwoParameterLeastSquares._step) on its values: the filters z, W_f,
    theta, P, F, the previous sample (py, pw1, pw2) and the new one (y, w1, w2) over dt; c:
    (alpha, c1, c0, grow, decay) of dt. par: beta, gamma, k_ls, theta_min, forgetting, trace
    cap, info window (0: none). Returns the new rows (LS_ROWS, then the sample to keep).

    Arithmetic on values only, and every choice a select, not a branch: over rows of arrays
    (estimation_rows) the compiled loop runs four channels to an AVX2 instruction."""
    beta, gamma, k_ls, lo, forgetting, cap, window = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    alpha, c1, c0, grow, decay = c[0], c[1], c[2], c[3], c[4]
    z = z * alpha + (c1 * y + c0 * py)
    held, linear = (1.0 - alpha) * w1, c1 * w1 + c0 * pw1
    f1 = f1 * alpha + (held if zoh1 else linear)
    held, linear = (1.0 - alpha) * w2, c1 * w2 + c0 * pw2
    f2 = f2 * alpha + (held if zoh2 else linear)
    a_f = (y - z) * beta
    eps = (f1 * th1 + f2 * th2) - a_f
    # _forget (without forgetting P times 1.0: the same bits)
    scale = _nan_max(_nan_min(grow, cap / _nan_max(p11 + p22, 1e-300)), 1.0)
    scale = scale if forgetting > 0.0 else 1.0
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
    # bound by ~4e-12 of it).
    p11 = 1e-300 if p11 < 1e-300 else p11
    p22 = 1e-300 if p22 < 1e-300 else p22
    lim = math.sqrt(p11 * p22) * (1.0 - 1e-12)
    p12 = _nan_min(_nan_max(p12, -lim), lim)
    th1 -= gq1 * eps
    th2 -= gq2 * eps
    # _project: onto theta >= theta_min in the P^-1 metric, then the corner; a coordinate inside
    # its bound moves by 0 (x - r * 0 is x: theta > 0 there). A NaN in either makes both NaN.
    nan = th1 + th2
    bad = (th1 != th1) | (th2 != th2)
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
    th1 = nan if bad else th1
    th2 = nan if bad else th2
    decay = decay if window > 0.0 else 1.0
    f11 *= decay
    f12 *= decay
    f22 *= decay
    t = dt * f1
    f11 += t * f1
    f12 += t * f2
    f22 += (dt * f2) * f2
    return (th1, th2, p11, p12, p22, f11, f12, f22, z, f1, f2, y, w1, w2)


@kernel
def _ls_one(s, prev, i, y, w1, w2, dt, c, par, zoh1, zoh2):
    """One channel's step on (11, N) state and (3, N) previous samples: _ls_math at column i."""
    r = _ls_math(
        s[8, i], s[9, i], s[10, i], s[0, i], s[1, i], s[2, i], s[3, i], s[4, i], s[5, i], s[6, i], s[7, i],
        prev[0, i], prev[1, i], prev[2, i], y, w1, w2, dt, c, par, zoh1, zoh2,
    )  # fmt: skip
    for k in range(11):
        s[k, i] = r[k]
    prev[0, i], prev[1, i], prev[2, i] = y, w1, w2


@kernel
def _ls_channel(s, prev, i, y, w1, w2, dt, dt0, c0s, par, zoh1, zoh2):
    """One channel's step over its dt: the common dt0's coefficients c0s (alpha, c1, c0, grow,
    decay, computed as the numpy step does) where dt is dt0, else its own."""
    if dt == dt0:
        c = (c0s[0], c0s[1], c0s[2], c0s[3], c0s[4])
    else:
        alpha, c1, c0 = _foh(par[0], dt)
        c = (alpha, c1, c0, math.exp(par[4] * dt), math.exp(-dt / par[6]) if par[6] > 0.0 else 1.0)
    _ls_one(s, prev, i, y, w1, w2, dt, c, par, zoh1, zoh2)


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
    s[9, i] = s[10, i] = 0.0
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
def _common_dt(dt0, max_gap):  # both estimators' common dt the common case may step over
    return 0.0 < dt0[0] <= max_gap and 0.0 < dt0[1] <= max_gap


@kernel
def _in_step_at(ok3, ok4, last, t, dt0, i):  # slice i: both estimators' inputs usable, last at t - dt0
    return ok3[i] and ok4[i] and t - last[0, i] == dt0[0] and t - last[1, i] == dt0[1]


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
    common = _common_dt(dt0, max_gap)
    for i in range(s1.shape[1]):
        a1, b1 = q_w[i], t2[i] - t1[i]
        a2, b2 = t1[i] - t2[i], t3[i] - t2[i]
        if scaled:
            a1 *= scale[i, 0]
            b1 *= scale[i, 1]
            a2 *= scale[i, 2]
            b2 *= scale[i, 3]
        if common and _in_step_at(ok3, ok4, last, t, dt0, i):
            # the common case: both estimators step over the common dt, one after the other with
            # no branch between (the processor overlaps their chains of dependent operations)
            _ls_one(s1, prev1, i, t1[i], a1, b1, dt0[0], c01, par1, zoh1, False)
            _ls_one(s2, prev2, i, t2[i], a2, b2, dt0[1], c02, par2, False, False)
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
def _excitation_of(th1, th2, f11, f12, f22):
    a = (f11 * th1) * th1
    b = (f12 * th1) * th2
    c = (f22 * th2) * th2
    rho = (a + c) * _RIDGE + _TINY
    a += rho
    c += rho
    det = a * c - b * b
    return det / c, det / ((a + c) + 2.0 * b)


@kernel
def _outputs_of(x0, x1, x2, x3, a1, a2, b1, b2, threshold):
    """(identified, values) of the four parameters from both estimators' information and theta
    (in physical units): C1, R1 of eq 3, C2, R2 of eq 4 with its R1, NaN where not identified."""
    ok1 = x1 > threshold
    ok = (x0 > threshold, ok1, (x2 > threshold) & ok1, (x3 > threshold) & ok1)
    r1 = a1 / a2
    r1b1 = r1 * b1
    v = (1.0 / a1, r1, 1.0 / r1b1, r1b1 / b2)
    return ok, (v[0] if ok[0] else _NAN, v[1] if ok[1] else _NAN, v[2] if ok[2] else _NAN, v[3] if ok[3] else _NAN)


@kernel
def _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values):
    x0, x1 = _excitation_of(s1[0, i], s1[1, i], s1[5, i], s1[6, i], s1[7, i])
    x2, x3 = _excitation_of(s2[0, i], s2[1, i], s2[5, i], s2[6, i], s2[7, i])
    info[i, 0], info[i, 1], info[i, 2], info[i, 3] = x0, x1, x2, x3
    a1, a2, b1, b2 = s1[0, i], s1[1, i], s2[0, i], s2[1, i]
    if scaled:
        a1 *= scale[i, 0]
        a2 *= scale[i, 1]
        b1 *= scale[i, 2]
        b2 *= scale[i, 3]
    ok, v = _outputs_of(x0, x1, x2, x3, a1, a2, b1, b2, threshold)
    for j in range(4):
        identified[i, j] = ok[j]
        values[i, j] = v[j]


@kernel
def estimation_outputs(s1, s2, scale, scaled, threshold, info, identified, values):
    """OnlineEstimation.step's outputs: info (N, 4) (excitation), identified (N, 4) (above the
    threshold, C2 and R2 only with R1) and values (N, 4) [C1, R1, C2, R2], NaN where not
    identified."""
    for i in range(s1.shape[1]):
        _outputs_at(s1, s2, i, scale, scaled, threshold, info, identified, values)


# -- the estimator's common case on rows ---------------------------------------------------------
# The same steps as estimation_step and estimation_outputs when every slice steps over the
# common dt (and theta is unscaled), on the state handed over row by row: each row a 1-D array
# of its own (a tuple of an estimator's 11 LS_ROWS then its 3 previous-sample rows), none
# overlapping another (row_kernel: compiled with numba's noalias, which lets LLVM vectorise the
# loop over the slices with no run-time overlap checks). The same bits: a vector lane does the
# IEEE arithmetic of the scalar code.


@kernel
def in_step(ok3, ok4, last, t, dt0, max_gap):
    """Whether every slice takes estimation_step's common case."""
    if not _common_dt(dt0, max_gap):
        return False
    for i in range(ok3.shape[0]):
        if not _in_step_at(ok3, ok4, last, t, dt0, i):
            return False
    return True


@kernel
def _put(r, i, v):  # rows r at column i := v (written out: a loop over a tuple keeps LLVM from vectorising)
    r[0][i], r[1][i], r[2][i], r[3][i], r[4][i], r[5][i], r[6][i] = v[0], v[1], v[2], v[3], v[4], v[5], v[6]
    r[7][i], r[8][i], r[9][i], r[10][i], r[11][i], r[12][i], r[13][i] = v[7], v[8], v[9], v[10], v[11], v[12], v[13]


@row_kernel
def estimation_rows(r1, r2, t1, t2, t3, q_w, dt0, c0s, par1, par2, zoh1):
    """estimation_step's common case on every slice: r1, r2 each estimator's rows. The slices'
    counts and times of their last step are the caller's (every slice steps now)."""
    d1, d2 = dt0[0], dt0[1]
    c01, c02 = (
        (c0s[0, 0], c0s[0, 1], c0s[0, 2], c0s[0, 3], c0s[0, 4]),
        (c0s[1, 0], c0s[1, 1], c0s[1, 2], c0s[1, 3], c0s[1, 4]),
    )
    for i in range(t1.shape[0]):
        a = _ls_math(
            r1[8][i], r1[9][i], r1[10][i], r1[0][i], r1[1][i], r1[2][i], r1[3][i], r1[4][i], r1[5][i], r1[6][i],
            r1[7][i], r1[11][i], r1[12][i], r1[13][i], t1[i], q_w[i], t2[i] - t1[i], d1, c01, par1, zoh1, False,
        )  # fmt: skip
        b = _ls_math(
            r2[8][i], r2[9][i], r2[10][i], r2[0][i], r2[1][i], r2[2][i], r2[3][i], r2[4][i], r2[5][i], r2[6][i],
            r2[7][i], r2[11][i], r2[12][i], r2[13][i], t2[i], t1[i] - t2[i], t3[i] - t2[i], d2, c02, par2, False, False,
        )  # fmt: skip
        _put(r1, i, a)
        _put(r2, i, b)


@row_kernel
def estimation_outputs_rows(r1, r2, threshold, info, identified, values):
    """estimation_outputs (unscaled) on rows: info, identified, values each a tuple of the four
    parameters' rows."""
    for i in range(r1[0].shape[0]):
        x0, x1 = _excitation_of(r1[0][i], r1[1][i], r1[5][i], r1[6][i], r1[7][i])
        x2, x3 = _excitation_of(r2[0][i], r2[1][i], r2[5][i], r2[6][i], r2[7][i])
        ok, v = _outputs_of(x0, x1, x2, x3, r1[0][i], r1[1][i], r2[0][i], r2[1][i], threshold)
        info[0][i], info[1][i], info[2][i], info[3][i] = x0, x1, x2, x3
        for j in range(4):
            identified[j][i] = ok[j]
            values[j][i] = v[j]
