"""Process-noise densities of the Kalman filters from plain statements ("X can change by D in T").

Tuning without spectral densities: a random walk of density q drifts by a standard deviation of
sqrt(q T) in T seconds, so "X can change by D in T" is q = D^2 / T (random_walk_density and the
named helpers below); q_torque_for_bandwidth picks the drive's q from a bandwidth.  Larger q:
faster, noisier.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "q_heat_from_change",
    "q_rate_from_change",
    "q_t1_from_change",
    "q_torque_for_bandwidth",
    "q_torque_from_change",
    "random_walk_density",
]


def random_walk_density(change: float | np.ndarray, horizon_s: float) -> float | np.ndarray:
    """Spectral density q of a random walk that drifts by `change` (one standard deviation) in
    `horizon_s` seconds: q = change^2 / horizon_s (units: change^2 / s)."""
    if not horizon_s > 0.0:
        raise ValueError("horizon_s must be > 0")
    c = np.asarray(change, dtype=float)
    if not np.all(np.isfinite(c)) or np.any(c < 0.0):
        raise ValueError("change must be finite and >= 0")
    q = c * c / float(horizon_s)
    return float(q) if q.ndim == 0 else q


def q_heat_from_change(watts, horizon_s: float = 3600.0):
    """q_heat (W^2/s) for "the heat rate into a slice can change by `watts` in `horizon_s`"
    (model "heat_random_walk").  Recommended: thesis slice ~5 W in a minute (q_heat 0.3-0.5 at
    0.1 s and 1 s); lab slice ~100 W in 1 h (q_heat 3, at 1 s and 10 s)."""
    return random_walk_density(watts, horizon_s)


def q_t1_from_change(kelvin, horizon_s: float = 3600.0):
    """q_t1 (K^2/s) for "T1 can change by `kelvin` in `horizon_s`" (model "random_walk")."""
    return random_walk_density(kelvin, horizon_s)


def q_rate_from_change(kelvin, horizon_s: float = 3600.0):
    """q_rate (K^2/s^3) for "T1 can leave its straight-line extrapolation by `kelvin` in
    `horizon_s`" (model "integrated_random_walk": the rate is a random walk, and the position
    error it integrates to after T has variance q T^3 / 3)."""
    if not horizon_s > 0.0:
        raise ValueError("horizon_s must be > 0")
    q = random_walk_density(kelvin, horizon_s)
    return q * 3.0 / (float(horizon_s) ** 2)


def q_torque_from_change(newton_metres, horizon_s: float = 1.0):
    """q_torque ((N m)^2/s) for "the load torque at the motor can change by `newton_metres` in
    `horizon_s`".  Lab drive (J_eq 0.232 kg m2, full load 3 N m), see q_torque_for_bandwidth:
    clean speed (1e-3 rad/s) q 0.44 at 1 kHz, 0.86 at 100 Hz; 1 % speed noise (0.019 rad/s)
    q 0.05 at 1 kHz, 0.03 at 100 Hz."""
    return random_walk_density(newton_metres, horizon_s)


def q_torque_for_bandwidth(bandwidth_rad_s: float, j_eq: float, sigma_omega: float, dt: float) -> float:
    """q_torque ((N m)^2/s) that gives the drive filter error dynamics of natural frequency
    `bandwidth_rad_s` (damping ~0.7) for speed noise sigma_omega (rad/s) sampled every dt.

    Continuous limit of the two-state filter: w_n^4 = q_torque / (J^2 sigma_omega^2 dt), exact
    to a few % while w_n dt < 0.3.  The load-torque estimate then settles (2 %) in ~6/w_n and its
    noise std is about J sigma_omega w_n^1.5 sqrt(1.4 dt) (DriveKalman.torque_std is exact)."""
    if not (bandwidth_rad_s > 0.0 and j_eq > 0.0 and sigma_omega > 0.0 and dt > 0.0):
        raise ValueError("bandwidth, j_eq, sigma_omega and dt must be > 0")
    return float(bandwidth_rad_s) ** 4 * float(j_eq) ** 2 * float(sigma_omega) ** 2 * float(dt)


# --------------------------------------------------------------------------------- thermal filter
