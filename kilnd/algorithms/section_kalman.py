"""Steady-state Kalman filter of the production kiln's whole coupled network of sections: the
alternative to the RISE section observers, with a standard deviation per section.

State (one state space for the whole kiln, 3N states): per section i the lining node a_i, the
shell T_s,i and the heat rate q_i into the lining (a random walk, density q_heat_i W^2/s):

    C_I,i da_i/dt  = q_i - (a_i - T_s,i)/R_c,i
    C_s,i dT_s,i/dt = (a_i - T_s,i)/R_c,i - (T_s,i - T_A)/R_2,i
                      + rho_B,i-1 (T_s,i-1 - T_s,i) + rho_B,i (T_s,i+1 - T_s,i)
    y_i = T_s,i + v_i (the scanner's section mean, std sigma_ts)

Two lining models (`lining`): "face" puts the lining's capacity at the hot face (a = T_I,
R_c = R_1: eqs I and S of kiln_sections.py); "tnet" puts it mid-lining behind a massless hot
face (a = T_m, R_c = R_1 - R_h, T_I = T_m + R_h q), which represents the heat stored between
the hot face and the shell better and follows a change of the heat input faster (measured in
docs/production-kiln.md; the default).

Why banded. The exact steady-state filter of the network needs the Riccati solution of a 3N
state system: for 200 sections, 600 states, 12-28 s and 4 MB per sample time measured here (a
dense expm, Van Loan noise, doubling), and the sample time is the kiln's revolution period, which
changes with its speed. Its gain is local: the sections couple only through the shell's axial
conduction, so the gain of a section's state on the measurement of a section k places away falls
off geometrically with k (over 90 % of it on the section's own measurement). So each section's
rows of the gain and of the transition matrix are taken from the filter of the window of the
2b+1 sections around it (`band` b, shifted at the kiln's ends; the measured shells just outside
the window are its inputs, their noise added to the process noise): N small Riccati problems of
3(2b+1) states, batched, 0.06 s for 28 sections and 0.3-0.5 s for 200, and the step is two
banded products, O(N b). Against the dense gain (`dense_network_gain`, for tests and
benchmarks/production.py): 2e-11 of its largest entry for 28 sections, 7e-7 for 200; next to
sections the scanner cannot see at all (0.35 m sections under a tyre) the gain is less local and
b = 2 is off by a few % there (b = 6: 1e-5). With N <= 2b+1 the window is the whole kiln and the
filter is exactly the network's.

Sample time. The gains belong to one dt: the nominal one (the nominal revolution period), and a
dt more than dt_tolerance away selects (and caches, 8 at most) the filter for that dt quantised
to 2 % steps (built once, in the step that first needs it; the constructor also builds 2x and
3x the nominal dt, the periods after one or two missed revolutions).

Bad data. The state is always updated with the banded steady-state gain; a section without a
valid measurement contributes no innovation (it is predicted only). Its std is the network's
steady one plus an excess covariance E carried per section (3 x 3): without data it grows,
E <- F E F^T + (P_fix^- - P_fix), and with data it decays, E <- A E A^T with A = (I - k h) F the
section's own closed loop under its steady gain k (P_fix: that loop's fixed point). A reset
starts with E = (start_std^2 - 1) P; a section is back on the steady state when E is below
1e-3 of its steady variances. (A per-section time-varying gain would recover faster, but mixed
with the steady cross-gains of strongly coupled sections - 0.35 m sections, rho_B close to
rho_1 + rho_2 - it overcounts the neighbours' information and diverges.) A section the scanner
never sees (under a tyre) is marked unmeasured at construction: the gains then treat it as a
state seen only through its neighbours.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Literal

import numpy as np

from kilnd.algorithms.kiln_sections import SectionRC
from kilnd.algorithms.linalg import discretize_foh, discretize_noise, steady_state_kalman

__all__ = ["LiningModel", "NetworkKalman", "dense_network_gain"]

LiningModel = Literal["face", "tnet"]
_CACHE = 8
_DT_GRID = math.log(1.02)
_SNAP = 1e-3  # excess variance, relative to the steady one, below which a section is steady
_UNMEASURED_R = 1e12  # variance factor of a measurement that does not exist


def _per_section(value, n: int, name: str) -> np.ndarray:
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), (n,)))
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
        raise ValueError(f"{name} must be finite and > 0")
    return arr


def _continuous(rc: SectionRC, lining: LiningModel, sections: np.ndarray, q_heat: np.ndarray, n: int):
    """(A, B, Qc) of windows of sections: `sections` (W, w) global indices; B's inputs are
    [T_A, y just left of the window, y just right of it]."""
    nw, w = sections.shape
    rc_ = rc.r1 - (rc.r_h if lining == "tnet" else 0.0)
    g1, g2 = 1.0 / rc_, 1.0 / rc.r2
    left, right = rc.rho_left, rc.rho_right
    a = np.zeros((nw, 3 * w, 3 * w))
    b = np.zeros((nw, 3 * w, 3))
    qc = np.zeros((nw, 3 * w, 3 * w))
    for loc in range(w):
        j = sections[:, loc]
        ia, isl, iq = 3 * loc, 3 * loc + 1, 3 * loc + 2
        ci, cs = rc.c_i[j], rc.c_s[j]
        a[:, ia, ia] = -g1[j] / ci
        a[:, ia, isl] = g1[j] / ci
        a[:, ia, iq] = 1.0 / ci
        a[:, isl, ia] = g1[j] / cs
        a[:, isl, isl] = -(g1[j] + g2[j] + left[j] + right[j]) / cs
        b[:, isl, 0] = g2[j] / cs
        if loc > 0:
            a[:, isl, isl - 3] = left[j] / cs
        else:
            b[:, isl, 1] = left[j] / cs  # 0 at the kiln's inlet
        if loc < w - 1:
            a[:, isl, isl + 3] = right[j] / cs
        else:
            b[:, isl, 2] = right[j] / cs  # 0 at the outlet
        qc[:, iq, iq] = q_heat[j]
    return a, b, qc


class _Model:
    """The banded filter for one dt: per section its rows of F, of the T_A input and of K, the
    steady covariance block, the local 3 x 3 blocks for the off-steady path."""

    __slots__ = ("dt", "f_rows", "g0", "g1", "k_rows", "p_blk", "ti_std", "q_std", "f_loc", "a_loc", "grow")

    def __init__(self, kf: NetworkKalman, dt: float) -> None:
        self.dt = dt
        n, w = kf.n, kf.w
        a, b, qc = _continuous(kf.rc, kf.lining, kf.windows, kf.q_heat, n)
        f, g0, g1 = discretize_foh(a, b, dt)
        qd = discretize_noise(a, qc, dt)
        s2 = kf.sigma_ts[kf.windows]  # (N, w)
        left = kf.windows[:, 0] - 1
        right = kf.windows[:, -1] + 1
        for col, nb in ((1, left), (2, right)):  # the outer neighbours' measurement noise
            var = np.where((nb >= 0) & (nb < n), kf.sigma_ts[np.clip(nb, 0, n - 1)] ** 2, 0.0)
            for g in (g0, g1):
                gc = g[:, :, col]
                qd += var[:, None, None] * (gc[:, :, None] * gc[:, None, :])
        h = np.zeros((n, w, 3 * w))
        h[:, np.arange(w), 3 * np.arange(w) + 1] = 1.0
        meas = kf.measured[kf.windows]
        r = np.zeros((n, w, w))
        r[:, np.arange(w), np.arange(w)] = s2**2 * np.where(meas, 1.0, _UNMEASURED_R)
        k, _, p_filt = steady_state_kalman(f, h, qd, r)
        c = 3 * kf.centre
        rows = c[:, None] + np.arange(3)[None, :]  # (N, 3)
        take = np.arange(n)[:, None]
        blk = (take[:, :, None], rows[:, :, None], rows[:, None, :])
        self.f_rows = f[take, rows, :]  # (N, 3, 3w)
        self.g0 = g0[take, rows, 0]  # (N, 3)
        self.g1 = g1[take, rows, 0]
        k_rows = k[take, rows, :]  # (N, 3, w)
        k_rows[~meas[:, None, :].repeat(3, axis=1)] = 0.0
        self.k_rows = k_rows
        self.p_blk = p_filt[blk]  # (N, 3, 3): the section's steady covariance
        self.ti_std = np.sqrt(np.einsum("ni,nij,nj->n", kf.c_ti, self.p_blk, kf.c_ti))
        self.q_std = np.sqrt(self.p_blk[:, 2, 2])
        # The section's own loop, for its excess covariance off the steady state.
        self.f_loc = f[blk]
        qd_loc = qd[blk]
        k_own = k_rows[np.arange(n), :, kf.centre]  # (N, 3): gain on the own measurement
        ikh = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        ikh[:, :, 1] -= k_own
        self.a_loc = ikh @ self.f_loc
        w_loc = ikh @ qd_loc @ np.swapaxes(ikh, 1, 2)
        w_loc += (kf.sigma_ts**2)[:, None, None] * k_own[:, :, None] * k_own[:, None, :]
        fix = np.zeros((n, 3, 3))
        ok = kf.measured  # an unmeasured section's own loop is not stable (q is a random walk)
        fix[ok] = _lyapunov(self.a_loc[ok], w_loc[ok])
        self.grow = self.f_loc @ fix @ np.swapaxes(self.f_loc, 1, 2) + qd_loc - fix  # per step without data


def _lyapunov(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """P = A P A^T + W for stable A (batched), by doubling."""
    p, ak = w.copy(), a.copy()
    for _ in range(64):
        step = ak @ p @ np.swapaxes(ak, 1, 2)
        p = p + step
        ak = ak @ ak
        if np.all(np.abs(step) <= 1e-14 * np.abs(p)):
            break
    return 0.5 * (p + np.swapaxes(p, 1, 2))


class NetworkKalman:
    """T_I, q and their std for N coupled sections (see the module docstring).

    rc: the sections; dt: nominal sample time (s); sigma_ts: the section mean's noise std
    (degC, scalar or (N,)); q_heat: heat-rate random-walk density (W^2/s, scalar or (N,));
    lining: "tnet" or "face"; band: b, the gain's half-width in sections; measured: bool (N,),
    False for a section the scanner never sees; start_std: the std after reset relative to the
    steady one (the quasi-steady start is good when the kiln is steady; a large start covariance
    makes the first revolutions' noise move T_I hat by tens of K, as T_s hardly constrains it).

    Attributes (N,) after step(): ti_hat, q_hat, ts_hat, ti_std, q_std, at_steady_state."""

    def __init__(
        self,
        rc: SectionRC,
        dt: float,
        sigma_ts,
        q_heat,
        lining: LiningModel = "tnet",
        band: int = 2,
        measured=None,
        *,
        start_std: float = 2.0,
        dt_tolerance: float = 0.1,
    ) -> None:
        if lining not in ("face", "tnet"):
            raise ValueError(f"lining must be 'face' or 'tnet', got {lining!r}")
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError("dt must be finite and > 0")
        if band < 0:
            raise ValueError("band must be >= 0")
        if not 0.0 <= dt_tolerance < 1.0:
            raise ValueError("dt_tolerance must be in [0, 1)")
        n = rc.n
        self.rc, self.n, self.lining, self.dt, self.dt_tolerance = rc, n, lining, dt, float(dt_tolerance)
        self.sigma_ts = _per_section(sigma_ts, n, "sigma_ts")
        self.q_heat = _per_section(q_heat, n, "q_heat")
        self.measured = np.ones(n, dtype=bool) if measured is None else np.asarray(measured, dtype=bool).copy()
        if self.measured.shape != (n,) or not self.measured.any():
            raise ValueError("measured must be (N,) booleans with at least one True")
        self.r_h = rc.r_h if lining == "tnet" else np.zeros(n)
        self.c_ti = np.zeros((n, 3))  # T_I = c_ti . [a, T_s, q]
        self.c_ti[:, 0] = 1.0
        self.c_ti[:, 2] = self.r_h
        self.w = w = min(2 * band + 1, n)
        start = np.clip(np.arange(n) - band, 0, n - w)
        self.windows = start[:, None] + np.arange(w)[None, :]  # (N, w) sections of each window
        self.centre = np.arange(n) - start  # position of the section in its window
        self._state_idx = (3 * self.windows[:, :, None] + np.arange(3)[None, None, :]).reshape(n, 3 * w)
        if not start_std >= 1.0:
            raise ValueError("start_std must be >= 1")
        self.start_std = float(start_std)
        self._models: OrderedDict[float, _Model] = OrderedDict()
        self._nominal = self._build(dt)
        for factor in (2.0, 3.0):  # after one or two missed revolutions
            self._get_model(factor * dt)
        self._cur = self._nominal
        m = self._nominal
        self._x = np.zeros((n, 3))
        self._xp = np.zeros((n, 3))
        self._nu = np.zeros(n)
        self._ta_prev = 0.0
        self._excess = np.zeros((n, 3, 3))
        self.at_steady_state = np.ones(n, dtype=bool)
        self.ti_hat = np.zeros(n)
        self.q_hat = np.zeros(n)
        self.ts_hat = np.zeros(n)
        self.ti_std = m.ti_std.copy()
        self.q_std = m.q_std.copy()

    # ------------------------------------------------------------------------------- model
    def _build(self, dt: float) -> _Model:
        m = _Model(self, dt)
        self._models[dt] = m
        return m

    def _get_model(self, dt: float) -> _Model:
        if abs(dt - self.dt) <= self.dt_tolerance * self.dt:
            return self._nominal
        key = self.dt * math.exp(_DT_GRID * round(math.log(dt / self.dt) / _DT_GRID))
        m = self._models.get(key)
        if m is None:
            m = self._build(key)
            if len(self._models) > _CACHE:
                for k in self._models:  # evict the oldest that is not the nominal model
                    if k != self.dt:
                        del self._models[k]
                        break
        self._models.move_to_end(key)
        return m

    @property
    def gain_rows(self) -> np.ndarray:
        """The nominal banded gain: (N, 3, w), section i's rows on the measurements of the
        sections in its window (self.windows[i]); state order [a, T_s, q]."""
        return self._nominal.k_rows

    @property
    def steady_ti_std(self) -> np.ndarray:
        return self._nominal.ti_std

    def dense_gain(self) -> np.ndarray:
        """The nominal banded gain as a dense (3N, N) matrix (for comparisons)."""
        n = self.n
        k = np.zeros((3 * n, n))
        for i in range(n):
            k[3 * i : 3 * i + 3, self.windows[i]] = self._nominal.k_rows[i]
        return k

    # ------------------------------------------------------------------------------- public
    def reset(self, ts, ambient: float, mask=None) -> None:
        """Start from the measured shell's quasi-steady state (rc.quasi_steady) with the steady
        covariance times start_std^2; with a bool mask (N,) only those sections."""
        ts = np.asarray(ts, dtype=float)
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        ti0, q0 = self.rc.quasi_steady(ts, ambient)
        self._x[sel, 0] = (ti0 - self.r_h * q0)[sel]
        self._x[sel, 1] = ts[sel]
        self._x[sel, 2] = q0[sel]
        m = self._cur
        sel &= self.measured  # an unmeasured section stays on the network's steady state
        self._excess[sel] = (self.start_std**2 - 1.0) * m.p_blk[sel]
        self.at_steady_state[sel] = self.start_std == 1.0
        self._ta_prev = float(ambient)
        self._outputs()
        self._stds(m)

    def step(self, ts, ambient: float, dt: float, valid=None) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt (s) to the new section means ts (N,) and ambient; valid: bool (N,) or
        None (all finite ones). Returns (ti_hat, q_hat) (attributes: do not mutate)."""
        m = self._cur if self._cur.dt == dt else self._get_model(float(dt))
        self._cur = m
        y = np.asarray(ts, dtype=float)
        ok = np.isfinite(y) & self.measured
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool)
        x, xp = self._x, self._xp
        # prediction over the whole network: x- = F x + G0 T_A[k-1] + G1 T_A[k] (banded F)
        xw = x.reshape(-1)[self._state_idx]  # (N, 3w)
        np.einsum("nij,nj->ni", m.f_rows, xw, out=xp)
        xp += m.g0 * self._ta_prev
        xp += m.g1 * ambient
        self._ta_prev = float(ambient)
        nu = self._nu
        np.subtract(y, xp[:, 1], out=nu, where=ok)
        nu[~ok] = 0.0
        # update with the banded steady-state gain
        np.einsum("nij,nj->ni", m.k_rows, nu[self.windows], out=x)
        x += xp
        ss = self.at_steady_state
        if not (ss.all() and (ok | ~self.measured).all()):
            self._off_steady(m, ok)
        self._outputs()
        return self.ti_hat, self.q_hat

    def _off_steady(self, m: _Model, ok: np.ndarray) -> None:
        """The excess covariance of sections that miss a measurement or are recovering (see
        the module docstring); back on the steady state below 1e-3 of its variances."""
        ss = self.at_steady_state
        ss &= ok | ~self.measured  # a measured section that misses its measurement leaves it
        idx = np.flatnonzero(~ss)
        if idx.size == 0:
            return
        e = self._excess[idx]
        upd = ok[idx]
        a = np.where(upd[:, None, None], m.a_loc[idx], m.f_loc[idx])
        e = a @ e @ np.swapaxes(a, 1, 2)
        e[~upd] += m.grow[idx[~upd]]
        self._excess[idx] = e
        c = self.c_ti[idx]
        small = (np.einsum("ni,nij,nj->n", c, e, c) < _SNAP * m.ti_std[idx] ** 2) & (
            e[:, 2, 2] < _SNAP * m.q_std[idx] ** 2
        )
        back = idx[upd & small]
        ss[back] = True
        self._excess[back] = 0.0
        self._stds(m)

    def _stds(self, m: _Model) -> None:
        ss = self.at_steady_state
        self.ti_std[ss] = m.ti_std[ss]
        self.q_std[ss] = m.q_std[ss]
        off = ~ss
        if off.any():
            p = m.p_blk[off] + self._excess[off]
            c = self.c_ti[off]
            self.ti_std[off] = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", c, p, c), 0.0))
            self.q_std[off] = np.sqrt(np.maximum(p[:, 2, 2], 0.0))

    def _outputs(self) -> None:
        x = self._x
        np.multiply(self.r_h, x[:, 2], out=self.ti_hat)
        self.ti_hat += x[:, 0]
        self.q_hat[:] = x[:, 2]
        self.ts_hat[:] = x[:, 1]


