"""Observer gains: the default rules, the noise gain and the expected error of the sampled
observers, and their stability; the one place the config defaults, `kilnd check-config` and
`kilnd tune` take them from.  Pure maths (numpy), vectorised over slices or candidates.

T1 observer (thermal_observer.T1Observer, k2 = 0), optionally followed by our output filter
(`OutputFilter`: not in the thesis).  With S = R1 C2 and a = k1 + 1, its error dynamics are
s^2 + a s + a/tau, i.e. critically damped or not at w with a = 2 zeta w, tau = 2 zeta/w; white
thermocouple noise reaches T1 hat with the high-frequency gain S a (erratum 10's S a/tau holds
only at tau = 1 s).  The observer is written here as the exact linear state-space model of its
sampled step (`t1_state_space`, checked against T1Observer in tests/test_gains.py), from which:

- `t1_noise_gain`: the RMS of T1 hat per unit RMS of white noise on T2 and T3 (a discrete
  Lyapunov equation: exact for the implemented observer, filter included);
- `t1_expected_error`: the criterion the defaults and `kilnd tune` minimise,
      E[(T1hat - T1)^2] = sigma2^2 N2 + sigma3^2 N3                         (noise)
                        + (1/pi) int_0^{pi/dt} |E(w)|^2 q_heat / w^2 dw     (tracking)
  with q_w a random walk of density q_heat (W^2/s, the model SliceKalman uses: "how fast the
  process moves"), E = H2 H_qT2 + H3 H_qT3 - H_qT1 the error of T1 hat per W of heat at w (H2,
  H3 the observer's responses at z = exp(j w dt), H_qTi the RC slice's, T4 eliminated);
- `t1_stable`: the spectral radius of the sampled loop below 1 (at 1.5 dt for jitter).

Default T1 gains (`default_t1_gains`), zeta = 0.7: the noise on T1 hat is about beta = 4 times the
thermocouple noise.  A first-order filter at m w (m = 4) after an observer at w passes white noise
with variance (S a sigma)^2 m w dt/2, so a slow slice (R1 C2 >> dt) gets
      w = (beta / (2 zeta S sqrt(m dt/2)))^(2/3),   filter at m w;
a fast one (the filter would sit near the Nyquist frequency, m w dt > 0.5) or one the sampling
limits gets no filter and S a = beta, capped so that the sampled loop keeps g (2 + h/tau) <= 3 at
h = 1.5 dt (3/4 of the Jury bound).  The heat-rate observer runs at w/4, critically damped, fed the
filtered T1 hat (fed the unfiltered one, its noise gain C1 a makes q hat ~14x noisier on the lab
slice at constant heat: tests/test_gains.py; at w/2 it was noisier on slow heat and no better on
fast heat).

Torque observer (torque_observer.py): the same error dynamics with S = J_eq; its speed input is the
encoder tracking loop's speed w, which lags the true speed by the loop's wn^2/(s + wn)^2: an
observer faster than ~wn/4 reads that lag as torque.  Default critically damped at
      w_T = min(2 pi f_est / 8, the sampling cap),   k1 = 2 w_T - 1,  tau = 2/w_T.
`torque_expected_error` is the drive's criterion (`kilnd tune` on a drive recording): the load a
random walk of density q_torque, the speed estimate's noise from the count quantisation through
the tracking loop, the current sensor's noise, the closed speed loop (speed_loop.SpeedLoop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.rise import rise_stability

__all__ = [
    "BETA",
    "DT_MARGIN",
    "NOISE_GAIN_MAX",
    "OutputFilter",
    "RiseDesign",
    "choose_t1_gains",
    "default_q_gains",
    "default_t1_gains",
    "default_torque_gains",
    "gains_at",
    "heat_responses",
    "rise_torque_response",
    "sampling_cap",
    "t1_expected_error",
    "t1_noise_gain",
    "t1_response",
    "t1_stable",
    "t1_state_space",
    "torque_expected_error",
    "torque_frequency_grid",
]

DT_MARGIN = 1.5  # gains are checked at 1.5x the nominal period: the measured dt jitters above it
BETA = 4.0  # default T1 hat noise, in units of the thermocouple noise
ZETA = 0.7  # default damping of the thermal observers' error dynamics
FILTER_RATIO = 4.0  # default output filter corner / observer bandwidth
Q_RATIO = 0.25  # heat-rate observer bandwidth / T1 observer bandwidth (it is fed T1 hat)
NOISE_GAIN_MAX = 10.0  # check-config refuses a T1 hat noise gain above this (degC per degC)
TORQUE_OF_ENCODER = 1.0 / 8.0  # default torque-observer bandwidth / tracking-loop bandwidth


@dataclass(frozen=True)
class RiseDesign:
    """RISE gains (arrays per slice, or floats) and our output filter's corner (0: none)."""

    k1: np.ndarray
    k2: np.ndarray
    tau: np.ndarray
    filter_rad_s: np.ndarray

    @property
    def bandwidth(self) -> np.ndarray:
        """sqrt(a/tau): the natural frequency of the linear error dynamics (rad/s)."""
        return np.sqrt((self.k1 + 1.0) / self.tau)


