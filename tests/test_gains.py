"""The gain maths (kilnd.algorithms.gains, noise_fit): the sampled T1 observer's model is the
code's, its noise gain and expected error are what a simulation measures, the derived defaults
are stable and quiet, check-config holds configs to the noise-gain limit, and the measurements
recover a known noise and process density."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from kilnd.algorithms.drive_kalman import DriveKalman
from kilnd.algorithms.gains import (
    NOISE_GAIN_MAX,
    OutputFilter,
    default_q_gains,
    default_t1_gains,
    default_torque_gains,
    gains_at,
    heat_responses,
    t1_expected_error,
    t1_noise_gain,
    t1_response,
    t1_stable,
    t1_state_space,
)
from kilnd.algorithms.noise_fit import fit_random_walk_density, white_noise_std
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.thermal_observer import T1Observer
from kilnd.config import DEFAULT_CONFIG, ConfigError, parse_config
from kilnd.operator.tunables import tunables
from sim_hardware.plant.thermal import ThermalPlant

LAB = dict(r1=0.6186256, r2=0.5785722, r3=4.958916e-4, c1=10768.50, c2=24135.98, c3=7513.241, r_air=0.2184139)
THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)


def rc_of(values: dict, n: int = 1) -> SliceRC:
    return SliceRC.from_values([values] * n)


@pytest.mark.parametrize("values,dt", [(LAB, 1.0), (LAB, 10.0), (THESIS, 0.1), (THESIS, 1.0)])
def test_the_state_space_model_is_the_observers_step(values, dt):
    rc = rc_of(values)
    g = default_t1_gains(rc.r1 * rc.c2, dt)
    obs, filt = T1Observer(rc, g.k1, 0.0, g.tau), OutputFilter(g.filter_rad_s)
    obs.reset(0.0, 0.0, 0.0)
    filt.reset(0.0)
    a, b, c, d = t1_state_space(rc, dt, g.k1, g.tau, g.filter_rad_s)
    x = np.zeros(6)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        y = rng.normal(size=2)
        got = filt.step(obs.step(y[:1], y[1:], dt), dt)[0]
        assert got == pytest.approx((c[0] @ x + d[0] @ y)[0], abs=1e-9)
        x = a[0] @ x + b[0] @ y
    # and the closed-form responses are the state space's
    w = np.geomspace(1e-6, 0.99 * math.pi / dt, 40)
    h2, h3 = t1_response(rc, dt, g.k1, g.tau, g.filter_rad_s, w)
    z = np.exp(1j * w * dt)
    h = np.array([(c[0] @ np.linalg.solve(zk * np.eye(6) - a[0], b[0]) + d[0])[0] for zk in z])
    np.testing.assert_allclose(h2, h[:, 0][None, :], rtol=1e-8)
    np.testing.assert_allclose(h3, h[:, 1][None, :], rtol=1e-8)


@pytest.mark.slow
def test_the_noise_gain_is_the_simulated_one():
    rc = rc_of(LAB)
    g = default_t1_gains(rc.r1 * rc.c2, 1.0)
    obs, filt = T1Observer(rc, g.k1, 0.0, g.tau), OutputFilter(g.filter_rad_s)
    obs.reset(0.0, 0.0, 0.0)
    filt.reset(0.0)
    rng = np.random.default_rng(1)
    out = np.array([filt.step(obs.step(rng.normal(size=1), rng.normal(size=1), 1.0), 1.0)[0] for _ in range(60_000)])
    measured = np.std(out[5000:])
    assert measured == pytest.approx(float(t1_noise_gain(rc, 1.0, g.k1, g.tau, g.filter_rad_s)[0]), rel=0.05)
    # The old generic defaults on this slice: the high-frequency gain R1 C2 (k1 + 1) is 14 931;
    # their loop runs near the sampling limit (w dt = 0.5), so the RMS gain is more, ~27 000.
    obs = T1Observer(rc, 0.0, 0.0, 4.0)
    obs.reset(0.0, 0.0, 0.0)
    out = np.array([obs.step(rng.normal(size=1), rng.normal(size=1), 1.0)[0] for _ in range(40_000)])
    assert np.std(out[1000:]) == pytest.approx(float(t1_noise_gain(rc, 1.0, 0.0, 4.0)[0]), rel=0.05)
    assert 25_000 < t1_noise_gain(rc, 1.0, 0.0, 4.0)[0] < 29_000


@pytest.mark.slow
def test_the_expected_error_is_what_a_simulation_measures():
    """A lab slice under a random-walk heat input (the criterion's own model, q 10 W^2/s) and
    0.5 degC noise, 24 h: the criterion within 15 % of the simulated RMS for a grid of gains."""
    dt, n, q_heat, sigma = 1.0, 24 * 3600, 10.0, 0.5
    rc1 = rc_of(LAB)
    rng = np.random.default_rng(3)
    q = 800.0 + np.cumsum(rng.normal(0.0, math.sqrt(q_heat * dt), n))
    t1, t2, t3, _ = rc1.steady_state(q[:1], 25.0)
    plant = ThermalPlant(rc1, 25.0, np.stack([t1, t2, t3], axis=1))
    truth = np.empty((n, 3))
    for k in range(n):
        plant.step(dt, q[k : k + 1])
        truth[k] = plant.t1[0], plant.t2[0], plant.t3[0]
    y = truth[:, 1:] + rng.normal(0.0, sigma, (n, 2))
    s = float(rc1.r1[0] * rc1.c2[0])
    cands = [(z, ws, m) for z in (0.5, 1.0) for ws in (10.0, 20.0, 40.0, 80.0) for m in (0.0, 4.0)]
    k1 = np.array([gains_at(ws / s, z)[0] for z, ws, _ in cands])
    tau = np.array([gains_at(ws / s, z)[1] for z, ws, _ in cands])
    wf = np.array([m * ws / s for _, ws, m in cands])
    rc = rc_of(LAB, len(cands))
    expected, _, _ = t1_expected_error(rc, dt, k1, tau, wf, sigma, sigma, q_heat)
    obs, filt = T1Observer(rc, k1, 0.0, tau), OutputFilter(wf)
    obs.reset(np.full(len(cands), truth[0, 0]), np.full(len(cands), truth[0, 1]), np.full(len(cands), truth[0, 2]))
    filt.reset(truth[0, 0])
    ones = np.ones(len(cands))
    sq = np.zeros(len(cands))
    for k in range(n):
        out = filt.step(obs.step(y[k, 0] * ones, y[k, 1] * ones, dt), dt)
        if k >= 7200:
            sq += (out - truth[k, 0]) ** 2
    simulated = np.sqrt(sq / (n - 7200))
    np.testing.assert_allclose(expected, simulated, rtol=0.15)


@pytest.mark.parametrize("r1c2", [3.2, 60.0, 900.0, 15000.0, 1e5])
@pytest.mark.parametrize("dt", [0.1, 1.0, 10.0])
def test_derived_defaults_are_stable_and_within_the_noise_limit(r1c2, dt):
    values = dict(LAB, r1=r1c2 / LAB["c2"])
    rc = rc_of(values)
    g = default_t1_gains(rc.r1 * rc.c2, dt)
    assert bool(t1_stable(rc, dt, g.k1, g.tau)[0])
    assert t1_noise_gain(rc, dt, g.k1, g.tau, g.filter_rad_s)[0] <= 0.8 * NOISE_GAIN_MAX
    q = default_q_gains(g, dt)
    assert bool(t1_stable(rc, dt, q.k1, q.tau)[0])


def test_the_documented_default_gains():
    lab = default_t1_gains([14931.0], 1.0)
    assert (lab.k1[0], lab.tau[0], lab.filter_rad_s[0]) == pytest.approx((-0.99631, 531.2, 0.01054), rel=1e-3)
    thesis = default_t1_gains([3.2], 0.1)
    assert (thesis.k1[0], thesis.tau[0], thesis.filter_rad_s[0]) == pytest.approx((0.25, 1.568, 0.0), abs=1e-3)
    assert default_torque_gains(1e-3, 10.0) == pytest.approx((14.708, 0.2546), rel=1e-3)
    assert default_torque_gains(1e-2, 4.0) == pytest.approx((5.283, 0.6366), rel=1e-3)


# ---------------------------------------------------------------------------------------------
def lab() -> dict:
    return tomllib.loads(DEFAULT_CONFIG.read_text())


def test_check_config_refuses_a_noisy_t1_observer_unless_told():
    data = lab()
    data["thermal"]["t1_observer"] = {"k1": 0.0, "tau_s": 4.0}  # the old generic defaults
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    (msg,) = exc.value.errors
    assert msg.startswith("thermal.t1_observer: T1 hat would carry 2.706e+04 x the thermocouple noise (10 slices")
    assert "leave t1_observer out for the per-slice default (slice 1: k1 = -0.99631" in msg
    assert "thermal.accept_high_noise_gain = true" in msg
    data["thermal"]["accept_high_noise_gain"] = True
    assert parse_config(data).thermal.accept_high_noise_gain
    # The Kalman filter has no such gain: the same table is accepted beside it.
    data = lab()
    data["thermal"].update(method="kalman", t1_observer={"k1": 0.0, "tau_s": 4.0})
    parse_config(data)


def test_per_slice_gains_are_checked_per_slice():
    data = lab()
    k1 = [-0.99631] * 10
    k1[6] = 0.5  # slice 7: noisy, and unstable at 1.5 s with tau 0.5 s
    data["thermal"]["t1_observer"] = {"k1": k1, "tau_s": [531.0] * 6 + [0.5] + [531.0] * 3}
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    (msg,) = exc.value.errors
    assert msg.startswith("thermal.t1_observer (slice 7): unstable at dt = 1.5 s")
    data["thermal"]["t1_observer"] = {"k1": [-0.99631] * 3}
    with pytest.raises(ConfigError, match=r"t1_observer.k1: 3 values for 10 slices"):
        parse_config(data)


def test_the_tunable_k1_is_checked_against_every_slices_tau():
    cfg = parse_config(lab())
    check = tunables(cfg)["thermal.t1_observer.k1"].check
    assert check(-0.99) is None
    assert "unstable" in (check(5.0) or "")


# ---------------------------------------------------------------------------------------------
def test_the_drive_kalman_response_is_its_step():
    kf = DriveKalman(0.232, 3.9e-4, 1e-3, 0.02, 0.05)
    kf.reset(0.0, 0.0)
    w0, dt, n = 2 * math.pi * 2.0, 1e-3, 5000
    out = [kf.step(1e-3 * math.sin(w0 * (k + 1) * dt), 0.1 * math.sin(w0 * (k + 1) * dt + 0.3), dt) for k in range(n)]
    h_w, h_m = kf.response(np.array([w0]))
    t = (np.arange(n) + 1) * dt
    pred = np.imag((h_w[0] * 1e-3 + h_m[0] * 0.1 * np.exp(0.3j)) * np.exp(1j * w0 * t))
    np.testing.assert_allclose(np.array(out)[t > 1.0], pred[t > 1.0], atol=1e-10)


def test_white_noise_is_measured_through_a_slow_signal():
    rng = np.random.default_rng(4)
    t = np.arange(20_000.0)
    y = 500.0 + 50.0 * np.sin(t / 3000.0) + rng.normal(0.0, 0.37, t.size)
    y[::97] = np.nan  # gaps are skipped
    assert white_noise_std(y) == pytest.approx(0.37, rel=0.03)


@pytest.mark.slow
def test_a_random_walk_heat_rate_is_recovered_from_the_temperatures():
    """The lab slice driven by a random-walk heat rate (q 10 W^2/s) for 24 h: the Whittle fit of
    T1, T2, T3 (a validation thermocouple recorded) gives q within 30 %."""
    dt, n, q_true = 1.0, 24 * 3600, 10.0
    rc1 = rc_of(LAB)
    rng = np.random.default_rng(3)
    heat = 800.0 + np.cumsum(rng.normal(0.0, math.sqrt(q_true * dt), n))
    t1, t2, t3, _ = rc1.steady_state(heat[:1], 25.0)
    plant = ThermalPlant(rc1, 25.0, np.stack([t1, t2, t3], axis=1))
    ys = np.empty((n, 3))
    for k in range(n):
        plant.step(dt, heat[k : k + 1])
        ys[k] = plant.t1[0], plant.t2[0], plant.t3[0]
    ys += rng.normal(0.0, 0.5, ys.shape)
    q = fit_random_walk_density(ys, dt, lambda w: heat_responses(rc1, w)[0], [0.5, 0.5, 0.5])
    assert q == pytest.approx(q_true, rel=0.3)


@pytest.mark.slow
def test_the_heat_rate_observer_is_fed_the_filtered_t1_hat():
    """The lab slice at constant heat, hot start, 4 h at 1 s: q hat fed the filtered T1 hat (as
    RiseSlices feeds it) is an order of magnitude quieter than fed the observer's raw output."""
    from kilnd.algorithms.thermal_observer import HeatRateObserver

    dt, n, q0 = 1.0, 4 * 3600, 537.0
    rc1 = rc_of(LAB)
    rc2 = rc_of(LAB, 2)
    t1, t2, t3, _ = rc1.steady_state(np.array([q0]), 25.0)
    plant = ThermalPlant(rc1, 25.0, np.stack([t1, t2, t3], axis=1))
    g = default_t1_gains(rc1.r1 * rc1.c2, dt)
    q = default_q_gains(g, dt)
    obs, filt = T1Observer(rc1, g.k1, 0.0, g.tau), OutputFilter(g.filter_rad_s)
    qobs = HeatRateObserver(rc2, np.repeat(q.k1, 2), 0.0, np.repeat(q.tau, 2))
    rng = np.random.default_rng(1)
    y2, y3 = plant.t2 + rng.normal(0.0, 0.5, 1), plant.t3 + rng.normal(0.0, 0.5, 1)
    obs.reset(y2 + rc1.r1 * (y2 - y3) / rc1.r2, y2)
    filt.reset(obs.t1_hat)
    qobs.reset(np.repeat((y2 - y3) / rc1.r2, 2), np.repeat(filt.y, 2))
    sq = np.zeros(2)
    for k in range(n):
        plant.step(dt, np.array([q0]))
        y2, y3 = plant.t2 + rng.normal(0.0, 0.5, 1), plant.t3 + rng.normal(0.0, 0.5, 1)
        raw = obs.step(y2, y3, dt).copy()
        smooth = filt.step(raw, dt)
        q_hat = qobs.step(np.array([smooth[0], raw[0]]), np.repeat(y2, 2), dt)
        if k >= 1800:
            sq += (q_hat - q0) ** 2
    filtered, unfiltered = np.sqrt(sq / (n - 1800))
    assert filtered < 40.0 and unfiltered > 10.0 * filtered
