"""`kilnd tune`, the thermal part: each slice's thermocouple noise and heat-rate density from a
recording, the RISE and Kalman gains that minimise the expected T1 hat error, and the
cross-validated error where the recording has a validation T1.  The maths is
kilnd.algorithms.gains (the criterion, the choice) and kilnd.algorithms.noise_fit (the
measurements); this module takes the data out of the recording and runs the observers (as the
thermal task builds them, vectorised over the slices).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.gains import (
    OutputFilter,
    RiseDesign,
    choose_t1_gains,
    heat_responses,
)
from kilnd.algorithms.noise_fit import fit_random_walk_density, white_noise_std
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_kalman import SliceKalman
from kilnd.algorithms.thermal_observer import T1Observer
from kilnd.config.root import KilndConfig
from kilnd.config.thermal import SliceGains, T1Gains, per_slice
from kilnd.signals.names import slice_key, truth
from kilnd.tools.csv_format import BAD, Recording

__all__ = ["SliceTuning", "ThermalTuning", "rise_tables", "tune_thermal"]

MIN_ROWS = 600  # fewer common samples of the slices' T2 and T3: nothing is tuned
K2_ETAS = (0.3, 1.0)  # k2 = eta (a/tau) sigma sqrt(pi/2): tried where a validation T1 is recorded
K2_GAIN = 0.05  # ... and kept when it lowers the error on the data by more than this
_FIELDS = ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")


@dataclass(frozen=True)
class Measured:
    sigma2: float  # thermocouple noise on T2, T3 (degC)
    sigma3: float
    q_heat: float  # heat-rate random-walk density (W^2/s)
    used_t1: bool  # the validation T1 entered the density fit


@dataclass(frozen=True)
class SliceTuning:
    slice: int  # 1-based
    measured: Measured
    rise: RiseDesign  # one slice: k1, k2, tau, filter
    zeta: float
    rise_expected: float  # degC: the criterion, and its noise and tracking parts
    rise_noise: float
    rise_tracking: float
    kalman_sigma: float
    kalman_expected: float  # degC: the Kalman filter's steady T1 std at the measured densities
    cv: dict[str, float]  # RMS on the second half of gains tuned on the first ({} if not scored)


@dataclass(frozen=True)
class ThermalTuning:
    dt: float  # the period the gains are for (the config's thermal task)
    recorded_dt: float
    rows: int
    filled: int  # samples held over a bad or empty cell
    slices: list[SliceTuning]
    cv_against: str | None  # "ground truth" (sim/.../t1) or "validation thermocouple"


def _subset(rc: SliceRC, idx: list[int]) -> SliceRC:
    return SliceRC(*(getattr(rc, f)[idx].copy() for f in _FIELDS))


def _held(v: np.ndarray) -> np.ndarray:
    """Forward-fill NaNs (a bad or empty cell holds the last value, as the task holds it)."""
    bad = ~np.isfinite(v)
    if not bad.any():
        return v
    idx = np.where(bad, 0, np.arange(v.size))
    np.maximum.accumulate(idx, out=idx)
    out = v[idx]
    good = np.flatnonzero(~bad)
    if good.size:
        out[: good[0]] = v[good[0]]
    return out


def _column(rec: Recording, name: str, rows: np.ndarray) -> np.ndarray | None:
    if name not in rec:
        return None
    v = rec.values[name][rows].copy()
    v[rec.quality[name][rows] == BAD] = np.nan  # bad: not a measurement
    return v


def measure(rc1: SliceRC, dt: float, y2: np.ndarray, y3: np.ndarray, t1: np.ndarray | None) -> Measured:
    """One slice's thermocouple noise (local-fit residual) and heat-rate density (Whittle fit of
    T2, T3 and the validation T1 where recorded)."""
    s2, s3 = white_noise_std(y2), white_noise_std(y3)
    if not (s2 > 0.0 and s3 > 0.0):
        raise ValueError("no thermocouple noise measurable (a constant or coarsely rounded T2 or T3)")
    ys = [_held(y2), _held(y3)]
    sig = [s2, s3]
    use_t1 = t1 is not None and np.isfinite(t1).mean() > 0.9 and white_noise_std(t1) > 0.0
    if use_t1:
        assert t1 is not None
        ys.insert(0, _held(t1))
        sig.insert(0, white_noise_std(t1))
    cols = slice(0, 3) if use_t1 else slice(1, 3)
    q = fit_random_walk_density(np.column_stack(ys), dt, lambda w: heat_responses(rc1, w)[0][:, cols], sig)
    return Measured(s2, s3, q, bool(use_t1))


def rise_tables(t1: RiseDesign, q: RiseDesign) -> dict[str, SliceGains]:
    """The config tables of per-slice designs (a list only where the slices differ)."""

    def v(a: np.ndarray) -> float | list[float]:
        vals = [float(x) for x in a]
        return vals[0] if all(x == vals[0] for x in vals) else vals

    return {
        "t1_observer": T1Gains(k1=v(t1.k1), k2=v(t1.k2), tau_s=v(t1.tau), filter_rad_s=v(t1.filter_rad_s)),
        "q_observer": SliceGains(k1=v(q.k1), k2=v(q.k2), tau_s=v(q.tau)),
    }


def _stack(designs: list[RiseDesign]) -> RiseDesign:
    return RiseDesign(*(np.concatenate([getattr(d, f) for d in designs]) for f in ("k1", "k2", "tau", "filter_rad_s")))


def _with_k2s(d: RiseDesign, sigma: float) -> list[RiseDesign]:
    """d with k2 = 0 and the K2_ETAS trials: k2 = eta (a/tau) sigma sqrt(pi/2) (with noise-dominated
    e, sgn(e) acts like an extra integral gain k2 sqrt(2/pi)/sigma)."""
    a, tau = float(d.k1[0]) + 1.0, float(d.tau[0])
    k2s = [0.0] + [eta * (a / tau) * sigma * math.sqrt(math.pi / 2.0) for eta in K2_ETAS]
    return [RiseDesign(d.k1, np.array([k2]), d.tau, d.filter_rad_s) for k2 in k2s]


def _rms_halves(err2_first, n_first, err2_second, n_second) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMS over the first half, the second, the whole (NaN where there was nothing to score)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        whole = np.sqrt((err2_first + err2_second) / (n_first + n_second))
        return np.sqrt(err2_first / n_first), np.sqrt(err2_second / n_second), whole


def _run_rise(rc: SliceRC, dt: float, designs: list[RiseDesign], owner: list[int], y2, y3, ref, half: int):
    """T1 hat of the RISE observer and output filter (the thermal task's T1 path) for every
    design at once, design j on slice owner[j]'s data; its RMS against ref over the first half,
    the second half and the whole."""
    many = _subset(rc, owner)
    d = _stack(designs)
    obs = T1Observer(many, d.k1, d.k2, d.tau)
    filt = OutputFilter(d.filter_rad_s)
    y2r, y3r, refr = y2[:, owner], y3[:, owner], ref[:, owner]
    q0 = (y2r[0] - y3r[0]) / many.r2  # the start RiseSlices.reset makes: the quasi-steady profile
    obs.reset(y2r[0] + many.r1 * q0, y2r[0], y3r[0])
    filt.reset(obs.t1_hat)
    acc = [np.zeros(len(owner)) for _ in range(4)]
    for j in range(1, y2r.shape[0]):
        e = filt.step(obs.step(y2r[j], y3r[j], dt), dt) - refr[j]
        ok = np.isfinite(e)
        h = 0 if j < half else 2
        acc[h][ok] += e[ok] ** 2
        acc[h + 1] += ok
    return _rms_halves(*acc)


def _run_kalman(rc: SliceRC, dt: float, settings: list[tuple[float, float]], owner: list[int], x, ref, half: int):
    """T1 hat of SliceKalman (heat_random_walk, (sigma_tc, q_heat) each) on slice owner[j]'s
    data, started from the quasi-steady profile; RMS over the first half, the second, the whole."""
    many = _subset(rc, owner)
    sig, qh = [s for s, _ in settings], [q for _, q in settings]
    # Started with the std it settles at (not the task's wide 300 K): the same estimate after the
    # first half's transient, and the time-varying covariance path for a few hundred steps only.
    steady = SliceKalman(many, dt, sig, q_heat=qh)
    kf = SliceKalman(many, dt, sig, q_heat=qh, t1_std0=steady.steady_t1_std, q_std0=steady.steady_q_std)
    y2, y3, y4, refr = (v[:, owner] for v in (x["t2"], x["t3"], x["t4"], ref))
    kf.reset(y2[0], y3[0], y4[0])
    acc = [np.zeros(len(owner)) for _ in range(4)]
    for j in range(1, y2.shape[0]):
        t1_hat, _ = kf.step(y2[j], y3[j], y4[j], dt)
        e = t1_hat - refr[j]
        ok = np.isfinite(e)
        h = 0 if j < half else 2
        acc[h][ok] += e[ok] ** 2
        acc[h + 1] += ok
    return _rms_halves(*acc)


def _choose(rc: SliceRC, dt: float, meas: list[Measured]):
    return [choose_t1_gains(_subset(rc, [i]), dt, m.sigma2, m.sigma3, m.q_heat) for i, m in enumerate(meas)]


def tune_thermal(cfg: KilndConfig, rec: Recording, note: Callable[[str], None]) -> ThermalTuning | None:
    """Tune every configured slice whose T2 and T3 the recording has (None: no slice)."""
    rc_all = cfg.slice_rc()
    dt = 1.0 / cfg.loop.thermal.rate_hz
    idx = [i for i in range(rc_all.n) if slice_key(i + 1, "t2") in rec and slice_key(i + 1, "t3") in rec]
    if not idx:
        return None
    rows = np.flatnonzero(rec.rows_with([slice_key(i + 1, n) for i in idx for n in ("t2", "t3")]))
    if rows.size < MIN_ROWS:
        note(f"thermal: only {rows.size} rows with every slice's T2 and T3 (at least {MIN_ROWS}): not tuned")
        return None
    rc = _subset(rc_all, idx)
    rec_dt = float(np.median(np.diff(rec.t[rows])))
    same_dt = abs(rec_dt - dt) <= 1e-3 * dt
    if not same_dt:
        note(
            f"thermal: the recording's interval is {rec_dt:.6g} s, the config's period {dt:g} s: noise and heat "
            "rate are measured at the first, the gains chosen for the second (not cross-validated)"
        )

    def cols(node: str, truth_of: bool = False) -> np.ndarray | None:
        got = [_column(rec, truth(slice_key(i + 1, node)) if truth_of else slice_key(i + 1, node), rows) for i in idx]
        if all(c is None for c in got):
            return None
        return np.column_stack([np.full(rows.size, np.nan) if c is None else c for c in got])

    y2, y3, y4 = cols("t2"), cols("t3"), cols("t4")
    assert y2 is not None and y3 is not None
    t1_meas, t1_true = cols("t1"), cols("t1", truth_of=True)
    filled = int((~np.isfinite(y2) | ~np.isfinite(y3)).sum())
    meas, choices, keep = [], [], []
    for j, i in enumerate(idx):
        try:
            m = measure(_subset(rc, [j]), rec_dt, y2[:, j], y3[:, j], None if t1_meas is None else t1_meas[:, j])
            choices.append(choose_t1_gains(_subset(rc, [j]), dt, m.sigma2, m.sigma3, m.q_heat))
            meas.append(m)
            keep.append(j)
        except ValueError as exc:
            note(f"slice {i + 1}: not tuned: {exc}")
    if not keep:
        return None
    if len(keep) < len(idx):
        idx, rc = [idx[j] for j in keep], _subset(rc, keep)
        y2, y3 = y2[:, keep], y3[:, keep]
        y4 = None if y4 is None else y4[:, keep]
        t1_meas = None if t1_meas is None else t1_meas[:, keep]
        t1_true = None if t1_true is None else t1_true[:, keep]
    designs = [c.design for c in choices]
    ref = t1_true if t1_true is not None else t1_meas
    cv: list[dict[str, float]] = [{} for _ in idx]
    cv_against = None
    sigma = [math.sqrt(0.5 * (m.sigma2**2 + m.sigma3**2)) for m in meas]
    if ref is not None and same_dt:
        try:
            designs, cv = _on_the_data(cfg, rc_all, rc, idx, dt, designs, sigma, y2, y3, y4, t1_meas, ref)
            cv_against = "ground truth" if t1_true is not None else "validation thermocouple"
        except ValueError as exc:  # the first half alone says too little
            note(f"thermal: not cross-validated: {exc}")
    out = []
    for j, i in enumerate(idx):
        m, c = meas[j], choices[j]
        kf = SliceKalman(_subset(rc, [j]), dt, sigma[j], q_heat=m.q_heat)
        out.append(
            SliceTuning(
                i + 1,
                m,
                designs[j],
                c.zeta,
                c.expected,
                c.noise,
                c.tracking,
                sigma[j],
                float(kf.steady_t1_std[0]),
                cv[j],
            )
        )
    return ThermalTuning(dt, rec_dt, rows.size, filled, out, cv_against)


def _on_the_data(cfg, rc_all, rc, idx, dt, designs, sigma, y2, y3, y4, t1_meas, ref):
    """Where a validation T1 is recorded: k2 for the chosen designs (kept where it lowers the
    RMS by more than K2_GAIN: RISE's sign term is outside the linear criterion), and the
    cross-validation - tuned on the first half, the observers run over the whole recording, scored
    on the second: the tuned RISE and Kalman, and the config's own observers.  All the RISE
    candidates in one vectorised run, all the Kalman ones in another."""
    n = rc.n
    half = y2.shape[0] // 2
    first = slice(0, half)
    x = {"t2": np.apply_along_axis(_held, 0, y2), "t3": np.apply_along_axis(_held, 0, y3)}
    meas_h = [
        measure(_subset(rc, [j]), dt, y2[first, j], y3[first, j], None if t1_meas is None else t1_meas[first, j])
        for j in range(n)
    ]
    sigma_h = [math.sqrt(0.5 * (m.sigma2**2 + m.sigma3**2)) for m in meas_h]
    half_designs = [c.design for c in _choose(rc, dt, meas_h)]
    th = cfg.thermal
    own_t1, _ = th.observer_gains(rc_all, dt)
    k = len(K2_ETAS) + 1
    cands, owner = [], []
    for j in range(n):
        cands += _with_k2s(designs[j], sigma[j]) + _with_k2s(half_designs[j], sigma_h[j])
        owner += [j] * 2 * k
        if th.method == "rise":
            i = idx[j]
            cands.append(RiseDesign(*(getattr(own_t1, f)[i : i + 1] for f in ("k1", "k2", "tau", "filter_rad_s"))))
            owner.append(j)
    r_first, r_second, r_whole = _run_rise(rc, dt, cands, owner, x["t2"], x["t3"], ref, half)
    per = 2 * k + (th.method == "rise")
    chosen, cv = [], []
    for j in range(n):
        b = j * per
        full = int(np.argmin(r_whole[b : b + k]))
        full = full if r_whole[b + full] < (1.0 - K2_GAIN) * r_whole[b] else 0
        hb = b + k
        hk = int(np.argmin(r_first[hb : hb + k]))
        hk = hk if r_first[hb + hk] < (1.0 - K2_GAIN) * r_first[hb] else 0
        chosen.append(cands[b + full])
        scores = {"rise": float(r_second[hb + hk])}
        if th.method == "rise":
            scores["config"] = float(r_second[b + 2 * k])
        cv.append({key: v for key, v in scores.items() if math.isfinite(v)})
    if y4 is not None and np.isfinite(y4).all(axis=0).any():
        x["t4"] = np.apply_along_axis(_held, 0, y4)
        settings = [(sigma_h[j], meas_h[j].q_heat) for j in range(n)]
        owner = list(range(n))
        own_k = th.kalman
        if th.method == "kalman" and own_k is not None and own_k.model == "heat_random_walk" and own_k.q_heat:
            sig_own, q_own = per_slice(own_k.sigma_tc_c, rc_all.n), per_slice(own_k.q_heat, rc_all.n)
            settings += [(float(sig_own[i]), float(q_own[i])) for i in idx]
            owner += list(range(n))
        _, k_second, _ = _run_kalman(rc, dt, settings, owner, x, ref, half)
        for j in range(n):
            if math.isfinite(k_second[j]):
                cv[j]["kalman"] = float(k_second[j])
            if len(settings) > n and math.isfinite(k_second[n + j]):
                cv[j]["config"] = float(k_second[n + j])
    if ref is t1_meas:  # the validation thermocouple's own noise is not the observer's error
        for j in range(n):
            s1 = white_noise_std(t1_meas[:, j])
            if math.isfinite(s1):
                cv[j] = {key: math.sqrt(max(v * v - s1 * s1, 0.0)) for key, v in cv[j].items()}
    return chosen, cv
