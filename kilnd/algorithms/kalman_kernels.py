"""The slice Kalman filter's steady-state step as a compiled kernel (kilnd.algorithms.jit):
SliceKalman._step_steady where the slices share one model and its state has four entries
("heat_random_walk", "integrated_random_walk"), on the state's rows (a row kernel: vectorised
over the slices).

    x- = F x + G (u[k-1], u[k]),   x = x- + K (T2 - x-[i2], T3 - x-[i3]),   q = c_q . x

Its sums run in index order, where numpy's matrix products run in the order of the BLAS it
links (which depends on the machine): the two agree to rounding, not to the bit.
"""

from __future__ import annotations

from kilnd.algorithms.jit import row_kernel


@row_kernel
def steady_rows(x, u_prev, t2, t3, u, f_t, g, k_t, c_q, i2, i3, t1_hat, t2_hat, t3_hat, q_hat):
    """x: the state's four rows (N,) each, u_prev the last T4, t2, t3, u (N,) the new samples;
    f_t (4, 4) F^T, g (2, 4) G^T of (u[k-1], u[k]), k_t (2, 4) K^T, c_q (4,); i2, i3 the
    indices of T2 and T3 in the state. x, u_prev and the estimates are written in place."""
    for i in range(t2.shape[0]):
        a, b = u_prev[i], u[i]
        s0, s1, s2, s3 = x[0][i], x[1][i], x[2][i], x[3][i]
        p0 = s0 * f_t[0, 0] + s1 * f_t[1, 0] + s2 * f_t[2, 0] + s3 * f_t[3, 0] + (a * g[0, 0] + b * g[1, 0])
        p1 = s0 * f_t[0, 1] + s1 * f_t[1, 1] + s2 * f_t[2, 1] + s3 * f_t[3, 1] + (a * g[0, 1] + b * g[1, 1])
        p2 = s0 * f_t[0, 2] + s1 * f_t[1, 2] + s2 * f_t[2, 2] + s3 * f_t[3, 2] + (a * g[0, 2] + b * g[1, 2])
        p3 = s0 * f_t[0, 3] + s1 * f_t[1, 3] + s2 * f_t[2, 3] + s3 * f_t[3, 3] + (a * g[0, 3] + b * g[1, 3])
        e2 = t2[i] - (p1 if i2 == 1 else p2)
        e3 = t3[i] - (p2 if i3 == 2 else p3)
        n0 = p0 + (e2 * k_t[0, 0] + e3 * k_t[1, 0])
        n1 = p1 + (e2 * k_t[0, 1] + e3 * k_t[1, 1])
        n2 = p2 + (e2 * k_t[0, 2] + e3 * k_t[1, 2])
        n3 = p3 + (e2 * k_t[0, 3] + e3 * k_t[1, 3])
        x[0][i], x[1][i], x[2][i], x[3][i] = n0, n1, n2, n3
        u_prev[i] = b
        t1_hat[i] = n0
        t2_hat[i] = n1 if i2 == 1 else n2
        t3_hat[i] = n2 if i3 == 2 else n3
        q_hat[i] = n0 * c_q[0] + n1 * c_q[1] + n2 * c_q[2] + n3 * c_q[3]