def gains_at(w, zeta) -> tuple[np.ndarray, np.ndarray]:
    """(k1, tau) of the error dynamics s^2 + 2 zeta w s + w^2: a = 2 zeta w, tau = a/w^2."""
    w = np.asarray(w, dtype=float)
    a = 2.0 * np.asarray(zeta, dtype=float) * w
    return a - 1.0, a / (w * w)


def sampling_cap(dt: float, zeta, margin: float = DT_MARGIN, frac: float = 0.75) -> np.ndarray:
    """Largest w whose sampled loop keeps g (2 + h/tau) <= 4 frac at h = margin dt (g = 2 zeta w h,
    tau = 2 zeta/w): with x = w h, x^2 + 4 zeta x - 4 frac = 0."""
    z = np.asarray(zeta, dtype=float)
    return (-2.0 * z + np.sqrt(4.0 * z * z + 4.0 * frac)) / (margin * dt)


# ---------------------------------------------------------------------------------------------
# defaults
# ---------------------------------------------------------------------------------------------
def default_t1_gains(r1c2, dt: float, beta: float = BETA, zeta: float = ZETA, m: float = FILTER_RATIO) -> RiseDesign:
    """The default T1 observer gains per slice (module docstring), from R1 C2 and the period."""
    s = np.atleast_1d(np.asarray(r1c2, dtype=float))
    w_n = (beta / (2.0 * zeta * s * math.sqrt(m * dt / 2.0))) ** (2.0 / 3.0)
    w_s = float(sampling_cap(dt, zeta))
    filtered = (w_n < w_s) & (m * w_n * dt <= 0.5)
    w = np.where(filtered, w_n, np.minimum(beta / (2.0 * zeta * s), w_s))
    k1, tau = gains_at(w, zeta)
    return RiseDesign(k1, np.zeros_like(w), tau, np.where(filtered, m * w, 0.0))


def default_q_gains(t1: RiseDesign, dt: float) -> RiseDesign:
    """The heat-rate observer, critically damped at a quarter of the T1 observer's bandwidth (it
    is fed T1 hat, whose noise it sees through C1 a), within the sampling cap."""
    w = np.minimum(Q_RATIO * t1.bandwidth, float(sampling_cap(dt, 1.0)))
    k1, tau = gains_at(w, 1.0)
    return RiseDesign(k1, np.zeros_like(w), tau, np.zeros_like(w))


def default_torque_gains(dt: float, encoder_bandwidth_hz: float) -> tuple[float, float]:
    """(k1, tau) of the default load-torque observer (module docstring)."""
    w = min(2.0 * math.pi * encoder_bandwidth_hz * TORQUE_OF_ENCODER, float(sampling_cap(dt, 1.0)))
    k1, tau = gains_at(w, 1.0)
    return float(k1), float(tau)


