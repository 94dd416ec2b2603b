"""Least-squares identification of a production kiln section's lining from its shell temperature
and the fuel: R_1, C_I and the share w of the fuel heat that reaches the section's lining.

A shell scanner sees the shell; the lining's inner node T_I is not measured. Eliminating it
from the section model (kiln_sections.py, eqs I and S; p = (T_I - T_s)/R_1 is the heat crossing
the lining):

    p = C_s dT_s/dt + u/R_2 - a            u = T_s - T_A, a = axial heat in from the neighbours
    C_I (dT_s/dt + R_1 dp/dt) + p = q      q = w Q (Q: the fuel's heat rate)

which is linear in theta = [w, C_I, R_1 C_I]:

    y = phi . theta,   y = p,   phi = [Q, -dT_s/dt, -dp/dt]

C_s (the steel's mass), rho_B (the steel's section) and R_2 are taken as known - from the
geometry and the shell's h: in steady state only w R_2 shows (T_s - T_A = R_2 w Q), so fuel data
alone cannot separate the film from the heat share; an ambient swing or a shell-fan test could.
T_I, then R_1 = theta_3 / theta_2, follow.

Derivatives come from a state-variable filter: every signal goes through F(s) = 1/(1 + s/beta)^3
(exactly discretised between samples, the inputs linear over a step), whose states are the
filtered signal and its first two derivatives; the equation holds for the filtered signals as
for the raw ones. The first 10/beta seconds (the filter's start) are left out.

Excitation: theta's covariance is sigma^2 t_corr/dt (Phi^T Phi)^-1, sigma the residual's RMS and
t_corr its integrated autocorrelation time; a parameter is identified when its relative standard
error is below rel_err. With a constant fuel rate C_I and R_1 C_I have no information.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.linalg import discretize_foh

__all__ = ["SectionFit", "correlation_time", "fit_sections", "svf_derivatives"]


def svf_derivatives(t: np.ndarray, x: np.ndarray, beta: float) -> np.ndarray:
    """(rows, 3, cols): x filtered by 1/(1 + s/beta)^3 and its first two derivatives, for each
    column of x (rows, cols) sampled at t (rows,). Starts at rest on the first sample."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    b = float(beta)
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-(b**3), -3.0 * b**2, -3.0 * b]])
    bb = np.array([[0.0], [0.0], [b**3]])
    out = np.zeros((x.shape[0], 3, x.shape[1]))
    state = np.zeros((3, x.shape[1]))
    state[0] = x[0]
    out[0] = state
    cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for k in range(1, x.shape[0]):
        dt = round(float(t[k] - t[k - 1]), 6)
        m = cache.get(dt)
        if m is None:
            f, g0, g1 = discretize_foh(a, bb, dt)
            m = cache[dt] = (f, g0[:, 0], g1[:, 0])
        f, g0, g1 = m
        state = f @ state + g0[:, None] * x[k - 1] + g1[:, None] * x[k]
        out[k] = state
    return out


