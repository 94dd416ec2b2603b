"""What a recording says about its noise and about how fast its process moves: the inputs of
`kilnd tune`'s choice of gains (kilnd.algorithms.gains).  Pure numpy.

Noise (`white_noise_std`): the residual of a local linear fit.  Over three successive samples of a
slowly moving signal plus white noise of std sigma, the second difference y[k+1] - 2 y[k] + y[k-1]
is the fit's residual (times a constant) and has variance 6 sigma^2 (the signal's own curvature is
negligible at a thermocouple's or a current sensor's sample rate); its median absolute deviation
/ 0.6745 / sqrt(6) is a robust sigma (a spike, a step or a held value moves it little).

How fast the process moves (`fit_random_walk_density`): the unknown input (a slice's wall heat q_w,
the drive's load torque) modelled as a random walk of density q (units^2/s), the model the
Kalman filters use and the criterion of gains.py assumes.  q is fitted by the Whittle likelihood
of the differenced measurements (stationary, whatever the walk does):

    Delta y[k] = y[k] - y[k-1],   S(theta) = |1 - e^-j theta|^2 (q h h^H / (w^2 dt) + N(theta))

with theta = w dt, h(w) the response of each measured channel to the input, N the noise's
spectrum (white: diag(sigma^2); or given), and -log L = sum over the Fourier frequencies of
log det S + d^H S^-1 d / n (d the DFT of Delta y).  S is a rank-one term plus N, so det and inverse
are closed-form (Sherman-Morrison, N diagonal).  A log grid over q, refined by a parabola in log q.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_random_walk_density", "white_noise_std"]

_MAD = 0.6744897501960817  # median |x| of a standard normal


def white_noise_std(y) -> float:
    """Std of the white noise on a slowly moving sampled signal (NaN samples are skipped: only
    second differences of three real samples count); nan if fewer than 10 of those."""
    y = np.asarray(y, dtype=float)
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    d2 = d2[np.isfinite(d2)]
    if d2.size < 10:
        return math.nan
    return float(np.median(np.abs(d2 - np.median(d2))) / _MAD / math.sqrt(6.0))


def fit_random_walk_density(
    y: np.ndarray,
    dt: float,
    response,
    noise,
    q_range: tuple[float, float] = (1e-8, 1e8),
    points: int = 81,
) -> float:
    """The random-walk density q (input units^2/s) that best explains the measurements y
    ((n,) or (n, channels), sampled every dt, no gaps) by the Whittle likelihood above.

    response(w) -> (nw, channels) complex: each channel per unit input at w (rad/s).  noise:
    (channels,) white stds, or a function noise_psd(theta) -> (nw, channels) (the noise's
    discrete spectrum per channel, before differencing).  Returns q_range's bound when the data
    ask for more or less than it allows."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    dy = np.diff(y, axis=0)
    n = dy.shape[0]
    if n < 16 or not np.all(np.isfinite(dy)):
        raise ValueError("need at least 17 finite samples without gaps")
    # A taper (Hann, scaled to unit power) before the DFT: the input's response falls steeply
    # with frequency (as w^-4 for a slice's T2), and the sidelobes of an untapered record's
    # low-frequency power (falling only as w^-2) would pass for input power in the middle band.
    taper = np.hanning(n + 2)[1:-1]
    taper /= math.sqrt(np.mean(taper**2))
    d = np.fft.rfft((dy - dy.mean(axis=0)) * taper[:, None], axis=0)[1:]  # drop theta = 0
    k = np.arange(1, d.shape[0] + 1)
    theta = 2.0 * math.pi * k / n
    keep = theta < math.pi  # the Nyquist bin is real-only: left out
    d, theta = d[keep], theta[keep]
    w = theta / dt
    h = np.asarray(response(w), dtype=complex).reshape(len(w), -1)
    if callable(noise):
        nd = np.asarray(noise(theta), dtype=float).reshape(len(w), -1)
    else:
        nd = np.broadcast_to(np.asarray(noise, dtype=float) ** 2, h.shape)
    a = np.abs(1.0 - np.exp(-1j * theta)) ** 2  # the differencing
    c = 1.0 / (w * w * dt)
    # With N diagonal: v = sqrt(q c) h, S/a = N + v v^H; u = N^-1/2 v.
    hn = h / np.sqrt(nd)
    dn = d / np.sqrt(nd * a[:, None])
    hh = np.sum(np.abs(hn) ** 2, axis=1)  # h^H N^-1 h
    hd = np.sum(np.conj(hn) * dn, axis=1)  # h^H N^-1/2 d / sqrt(a)
    dd = np.sum(np.abs(dn) ** 2, axis=1)
    base = np.sum(np.log(nd * a[:, None]), axis=1)

    def nll(q: np.ndarray) -> np.ndarray:
        g = q[:, None] * c[None, :]
        one = 1.0 + g * hh[None, :]
        quad = dd[None, :] - g * np.abs(hd[None, :]) ** 2 / one
        return np.sum(base[None, :] + np.log(one) + quad / n, axis=1)

    grid = np.geomspace(q_range[0], q_range[1], points)
    vals = nll(grid)
    i = int(np.argmin(vals))
    if i in (0, points - 1):
        return float(grid[i])
    x = np.log(grid[i - 1 : i + 2])
    coef = np.polyfit(x, vals[i - 1 : i + 2], 2)
    if coef[0] <= 0.0:
        return float(grid[i])
    return float(np.exp(np.clip(-coef[1] / (2.0 * coef[0]), x[0], x[2])))