# ---------------------------------------------------------------------------------------------
# the output filter (our addition to the thesis's observer)
# ---------------------------------------------------------------------------------------------
class OutputFilter:
    """First-order low-pass on T1 hat per slice, y += (1 - exp(-wf dt)) (x - y); wf = 0 passes
    the input through.  Outside the observer's loop: it does not change its stability."""

    def __init__(self, rad_s) -> None:
        wf = np.atleast_1d(np.asarray(rad_s, dtype=float))
        if not np.all(np.isfinite(wf)) or np.any(wf < 0.0):
            raise ValueError("filter corners must be finite and >= 0")
        self.rad_s = wf
        self.active = bool(np.any(wf > 0.0))
        self.y = np.zeros(wf.shape[0])
        self._alpha = np.ones(wf.shape[0])
        self._dt = -1.0

    def reset(self, value, mask: np.ndarray | None = None) -> None:
        v = np.broadcast_to(np.asarray(value, dtype=float), self.y.shape)
        if mask is None:
            self.y[:] = v
        else:
            np.copyto(self.y, v, where=np.asarray(mask, dtype=bool))

    def gain(self, dt) -> np.ndarray:
        """1 - exp(-wf dt) per slice (1 where wf = 0) over dt (s, or (N,) per slice); for a
        float dt the array is kept for the next step with the same dt."""
        if np.ndim(dt):
            return np.where(self.rad_s > 0.0, -np.expm1(-self.rad_s * np.asarray(dt, dtype=float)), 1.0)
        if dt != self._dt:
            self._dt = dt
            self._alpha = np.where(self.rad_s > 0.0, -np.expm1(-self.rad_s * dt), 1.0)
        return self._alpha

    def step(self, x: np.ndarray, dt, mask: np.ndarray | None = None) -> np.ndarray:
        """Filter x (N,) over dt (s, or (N,) per slice); with a bool mask only those slices
        move (the others hold)."""
        if not self.active:
            if mask is None:
                self.y[:] = x
            else:
                np.copyto(self.y, x, where=np.asarray(mask, dtype=bool))
            return self.y
        d = (x - self.y) * self.gain(dt)
        if mask is not None:
            d *= np.asarray(mask, dtype=bool)
        self.y += d
        return self.y


# ---------------------------------------------------------------------------------------------
# the T1 observer as a linear sampled system
# ---------------------------------------------------------------------------------------------
def _per(value, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=float), (n,)).astype(float)


def t1_state_space(rc: SliceRC, dt: float, k1, tau, filter_rad_s=0.0) -> tuple[np.ndarray, ...]:
    """(A, B, C, D), batched (N, ...), of the T1 observer's linear step (k2 = 0) and the output
    filter: state [T2 prev, T3 prev, T2 hat, T1 hat, e prev, filter], input [T2, T3] measured,
    output the filtered T1 hat; x[k+1] = A x[k] + B y[k], out[k] = C x[k] + D y[k]."""
    n = rc.n
    s, gam = rc.r1 * rc.c2, 1.0 / (rc.r2 * rc.c2)
    a = _per(k1, n) + 1.0
    tau = _per(tau, n)
    wf = _per(filter_rad_s, n)
    alpha = np.where(wf > 0.0, -np.expm1(-wf * dt), 1.0)
    c2, c3 = 0.5 * dt * (1.0 / s + gam), 0.5 * dt * gam
    g, h = s * a * (1.0 + dt / tau), s * a
    z = np.zeros(n)
    one = np.ones(n)
    # T2hat' = T2hat + (dt/S) T1hat - c2 (p2 + y2) + c3 (p3 + y3)
    x_row = (-c2, c3, one, dt / s, z, z)
    x_in = (-c2, c3)
    # e = y2 - T2hat'
    e_row = tuple(-v for v in x_row)
    e_in = (one - x_in[0], -x_in[1])
    # T1hat' = T1hat + g e - h e_prev ; filter' = (1 - alpha) f + alpha T1hat'
    u_row = tuple(g * v for v in e_row)
    u_row = u_row[:3] + (one + u_row[3], -h + u_row[4], z)
    u_in = (g * e_in[0], g * e_in[1])
    f_row = tuple(alpha * v for v in u_row[:5]) + (1.0 - alpha,)
    f_in = (alpha * u_in[0], alpha * u_in[1])
    rows = [(z, z, z, z, z, z), (z, z, z, z, z, z), x_row, u_row, e_row, f_row]
    ins = [(one, z), (z, one), x_in, u_in, e_in, f_in]
    am = np.stack([np.stack(r, axis=-1) for r in rows], axis=1)
    bm = np.stack([np.stack(r, axis=-1) for r in ins], axis=1)
    return am, bm, am[:, 5:6, :].copy(), bm[:, 5:6, :].copy()


