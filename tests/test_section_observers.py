"""The section observers on data the section network itself generates: RISE per section with its
neighbours' measurements, and the network Kalman filter (banded gain against the dense one,
convergence, std, bad sections, sample time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.kiln_sections import AxialPiece, SectionRC, section_rc_from_geometry
from kilnd.algorithms.linalg import discretize
from kilnd.algorithms.rc_model import Shell
from kilnd.algorithms.rise import critically_damped_gains
from kilnd.algorithms.section_kalman import NetworkKalman, dense_network_gain
from kilnd.algorithms.section_observer import SectionObservers

AMB = 25.0


def kiln(n: int, length: float = 70.0) -> SectionRC:
    r_si = 2.25
    pieces = [
        AxialPiece(0.0, length / 2, (Shell(2.05, r_si, 1.8, 2600.0, 1000.0),), Shell(r_si, 2.29, 45, 7850, 520), 30.0),
        AxialPiece(length / 2, length, (Shell(2.05, r_si, 2.5, 2950, 1050),), Shell(r_si, 2.29, 45, 7850, 520), 30.0),
    ]
    return section_rc_from_geometry(np.linspace(0.0, length, n + 1), pieces)


class Network:
    """The section network stepped exactly (zero-order hold on q and T_A). lining "tnet": the
    lining's capacity mid-lining behind R_h, a massless hot face T_I = T_m + R_h q."""

    def __init__(self, rc: SectionRC, q0: np.ndarray, dt: float, lining: str = "face") -> None:
        self.n = rc.n
        self.r_h = rc.r_h if lining == "tnet" else np.zeros(rc.n)
        r1 = rc.r1 - self.r_h
        self.rc = SectionRC(r1, rc.r2, rc.c_s, rc.c_i, 0.5 * r1, rc.rho_b)
        a, b = self.rc.network()
        self.f, self.g = discretize(a, b, dt)
        tm, ts = self.rc.steady_state(q0, AMB)
        self.x = np.concatenate([tm, ts])
        self.q = q0

    def step(self, q: np.ndarray) -> None:
        self.x = self.f @ self.x + self.g @ np.concatenate([q, [AMB]])
        self.q = q

    @property
    def ti(self):
        return self.x[: self.n] + self.r_h * self.q

    @property
    def ts(self):
        return self.x[self.n :]


def heat(n, t):
    """Heat per section (W): a profile along the kiln that ramps up by 20 % over hours 1-3."""
    base = 2.0e5 * (1.0 + 0.3 * np.sin(np.linspace(0, math.pi, n)))
    return base * (1.0 + 0.2 * np.clip((t - 3600.0) / 7200.0, 0.0, 1.0))


def run(n, observer, hours=6.0, dt=30.0, noise=0.3, seed=1, valid=None, lining="face"):
    rc = kiln(n)
    rng = np.random.default_rng(seed)
    plant = Network(rc, heat(n, 0.0), dt, lining)
    obs = observer(rc)
    obs.reset(plant.ts + rng.normal(0, noise, n), AMB)
    err, std = [], []
    steps = int(hours * 3600 / dt)
    for k in range(1, steps + 1):
        plant.step(heat(n, (k - 0.5) * dt))
        y = plant.ts + rng.normal(0, noise, n)
        ok = None if valid is None else valid(k)
        if isinstance(obs, NetworkKalman):
            obs.step(y, AMB, dt, valid=ok)
            std.append(obs.ti_std.copy())
        else:
            obs.step(y, AMB, dt)
        err.append(obs.ti_hat - plant.ti)
    return np.array(err), np.array(std), obs


def rise(rc, w=2e-4):
    k1, tau = critically_damped_gains(w)
    kq, tq = critically_damped_gains(w / 2)
    return SectionObservers(rc, k1, 0.0, tau, kq, 0.0, tq, dt_max=120.0)


def kalman(rc, lining="tnet", band=2, measured=None):
    q_heat = (8000.0 * 70.0 / rc.n) ** 2 / 3600.0
    return NetworkKalman(rc, 30.0, 0.5, q_heat, lining=lining, band=band, measured=measured)


@pytest.mark.parametrize("n", [3, 28])
def test_rise_tracks_a_heat_ramp_on_the_network_it_models(n):
    err, _, _ = run(n, rise)
    late = err[-240:]  # the last two hours: the ramp is over
    assert np.sqrt(np.mean(late**2)) < 6.0
    assert np.max(np.abs(err)) < 40.0  # bounded through the ramp (the lining lags by hours)