def dense_network_gain(
    rc: SectionRC, dt: float, sigma_ts, q_heat, lining: LiningModel = "tnet", measured=None
) -> tuple[np.ndarray, np.ndarray]:
    """The exact steady-state gain of the whole network as one dense state space (3N states,
    state order per section [a, T_s, q]; `measured` as for NetworkKalman): (K (3N, N), T_I std
    (N,)). Cost grows as N^3: a reference for tests and benchmarks, not for the loop."""
    n = rc.n
    sections = np.arange(n)[None, :]
    a, b, qc = _continuous(rc, lining, sections, _per_section(q_heat, n, "q_heat"), n)
    sig = _per_section(sigma_ts, n, "sigma_ts")
    f, _, _ = discretize_foh(a, b, dt)
    qd = discretize_noise(a, qc, dt)
    h = np.zeros((1, n, 3 * n))
    h[0, np.arange(n), 3 * np.arange(n) + 1] = 1.0
    meas = np.ones(n, dtype=bool) if measured is None else np.asarray(measured, dtype=bool)
    r = np.diag(sig**2 * np.where(meas, 1.0, _UNMEASURED_R))[None]
    k, _, p = steady_state_kalman(f, h, qd, r)
    k[0][:, ~meas] = 0.0
    c = np.zeros((n, 3 * n))
    c[np.arange(n), 3 * np.arange(n)] = 1.0
    if lining == "tnet":
        c[np.arange(n), 3 * np.arange(n) + 2] = rc.r_h
    std = np.sqrt(np.einsum("ni,ij,nj->n", c, p[0], c))
    return k[0], std