def correlation_time(r: np.ndarray, dt: float) -> float:
    """Integrated autocorrelation time of a residual series (>= dt), summed to the first lag
    where the autocorrelation drops below 0.05."""
    r = np.asarray(r, dtype=float) - np.mean(r)
    n = len(r)
    var = float(r @ r) / n if n else 0.0
    if n < 4 or var <= 0.0:
        return dt
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[: n // 4] / (var * n)
    below = np.nonzero(acf < 0.05)[0]
    k = int(below[0]) if below.size else len(acf)
    return dt * max(1.0, 1.0 + 2.0 * float(acf[1:k].sum()))


@dataclass
class SectionFit:
    """Per section (arrays (N,)): w (heat share of Q), r1 (K/W), c_i (J/K), their relative
    standard errors and whether each is identified (rel SE < rel_err); rms: the residual (W)."""

    w: np.ndarray
    r1: np.ndarray
    c_i: np.ndarray
    rel_se: dict[str, np.ndarray]
    identified: dict[str, np.ndarray]
    rms: np.ndarray
    rows: int


def fit_sections(
    rc: SectionRC,
    t: np.ndarray,
    ts: np.ndarray,
    q_fuel: np.ndarray,
    ambient: float | np.ndarray,
    beta: float,
    rel_err: float = 0.05,
) -> SectionFit:
    """Fit every section of rc (C_s, R_2, rho_B taken as known) to shell temperatures ts
    (rows, N) and the fuel's heat rate q_fuel (rows,) at times t (rows,)."""
    t = np.asarray(t, dtype=float)
    ts = np.asarray(ts, dtype=float)
    n = rc.n
    if ts.shape != (t.size, n):
        raise ValueError(f"ts must be ({t.size}, {n})")
    amb = np.broadcast_to(np.asarray(ambient, dtype=float), (t.size,))
    u = ts - amb[:, None]
    ax = np.stack([rc.axial_heat(row) for row in ts])
    # p = C_s dTs/dt + u/R2 - a: filter Ts (for its derivatives), u/R2 - a, and Q
    sig = np.concatenate([ts, u / rc.r2 - ax, np.asarray(q_fuel, dtype=float)[:, None]], axis=1)
    d = svf_derivatives(t, sig, beta)
    keep = t - t[0] >= 10.0 / beta
    if keep.sum() < 10:
        raise ValueError(f"too short: the filter needs {10.0 / beta:.0f} s before its first usable sample")
    d = d[keep]
    dts, d2ts = d[:, 1, :n], d[:, 2, :n]
    rest, drest = d[:, 0, n : 2 * n], d[:, 1, n : 2 * n]
    qf = d[:, 0, 2 * n]
    p = rc.c_s * dts + rest
    dp = rc.c_s * d2ts + drest
    dt_med = float(np.median(np.diff(t[keep])))
    theta = np.zeros((n, 3))
    cov = np.zeros((n, 3, 3))
    rms = np.zeros(n)
    for i in range(n):
        phi = np.column_stack([qf, -dts[:, i], -dp[:, i]])
        y = p[:, i]
        # scaled columns: the three regressors differ by orders of magnitude
        scale = np.sqrt(np.mean(phi**2, axis=0))
        scale[scale == 0.0] = 1.0
        ps = phi / scale
        gram = ps.T @ ps
        th_s, *_ = np.linalg.lstsq(ps, y, rcond=None)
        resid = y - ps @ th_s
        sigma = float(np.sqrt(np.mean(resid**2)))
        sigma = max(sigma, 1e-6 * float(np.sqrt(np.mean(y**2))))
        noise = sigma**2 * correlation_time(resid, dt_med) / dt_med
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.linalg.pinv(gram, rcond=1e-12)
        theta[i] = th_s / scale
        cov[i] = noise * inv / np.outer(scale, scale)
        rms[i] = sigma
    w, c_i, r1c = theta[:, 0], theta[:, 1], theta[:, 2]
    var = np.diagonal(cov, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        se_w = np.sqrt(var[:, 0]) / np.abs(w)
        se_c = np.sqrt(var[:, 1]) / np.abs(c_i)
        # R1 = theta3/theta2: relative variance of a ratio
        rel3, rel2 = var[:, 2] / r1c**2, var[:, 1] / c_i**2
        cross = cov[:, 1, 2] / (r1c * c_i)
        se_r1 = np.sqrt(np.maximum(rel3 + rel2 - 2.0 * cross, 0.0))
        r1 = r1c / c_i
    rel_se = {"w": se_w, "c_i": se_c, "r1": se_r1}
    physical = {"w": w > 0, "c_i": c_i > 0, "r1": (r1 > 0) & (c_i > 0)}
    identified = {k: np.isfinite(v) & (v < rel_err) & physical[k] for k, v in rel_se.items()}
    clean = {k: np.where(np.isfinite(v), v, math.inf) for k, v in rel_se.items()}
    return SectionFit(w, r1, c_i, clean, identified, rms, int(keep.sum()))