@pytest.mark.parametrize("lining", ["tnet", "face"])
def test_the_network_kalman_filter_tracks_and_its_std_covers_the_error(lining):
    err, std, kf = run(28, lambda rc: kalman(rc, lining), lining=lining)
    late = err[-240:]
    assert np.sqrt(np.mean(late**2)) < (8.0 if lining == "tnet" else 4.0)
    assert np.mean(np.abs(err[120:]) <= 2.0 * std[120:]) > 0.9  # honest on its own model
    assert kf.at_steady_state.all()  # converged to the precomputed steady-state gain


def test_three_sections_are_the_whole_network_and_the_banded_gain_is_the_dense_one():
    rc = kiln(3, 7.5)
    kf = kalman(rc)
    k_dense, std = dense_network_gain(rc, 30.0, 0.5, kf.q_heat, "tnet")
    np.testing.assert_allclose(kf.dense_gain(), k_dense, rtol=1e-9, atol=1e-12 * np.abs(k_dense).max())
    np.testing.assert_allclose(kf.steady_ti_std, std, rtol=1e-9)


@pytest.mark.slow
def test_with_many_sections_the_banded_gain_matches_the_dense_network_gain():
    rc = kiln(40)
    kf = kalman(rc, band=2)
    k_dense, std = dense_network_gain(rc, 30.0, 0.5, kf.q_heat, "tnet")
    scale = np.abs(k_dense).max()
    assert np.abs(kf.dense_gain() - k_dense).max() < 1e-6 * scale
    np.testing.assert_allclose(kf.steady_ti_std, std, rtol=1e-6)
    # what makes it work: the gain is local (almost all on the own and neighbouring sections)
    own = sum(np.abs(k_dense[3 * i : 3 * i + 3, i]).sum() for i in range(40))
    assert own / np.abs(k_dense).sum() > 0.9


def test_a_section_without_data_is_predicted_its_std_grows_then_it_recovers():
    lost = lambda k: np.array([not (200 <= k < 320) or i != 10 for i in range(28)])
    err, std, kf = run(28, lambda rc: kalman(rc), hours=8.0, valid=lost, lining="tnet")
    steady = std[190, 10]  # row k-1 is step k; no data in steps 200..319
    assert std[318, 10] > 1.5 * steady and np.all(np.diff(std[199:319, 10]) > 0)  # less and less sure
    assert std[318, 11] < 1.1 * std[190, 11]  # the neighbours barely notice
    assert np.abs(err[318, 10]) < 3.0 * std[318, 10]
    assert std[319, 10] < std[318, 10]  # one measurement back: surer at once
    assert kf.at_steady_state[10] and std[-1, 10] == pytest.approx(steady, rel=0.02)  # snapped back


def test_a_section_never_seen_is_estimated_from_its_neighbours():
    measured = np.ones(28, dtype=bool)
    measured[13] = False
    err, std, _ = run(28, lambda rc: kalman(rc, measured=measured), hours=6.0, lining="tnet")
    assert np.all(np.isfinite(std[-1])) and std[-1, 13] > std[-1, 12]
    assert np.abs(err[-1, 13]) < 3.0 * std[-1, 13]


def test_a_sample_time_off_the_nominal_gets_its_own_filter():
    rc = kiln(28)
    kf = kalman(rc)
    n_models = len(kf._models)
    assert n_models == 3  # nominal, and after one and two missed revolutions
    ts = rc.steady_state(heat(28, 0.0), AMB)[1]
    kf.reset(ts, AMB)
    kf.step(ts, AMB, 60.0)  # one missed revolution: precomputed
    assert len(kf._models) == n_models
    kf.step(ts, AMB, 45.0)  # a slower kiln: built once, then cached
    assert len(kf._models) == n_models + 1
    np.testing.assert_allclose(kf.ti_hat, rc.steady_state(heat(28, 0.0), AMB)[0], atol=1e-6)


def test_rise_splits_a_long_gap_into_stable_substeps():
    rc = kiln(28)
    ts = rc.steady_state(heat(28, 0.0), AMB)[1]
    k1, tau = -0.9, 20.0  # fast gains: stable at 30 s, unstable at 600 s (g (2 + dt/tau) > 4)
    one = SectionObservers(rc, k1, 0.0, tau, -0.99, 0.0, 400.0, dt_max=30.0)
    many = SectionObservers(rc, k1, 0.0, tau, -0.99, 0.0, 400.0, dt_max=30.0)
    for o in (one, many):
        o.reset(ts, AMB)
    bumped = ts + 5.0
    one.step(bumped, AMB, 600.0)
    prev = ts
    for j in range(1, 21):  # the same gap as 20 explicit steps on the interpolated inputs
        cur = ts + 5.0 * j / 20
        many.step(cur, AMB, 30.0)
        prev = cur
    assert prev is not None
    np.testing.assert_allclose(one.ti_hat, many.ti_hat, rtol=1e-12)
    assert np.all(np.isfinite(one.ti_hat))