def t1_response(rc: SliceRC, dt: float, k1, tau, filter_rad_s, w) -> tuple[np.ndarray, np.ndarray]:
    """(H2, H3), each (N, nw): T1 hat (filtered) per unit of measured T2 and T3 at z = exp(j w dt),
    the transfer functions of t1_state_space in closed form.  With Z = 1/z, B = dt/(1 - Z),
    C = S a ((1 - Z) + dt/tau)/(1 - Z), M = (1 + Z)/2 (the trapezoid):
    E (1 + B Z C/S) = (1 + B M (1/S + gamma)) T2 - B M gamma T3,  T1 hat = C E,  then the filter
    alpha/(1 - (1 - alpha) Z)."""
    n = rc.n
    s = (rc.r1 * rc.c2)[:, None]
    gam = 1.0 / (rc.r2 * rc.c2)[:, None]
    a = _per(k1, n)[:, None] + 1.0
    tau = _per(tau, n)[:, None]
    wf = _per(filter_rad_s, n)[:, None]
    alpha = np.where(wf > 0.0, -np.expm1(-wf * dt), 1.0)
    zi = np.exp(-1j * np.asarray(w, dtype=float) * dt)[None, :]
    b = dt / (1.0 - zi)
    c = s * a * ((1.0 - zi) + dt / tau) / (1.0 - zi)
    m = 0.5 * (1.0 + zi)
    den = 1.0 + b * zi * c / s
    f = alpha / (1.0 - (1.0 - alpha) * zi)
    h2 = c * (1.0 + b * m * (1.0 / s + gam)) / den * f
    h3 = -c * b * m * gam / den * f
    return h2, h3


def _lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """P = A P A^T + Q, batched, by the vectorised (Kronecker) linear system."""
    n, k = a.shape[0], a.shape[1]
    eye = np.eye(k * k)
    kron = np.einsum("nij,nkl->nikjl", a, a).reshape(n, k * k, k * k)
    p = np.linalg.solve(eye - kron, q.reshape(n, k * k, 1))
    return p.reshape(n, k, k)


def _spectral_radius(a: np.ndarray) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(a)), axis=-1)


def t1_stable(rc: SliceRC, dt: float, k1, tau, margin: float = DT_MARGIN) -> np.ndarray:
    """Per slice: the sampled linear loop is stable at margin x dt (Jury bound and eigenvalues)."""
    h = margin * dt
    a, _, _, _ = t1_state_space(rc, h, k1, tau)
    k1a, taua = _per(k1, rc.n), _per(tau, rc.n)
    jury = np.array([rise_stability(h, float(x), float(t))[0] for x, t in zip(k1a, taua)])
    return jury & (_spectral_radius(a) < 1.0)


def t1_noise_gain(rc: SliceRC, dt: float, k1, tau, filter_rad_s=0.0, sigma3_ratio: float = 1.0) -> np.ndarray:
    """RMS of T1 hat per unit RMS of white noise on T2 (and sigma3_ratio times it on T3), per
    slice; inf where the sampled loop is unstable."""
    return np.sqrt(_noise_variances(rc, dt, k1, tau, filter_rad_s, 1.0, sigma3_ratio))


def _noise_variances(rc, dt, k1, tau, filter_rad_s, sigma2, sigma3) -> np.ndarray:
    a, b, c, d = t1_state_space(rc, dt, k1, tau, filter_rad_s)
    n = rc.n
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = _per(sigma2, n) ** 2
    cov[:, 1, 1] = _per(sigma3, n) ** 2
    stable = _spectral_radius(a) < 1.0
    out = np.full(n, np.inf)
    if stable.any():
        a_s, b_s, c_s, d_s, q_s = a[stable], b[stable], c[stable], d[stable], cov[stable]
        p = _lyapunov(a_s, b_s @ q_s @ np.swapaxes(b_s, 1, 2))
        var = c_s @ p @ np.swapaxes(c_s, 1, 2) + d_s @ q_s @ np.swapaxes(d_s, 1, 2)
        out[stable] = np.maximum(var[:, 0, 0], 0.0)
    return out


def heat_responses(rc: SliceRC, w: np.ndarray) -> np.ndarray:
    """(N, nw, 3): T1, T2, T3 per W of wall heat at w (rad/s), the RC slice with T4 eliminated."""
    n = rc.n
    g1, g2, gs = 1.0 / rc.r1, 1.0 / rc.r2, 1.0 / (rc.r3 + rc.r_air)
    gm = np.zeros((n, 3, 3))
    gm[:, 0, 0], gm[:, 0, 1] = -g1, g1
    gm[:, 1, 0], gm[:, 1, 1], gm[:, 1, 2] = g1, -g1 - g2, g2
    gm[:, 2, 1], gm[:, 2, 2] = g2, -g2 - gs
    cm = np.zeros((n, 3, 3))
    cm[:, 0, 0], cm[:, 1, 1], cm[:, 2, 2] = rc.c1, rc.c2, rc.c3
    m = 1j * w[None, :, None, None] * cm[:, None] - gm[:, None]
    rhs = np.zeros((n, len(w), 3, 1), dtype=complex)
    rhs[:, :, 0, 0] = 1.0
    return np.linalg.solve(m, rhs)[..., 0]


