"""Per-slice kernels of the RISE observers (kilnd.algorithms.jit: compiled by numba when it is
installed, else plain Python), the same arithmetic as the numpy path in the same order (no
fastmath), so the same bits:

- ``rise_prepare``: the start of RiseSliceObservers.step (rise_slices.py): pending time, restarts,
  which slices move;
- ``rise_step``: RiseSliceObservers.step without a bridge: the T1 observer, its output filter and
  the heat-rate observer, frozen where a slice is not moving;
- ``rise_rows``: the same when every slice moves over dt, on the state's rows (vectorised:
  jit.row_kernel), and ``rise_rows_shared`` where every slice has the same gains.
"""

from __future__ import annotations

import math

from kilnd.algorithms.jit import kernel, row_kernel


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
# inv_r1c1, scale, a, k2, inv_tau. The gains' rows (a, k2, inv_tau of each):
SHARED_GAINS = (3, 4, 5, 9, 10, 11)


@kernel
def _sign(x):  # np.sign (NaN stays NaN), without a branch on the sign of noise
    s = (1.0 if x > 0.0 else 0.0) - (1.0 if x < 0.0 else 0.0)  # (selects, not branches)
    return s if x == x else x


@kernel
def _rise_math(s, p, pr, c, x2, x3, dt, go, f_alpha, f_active):
    """One slice's step (RiseSliceObservers.step without a bridge) on its values: s its 15
    state rows, p its 4 held inputs, pr whether each is primed, c its 12 constants; the new
    samples T2, T3 over dt, or frozen (go False: its last inputs again over a step of zero
    length, its model errors kept, numpy's masked step). f_alpha: the output filter's gain
    over the step. Returns the new (state rows 0, 1, 2, 5, 6, 7, 8, 9, 12, 13, 14, held inputs,
    primed). Every choice a select, as _ls_math's."""
    p2, p3, q1, q2 = p[0], p[1], p[2], p[3]
    x2 = x2 if go else p2
    x3 = x3 if go else p3
    dt = dt if go else 0.0
    p2 = x2 if go and not pr[0] else p2  # no earlier sample: the first one held over the step
    p3 = x3 if go and not pr[1] else p3
    # T1 observer: the model over the step, its error, the RISE estimate (rise.RiseCore)
    m2 = (p2 + x2) * 0.5
    m3 = (p3 + x3) * 0.5
    u1 = s[2]
    t2h = s[0] + dt * ((u1 - m2) * c[0] - (m2 - m3) * c[1])
    e1 = x2 - t2h
    e1 = e1 if go else s[1]
    ie1 = s[5] + dt * e1
    is1 = s[6] + dt * _sign(e1)
    u1 = c[2] * ((((ie1 * c[5]) + e1) - s[3]) * c[3] + c[4] * is1) + s[4]
    # output filter (a slice without one has f_alpha 1: y + (x - y), as numpy has it)
    y = s[14]
    d = (u1 - y) * f_alpha
    d = d if go else d * 0.0
    y = (y + d) if f_active else (u1 if go else y)
    # heat-rate observer, fed by the filtered T1 hat
    x1 = y if go else q1
    xq = x2 if go else q2
    q1 = x1 if go and not pr[2] else q1
    q2 = xq if go and not pr[3] else q2
    m1 = (q1 + x1) * 0.5
    mq = (q2 + xq) * 0.5
    uq = s[9]
    t1m = s[7] + dt * (uq * c[6] - (m1 - mq) * c[7])
    eq = x1 - t1m
    eq = eq if go else s[8]
    ieq = s[12] + dt * eq
    isq = s[13] + dt * _sign(eq)
    uq = c[8] * ((((ieq * c[11]) + eq) - s[10]) * c[9] + c[10] * isq) + s[11]
    primed = (pr[0] | go, pr[1] | go, pr[2] | go, pr[3] | go)
    return (t2h, e1, u1, ie1, is1, t1m, eq, uq, ieq, isq, y), (x2, x3, x1, xq), primed


