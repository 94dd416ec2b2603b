"""`kilnd tune`, the drive part: from a drive recording (a DAQ export with drive/encoder_count and
drive/armature_current, as `kilnd replay` reads), the count quantisation seen by the encoder's
tracking loop, the current sensor's noise and how fast the load moves; then the RISE torque
observer (k1, tau) and the Kalman filter's q_torque that minimise the expected torque error on
this drive's closed speed loop (kilnd.algorithms.gains.torque_expected_error), and the
cross-validated error where the recording has the simulation's torque.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.drive_kalman import DriveKalman
from kilnd.algorithms.gains import (
    DT_MARGIN,
    gains_at,
    rise_torque_response,
    sampling_cap,
    torque_expected_error,
    torque_frequency_grid,
)
from kilnd.algorithms.noise_fit import fit_random_walk_density, white_noise_std
from kilnd.algorithms.rise import rise_stability
from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from kilnd.algorithms.torque_observer import LoadTorqueObserver
from kilnd.config.root import KilndConfig
from kilnd.signals.names import DRIVE_CURRENT, DRIVE_ENCODER, truth
from kilnd.tools.csv_format import BAD, Recording

__all__ = ["DriveTuning", "tune_drive"]

MIN_SECONDS = 5.0  # a shorter drive recording is not tuned
LOCK_S = 0.5  # the start the tracking loop is given to lock before anything is measured
ZETAS = (0.7, 1.0)
MAD = 0.6744897501960817


@dataclass(frozen=True)
class DriveTuning:
    dt: float
    seconds: float
    sigma_count: float  # counts: the tracking loop's residual
    sigma_current: float  # A: the armature current's local-fit residual
    q_torque: float  # (N m)^2/s: the load's random-walk density
    rise_k1: float
    rise_tau: float
    rise_expected: float  # N m: the criterion, its noise and tracking parts
    rise_noise: float
    rise_tracking: float
    kalman_sigma_omega: float  # rad/s: the speed estimate's noise std (the tracking loop's)
    kalman_q_torque: float
    kalman_expected: float
    cv: dict[str, float]  # N m RMS on the second half of gains tuned on the first ({} if not scored)


@dataclass(frozen=True)
class _Data:
    t: np.ndarray
    dts: np.ndarray
    omega: np.ndarray  # the tracking loop's speed state, as the drive task's
    motor_torque: np.ndarray
    err: np.ndarray  # the tracking loop's residual (counts)
    current: np.ndarray
    truth: np.ndarray | None


def _track(cfg: KilndConfig, rec: Recording, rows: np.ndarray) -> _Data:
    d = cfg.drive
    t = rec.t[rows]
    counts = rec.values[DRIVE_ENCODER][rows]
    current = rec.values[DRIVE_CURRENT][rows].copy()
    current[rec.quality[DRIVE_CURRENT][rows] == BAD] = np.nan
    ok = np.isfinite(counts)
    cpr = d.encoder.counts_per_rev
    est = EncoderSpeedEstimator(cpr, d.encoder_bandwidth_hz)
    first = int(np.flatnonzero(ok)[0])
    # Seeded with the mean speed of the first LOCK_S, as the drive task's bumpless start does.
    k_lock = int(np.searchsorted(t, t[first] + LOCK_S))
    span = t[k_lock] - t[first] if k_lock < t.size else 0.0
    w0 = 0.0
    if span > 0.0:
        est.reset(int(counts[first]))
        last = first
        for k in range(first + 1, k_lock + 1):
            if ok[k]:
                est.step(int(counts[k]), t[k] - t[last])
                last = k
        w0 = (est.position_counts - int(counts[first])) * 2.0 * math.pi / cpr / span
    est.reset(int(counts[first]), omega=w0)
    n = t.size
    omega, err = np.full(n, np.nan), np.full(n, np.nan)
    dts = np.diff(t, prepend=t[0])
    last = first
    for k in range(first + 1, n):
        if ok[k]:
            omega[k] = est.step(int(counts[k]), t[k] - t[last])
            err[k] = est.error
            last = k
    fill = np.where(np.isfinite(current), np.arange(n), 0)  # a bad current sample holds the last
    np.maximum.accumulate(fill, out=fill)
    truth_name = truth("drive/torque")
    return _Data(
        t,
        dts,
        omega,
        d.motor.k_t * current[fill],
        err,
        current,
        rec.values[truth_name][rows] if truth_name in rec else None,
    )


def _measure(cfg: KilndConfig, data: _Data, loop, span: slice) -> tuple[float, float, float]:
    """(sigma_count, sigma_current, q_torque) from the samples in span (after the lock)."""
    d = cfg.drive
    err = data.err[span]
    err = err[np.isfinite(err)]
    sigma_count = float(np.median(np.abs(err - np.median(err))) / MAD)
    sigma_current = white_noise_std(data.current[span])
    dt = loop.dt
    omega = data.omega[span]
    tm = data.motor_torque[span]
    good = np.isfinite(omega) & np.isfinite(tm)
    om = np.where(good, omega, np.nan)
    # The load as the data show it: motor torque minus J dw/dt and friction, from the speed estimate.
    load = tm[1:] - d.j_eq * np.diff(om) / data.dts[span][1:] - d.motor.b * om[1:]
    load = load[np.isfinite(load)]
    rad = 2.0 * math.pi / d.encoder.counts_per_rev

    def response(w):
        # L = T_L (1 - (1 - Y) S): the tracking loop's lag inside the closed speed loop
        return (1.0 - (1.0 - loop.speed_estimate_response(w)) * loop.sensitivity(w))[:, None]

    def noise_psd(theta):
        w = theta / dt
        z = np.exp(1j * theta)
        y = loop.speed_estimate_response(w)
        y_n = y * (z - 1.0) / (dt * z) * rad
        u_n = -loop.controller_response(w) * loop.feedback_response(w) * rad * loop.sensitivity(w)
        tm_n = loop.k_t * loop.current_loop_response(w) * u_n
        l_n = tm_n * (1.0 - y) - d.j_eq * (1.0 - 1.0 / z) / dt * y_n
        return (sigma_count**2 * np.abs(l_n) ** 2 + (d.motor.k_t * sigma_current) ** 2)[:, None]

    q = fit_random_walk_density(load, dt, response, noise_psd, q_range=(1e-8, 1e4))
    return sigma_count, sigma_current, q


def _choose(cfg: KilndConfig, loop, sigma_count: float, sigma_current: float, q: float):
    """The RISE (k1, tau) and the Kalman (sigma_omega, q_torque) with the least expected error."""
    d = cfg.drive
    dt = loop.dt
    w = torque_frequency_grid(dt)
    rad = 2.0 * math.pi / d.encoder.counts_per_rev
    sig_t = d.motor.k_t * sigma_current
    wn = 2.0 * math.pi * d.encoder_bandwidth_hz
    best = None
    for zeta in ZETAS:
        bw = np.geomspace(0.3, min(2.0 * wn, float(sampling_cap(dt, zeta))), 40)
        k1, tau = gains_at(bw, zeta)
        stable = np.array([rise_stability(DT_MARGIN * dt, float(a), float(b))[0] for a, b in zip(k1, tau)])
        h_m, h_w = rise_torque_response(w, d.j_eq, k1, tau)
        tot, noise, track = torque_expected_error(loop, w, h_m, h_w, q, sigma_count, sig_t, rad)
        tot = np.where(stable, tot, np.inf)
        i = int(np.argmin(tot))
        if best is None or tot[i] < best[0]:
            best = (float(tot[i]), float(noise[i]), float(track[i]), float(k1[i]), float(tau[i]))
    assert best is not None
    # The Kalman filter is fed the same speed estimate: its noise std, from the tracking loop.
    z = np.exp(1j * w * dt)
    y_n = loop.speed_estimate_response(w) * (z - 1.0) / (dt * z) * rad
    sigma_w = sigma_count * math.sqrt(float(np.trapezoid(np.abs(y_n) ** 2, w)) * dt / math.pi)
    kbest = None
    for qk in np.geomspace(1e-7, 1e2, 28):
        kf = DriveKalman(d.j_eq, d.motor.b, dt, sigma_w, float(qk), precompute=False)
        h_w, h_m = kf.response(w)
        tot, _, _ = torque_expected_error(loop, w, h_m[None, :], h_w[None, :], q, sigma_count, sig_t, rad)
        if kbest is None or tot[0] < kbest[0]:
            kbest = (float(tot[0]), float(qk))
    assert kbest is not None
    return best, (sigma_w, kbest[1], kbest[0])


def tune_drive(cfg: KilndConfig, rec: Recording, note: Callable[[str], None]) -> DriveTuning | None:
    if DRIVE_ENCODER not in rec or DRIVE_CURRENT not in rec:
        return None
    rows = np.flatnonzero(rec.rows_with([DRIVE_ENCODER, DRIVE_CURRENT]))
    rows = rows[np.isfinite(rec.values[DRIVE_ENCODER][rows])]
    if rows.size < 3 or rec.t[rows[-1]] - rec.t[rows[0]] < MIN_SECONDS + LOCK_S:
        note(f"drive: less than {MIN_SECONDS + LOCK_S:g} s of encoder count and armature current: not tuned")
        return None
    dt = float(np.median(np.diff(rec.t[rows])))
    rate = 1.0 / dt
    if abs(rate - cfg.loop.drive.rate_hz) <= 1e-3 * cfg.loop.drive.rate_hz:
        rate = cfg.loop.drive.rate_hz
    else:
        note(
            f"drive: the recording's rate is {rate:.6g} Hz, the config's {cfg.loop.drive.rate_hz:g} Hz: "
            "tuned for the recording's"
        )
    dt = 1.0 / rate
    loop = cfg.drive.speed_loop(rate)
    data = _track(cfg, rec, rows)
    start = int(np.searchsorted(data.t, data.t[0] + 2.0 * LOCK_S))
    sc, si, q = _measure(cfg, data, loop, slice(start, None))
    (tot, noise, track, k1, tau), (sigma_w, qk, k_exp) = _choose(cfg, loop, sc, si, q)
    cv: dict[str, float] = {}
    if data.truth is not None:
        half = start + (data.t.size - start) // 2
        sc1, si1, q1 = _measure(cfg, data, loop, slice(start, half))
        (_, _, _, k1h, tauh), (sw1, qk1, _) = _choose(cfg, loop, sc1, si1, q1)
        cv = _cross_validate(cfg, data, rate, start, half, (k1h, tauh), (sw1, qk1))
    return DriveTuning(dt, float(data.t[-1] - data.t[0]), sc, si, q, k1, tau, tot, noise, track, sigma_w, qk, k_exp, cv)


def _cross_validate(cfg, data: _Data, rate: float, start: int, half: int, rise, kalman) -> dict[str, float]:
    """The observers tuned on the first half, and the config's own, run over the recording from
    the lock on: their RMS against the recorded torque over the second half."""
    d = cfg.drive
    dt = 1.0 / rate
    own_rise = d.torque_gains(rate)
    observers: dict[str, LoadTorqueObserver | DriveKalman] = {
        "rise": LoadTorqueObserver(d.j_eq, rise[0], 0.0, rise[1], b_visc=d.motor.b),
        "kalman": DriveKalman(d.j_eq, d.motor.b, dt, kalman[0], kalman[1]),
        "config": (
            LoadTorqueObserver(d.j_eq, own_rise.k1, own_rise.k2, own_rise.tau_s, b_visc=d.motor.b)
            if d.torque_method == "rise"
            else DriveKalman(d.j_eq, d.motor.b, dt, d.torque_kalman.sigma_omega, d.torque_kalman.q_torque)
        ),
    }
    assert data.truth is not None
    out = {}
    k0 = start
    while not np.isfinite(data.omega[k0]):
        k0 += 1
    for name, obs in observers.items():
        obs.reset(float(data.omega[k0]), float(data.motor_torque[k0]))
        sq, cnt = 0.0, 0
        last = k0
        for k in range(k0 + 1, data.t.size):
            w = data.omega[k]
            if w != w:
                continue
            hat = obs.step(float(w), float(data.motor_torque[k]), float(data.t[k] - data.t[last]))
            last = k
            if k >= half and math.isfinite(data.truth[k]):
                sq += (hat - data.truth[k]) ** 2
                cnt += 1
        out[name] = math.sqrt(sq / max(cnt, 1))
    return out