def _frequency_grid(rc: SliceRC, dt: float, points: int) -> np.ndarray:
    lo = 1e-3 / float(np.max(rc.r1 * rc.c2 + rc.r2 * rc.c2 + rc.r1 * rc.c1))
    return np.logspace(math.log10(lo), math.log10(0.999 * math.pi / dt), points)


def t1_expected_error(
    rc: SliceRC, dt: float, k1, tau, filter_rad_s, sigma2, sigma3, q_heat, points: int = 400
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(RMS, noise RMS, tracking RMS) of T1 hat per slice under the criterion of the module
    docstring; inf where unstable."""
    n = rc.n
    noise = _noise_variances(rc, dt, k1, tau, filter_rad_s, sigma2, sigma3)
    w = _frequency_grid(rc, dt, points)
    h2, h3 = t1_response(rc, dt, k1, tau, filter_rad_s, w)
    fields = ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")
    if all(np.all(getattr(rc, f) == getattr(rc, f)[0]) for f in fields):  # candidates of one slice
        p = heat_responses(SliceRC(*(getattr(rc, f)[:1] for f in fields)), w)
    else:
        p = heat_responses(rc, w)
    err = h2 * p[..., 1] + h3 * p[..., 2] - p[..., 0]
    integrand = np.abs(err) ** 2 / (w * w)
    track = _per(q_heat, n) * np.trapezoid(integrand, w, axis=1) / math.pi
    track = np.where(np.isfinite(noise), track, np.inf)
    return np.sqrt(noise + track), np.sqrt(noise), np.sqrt(track)


ZETAS = (0.5, 0.7, 1.0)  # the damping ratios the tuner tries
FILTER_RATIOS = (0.0, 2.0, 4.0, 8.0)  # output filter corner / bandwidth (0: none)


@dataclass(frozen=True)
class T1Choice:
    """The tuner's T1 observer for one slice and what the criterion expects of it (degC)."""

    design: RiseDesign  # one slice
    zeta: float
    expected: float
    noise: float
    tracking: float


def _candidates(dt: float, w_lo: float, w_hi: float, points: int):
    out = []
    for zeta in ZETAS:
        cap = float(sampling_cap(dt, zeta))
        for m in FILTER_RATIOS:
            for w in np.geomspace(w_lo, min(w_hi, cap), points):
                if m * w * dt <= 0.5:  # a filter near the Nyquist frequency filters nothing
                    out.append((zeta, m, float(w)))
    return out


def choose_t1_gains(
    rc: SliceRC, dt: float, sigma2: float, sigma3: float, q_heat: float, max_noise_gain: float = NOISE_GAIN_MAX
) -> T1Choice:
    """The T1 observer (zeta, bandwidth, output filter; k2 = 0) of one slice that minimises the
    expected error (t1_expected_error) for its measured thermocouple noise and heat-rate density,
    among those stable at 1.5 dt and with a noise gain of at most max_noise_gain (what
    check-config accepts): a grid of 3 dampings x 4 filter ratios x 24 bandwidths from
    0.3/(R1 C2) to the sampling cap, then 9 bandwidths around the best."""
    if rc.n != 1:
        raise ValueError("one slice at a time")
    s = float(rc.r1[0] * rc.c2[0])

    def evaluate(cands):
        z = np.array([c[0] for c in cands])
        m = np.array([c[1] for c in cands])
        w = np.array([c[2] for c in cands])
        k1, tau = gains_at(w, z)
        many = SliceRC(*(np.repeat(getattr(rc, f), len(cands)) for f in ("r1", "r2", "r3", "c1", "c2", "c3", "r_air")))
        tot, noise, track = t1_expected_error(many, dt, k1, tau, m * w, sigma2, sigma3, q_heat, points=240)
        ok = t1_stable(many, dt, k1, tau) & (t1_noise_gain(many, dt, k1, tau, m * w) <= max_noise_gain)
        tot = np.where(ok, tot, np.inf)
        i = int(np.argmin(tot))
        if not np.isfinite(tot[i]):
            raise ValueError(f"no gains stable at 1.5 x {dt:g} s with a noise gain of at most {max_noise_gain:g}")
        return cands[i], (float(tot[i]), float(noise[i]), float(track[i]))

    coarse = _candidates(dt, 0.3 / s, 1e4 / s, 24)
    (zeta, m, w), _ = evaluate(coarse)
    step = (1e4 / 0.3) ** (1.0 / 23.0)
    fine = [(zeta, m, float(x)) for x in np.geomspace(w / step, w * step, 9)]
    fine = [c for c in fine if c[1] * c[2] * dt <= 0.5 and c[2] <= float(sampling_cap(dt, zeta))]
    (zeta, m, w), (tot, noise, track) = evaluate(fine or [(zeta, m, w)])
    k1, tau = gains_at(w, zeta)
    design = RiseDesign(np.array([float(k1)]), np.zeros(1), np.array([float(tau)]), np.array([m * w]))
    return T1Choice(design, zeta, tot, noise, track)


# ---------------------------------------------------------------------------------------------
# the torque observer on the closed speed loop
# ---------------------------------------------------------------------------------------------
def rise_torque_response(w: np.ndarray, j_eq: float, k1, tau) -> tuple[np.ndarray, np.ndarray]:
    """(h_m, h_w), each (candidates, nw): the RISE torque observer's responses from the motor
    torque, H_T = a (tau s + 1)/(tau s^2 + a tau s + a), and from the speed, -J s H_T."""
    a = np.atleast_1d(np.asarray(k1, dtype=float))[:, None] + 1.0
    t = np.broadcast_to(np.asarray(tau, dtype=float), a.shape[:1])[:, None]
    s = 1j * np.asarray(w, dtype=float)[None, :]
    h = a * (t * s + 1.0) / (t * s * s + a * t * s + a)
    return h, -j_eq * s * h


def torque_expected_error(
    loop,
    w: np.ndarray,
    h_m: np.ndarray,
    h_w: np.ndarray,
    q_torque: float,
    sigma_count: float,
    sigma_torque: float,
    rad_per_count: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(RMS, noise RMS, tracking RMS) in N m of a load-torque observer per candidate, given its
    responses on the grid w from the motor torque (h_m) and from the speed it is fed (h_w), each
    (candidates, nw), on the drive of `loop` (speed_loop.SpeedLoop):

    T_hat = h_m T_m + h_w w_est with T_m = T_L + J s w (the plant) and w_est = Y w + Y_n n (the
    tracking loop: speed state per unit speed, per count of quantisation n).  A load T_L moves the
    speed by -S T_L/(J s) (S: the speed loop's sensitivity), so the error is
    (h_m - 1) T_L - (h_m + h_w Y/(J s)) S T_L, for a random-walk load of density q_torque
    ((N m)^2/s).  The count quantisation (sigma_count counts, white) reaches T_hat through Y_n and
    through the loop's own current (k_t I u_n); the motor torque's noise (sigma_torque N m,
    white: the current sensor x k_t) through h_m."""
    w = np.asarray(w, dtype=float)
    dt, j = loop.dt, loop.j_eq
    js = 1j * w[None, :] * j
    z = np.exp(1j * w * dt)[None, :]
    y = loop.speed_estimate_response(w)[None, :]
    sens = loop.sensitivity(w)[None, :]
    through_speed = h_m + h_w * y / js
    err = (h_m - 1.0) - through_speed * sens
    track = q_torque * np.trapezoid(np.abs(err) ** 2 / (w * w), w, axis=1) / math.pi
    y_n = y * (z - 1.0) / (dt * z) * rad_per_count  # counts -> the speed state
    u_n = -loop.controller_response(w)[None, :] * loop.feedback_response(w)[None, :] * rad_per_count * sens
    tm_n = loop.k_t * loop.current_loop_response(w)[None, :] * u_n  # counts -> motor torque
    hn = through_speed * tm_n + h_w * y_n
    noise = (sigma_count**2) * np.trapezoid(np.abs(hn) ** 2, w, axis=1) * dt / math.pi
    noise += (sigma_torque**2) * np.trapezoid(np.abs(h_m) ** 2, w, axis=1) * dt / math.pi
    return np.sqrt(noise + track), np.sqrt(noise), np.sqrt(track)


def torque_frequency_grid(dt: float, points: int = 600) -> np.ndarray:
    return np.geomspace(1e-3, 0.999 * math.pi / dt, points)