@kernel
def rise_step(st, prev, primed, c, t2, t3, dt0, elapsed, moving, masked, f_alpha, f_active, pending):
    """RiseSliceObservers.step of every slice in one step (no bridge): over dt0 (masked False),
    or each moving slice over its elapsed time and the others frozen. f_alpha (N,): the output
    filter's gain over the step. A slice that moved has nothing pending."""
    for i in range(st.shape[1]):
        go = moving[i] or not masked
        s = (
            st[0, i], st[1, i], st[2, i], st[3, i], st[4, i], st[5, i], st[6, i], st[7, i], st[8, i], st[9, i],
            st[10, i], st[11, i], st[12, i], st[13, i], st[14, i],
        )  # fmt: skip
        ci = (
            c[0, i], c[1, i], c[2, i], c[3, i], c[4, i], c[5, i], c[6, i], c[7, i], c[8, i], c[9, i], c[10, i],
            c[11, i],
        )  # fmt: skip
        p = (prev[0, i], prev[1, i], prev[2, i], prev[3, i])
        pr = (primed[0, i], primed[1, i], primed[2, i], primed[3, i])
        r, p, pr = _rise_math(s, p, pr, ci, t2[i], t3[i], elapsed[i] if masked else dt0, go, f_alpha[i], f_active)
        st[0, i], st[1, i], st[2, i], st[5, i], st[6, i] = r[0], r[1], r[2], r[3], r[4]
        st[7, i], st[8, i], st[9, i], st[12, i], st[13, i], st[14, i] = r[5], r[6], r[7], r[8], r[9], r[10]
        prev[0, i], prev[1, i], prev[2, i], prev[3, i] = p[0], p[1], p[2], p[3]
        primed[0, i], primed[1, i], primed[2, i], primed[3, i] = pr[0], pr[1], pr[2], pr[3]
        if go:
            pending[i] = 0.0


@kernel
def _rise_row(st, prev, primed, ci, i, t2, t3, dt, f_alpha, f_active, pending):
    """rise_rows' step of slice i (every slice over dt) with its constants ci."""
    s = (
        st[0][i], st[1][i], st[2][i], st[3][i], st[4][i], st[5][i], st[6][i], st[7][i], st[8][i], st[9][i],
        st[10][i], st[11][i], st[12][i], st[13][i], st[14][i],
    )  # fmt: skip
    p = (prev[0][i], prev[1][i], prev[2][i], prev[3][i])
    pr = (primed[0][i], primed[1][i], primed[2][i], primed[3][i])
    r, p, pr = _rise_math(s, p, pr, ci, t2[i], t3[i], dt, True, f_alpha[i], f_active)
    st[0][i], st[1][i], st[2][i], st[5][i], st[6][i] = r[0], r[1], r[2], r[3], r[4]
    st[7][i], st[8][i], st[9][i], st[12][i], st[13][i], st[14][i] = r[5], r[6], r[7], r[8], r[9], r[10]
    prev[0][i], prev[1][i], prev[2][i], prev[3][i] = p[0], p[1], p[2], p[3]
    primed[0][i], primed[1][i], primed[2][i], primed[3][i] = pr[0], pr[1], pr[2], pr[3]
    pending[i] = 0.0


@row_kernel
def rise_rows(st, prev, primed, c, t2, t3, dt, f_alpha, f_active, pending):
    """rise_step's unmasked step (every slice over dt) on rows: st, prev, primed and c tuples
    of their arrays' rows (the state's 15, 4, 4, the constants' 12)."""
    for i in range(t2.shape[0]):
        ci = (
            c[0][i], c[1][i], c[2][i], c[3][i], c[4][i], c[5][i], c[6][i], c[7][i], c[8][i], c[9][i], c[10][i],
            c[11][i],
        )  # fmt: skip
        _rise_row(st, prev, primed, ci, i, t2, t3, dt, f_alpha, f_active, pending)


@row_kernel
def rise_rows_shared(st, prev, primed, c, g, t2, t3, dt, f_alpha, f_active, pending):
    """rise_rows when every slice has the same gains (as configured, in practice): c the rows of
    the constants that are the slice's own (SHARED_GAINS' complement, 6), g the gains (6 floats).
    Half the constants' memory traffic, which bounds this step at 10 000 slices."""
    g0, g1, g2, g3, g4, g5 = g
    for i in range(t2.shape[0]):
        ci = (c[0][i], c[1][i], c[2][i], g0, g1, g2, c[3][i], c[4][i], c[5][i], g3, g4, g5)
        _rise_row(st, prev, primed, ci, i, t2, t3, dt, f_alpha, f_active, pending)
