"""Kalman filters for T1/q_w and the drive's load torque against the simulated plants' truth.

Scenarios (issue 3 targets, figures reached in the comments; 0.5 degC thermocouple noise on
T2, T3 and T4 unless stated):
  thesis slice (C1 = 0.4, R1 = 4, R2 = 1.5, C2 = 0.8, R3 = 0.1, C3 = 0.2, r_air = 2) from a hot
  steady state at 100 W with the T1 guess 150 K off, then 100 -> 110 -> 95 W steps and a
  +-10 W sine of 120 s;
  lab slice (R1 0.62, C1 10770, R2 0.58, C2 24100, R3 5e-4, C3 7510, r_air 0.22) heated from
  ambient with 800 W, then 600 W at 3 h and 900 W at 6 h, sampled every 10 s;
  lab drive at 1 kHz / 100 Hz in current mode, speed PI, load step 0.5 -> 3 N m (full load).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.drive_kalman import DriveKalman
from kilnd.algorithms.kalman_noise import (
    q_heat_from_change,
    q_rate_from_change,
    q_t1_from_change,
    q_torque_for_bandwidth,
    q_torque_from_change,
    random_walk_density,
)
from kilnd.algorithms.linalg import (
    discretize,
    discretize_foh,
    discretize_noise,
    steady_state_kalman,
)
from kilnd.algorithms.pi import PI, CascadeSpeedController, speed_pi_gains
from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import SliceRC
from kilnd.algorithms.slice_kalman import SliceKalman
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, MotorParams, lab_kiln_load
from sim_hardware.plant.sensors import Thermocouple
from sim_hardware.plant.thermal import ThermalPlant

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
LAB = dict(r1=0.62, c1=10770.0, r2=0.58, c2=24100.0, r3=5e-4, c3=7510.0, r_air=0.22)
AMB = 25.0
NOISE = 0.5


def thesis_q(t: float) -> float:
    if t < 60.0:
        return 100.0
    if t < 120.0:
        return 110.0
    if t < 180.0:
        return 95.0
    return 100.0 + 10.0 * math.sin(2.0 * math.pi * (t - 180.0) / 120.0)


def lab_q(t: float) -> float:
    return 800.0 if t < 3 * 3600.0 else (600.0 if t < 6 * 3600.0 else 900.0)


def run_thermal(rc, q_of_t, dt, t_end, kf, noise=NOISE, hot=False, t1_offset=None, seed=0, valid_of_t=None):
    """Plant + thermocouples + filter; returns t and (steps, N) histories of the T1 and q errors
    and of the filter's stds."""
    plant = ThermalPlant(rc, AMB, AMB)
    if hot:
        t1, t2, t3, _ = rc.steady_state(np.full(rc.n, q_of_t(0.0)), AMB)
        plant.reset(np.stack([t1, t2, t3], axis=1))
    tc = Thermocouple(noise, np.random.default_rng(seed))
    guess = None if t1_offset is None else plant.t1 + t1_offset
    kf.reset(tc.read(plant.t2), tc.read(plant.t3), tc.read(plant.t4), t1_0=guess)
    steps = int(round(t_end / dt))
    out = {k: np.zeros((steps, rc.n)) for k in ("e1", "eq", "s1", "sq")}
    out["e0"] = kf.t1_hat - plant.t1
    for k in range(steps):
        q = q_of_t(k * dt)
        plant.step(dt, q)
        valid = None if valid_of_t is None else valid_of_t((k + 1) * dt)
        t1_hat, q_hat = kf.step(tc.read(plant.t2), tc.read(plant.t3), tc.read(plant.t4), dt, valid=valid)
        out["e1"][k] = t1_hat - plant.t1
        out["eq"][k] = q_hat - q
        out["s1"][k] = kf.t1_std
        out["sq"][k] = kf.q_std
    return np.arange(1, steps + 1) * dt, out


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def thesis_filter(dt=0.1, sigma=NOISE, **kw):
    kw.setdefault("q_heat", 0.5)
    return SliceKalman(SliceRC.from_values([THESIS]), dt, sigma, **kw)


# ------------------------------------------------------------------------------ thesis slice
def test_thesis_slice_hot_start_steps_and_sine_at_100_ms():
    kf = thesis_filter()
    t, h = run_thermal(kf.rc, thesis_q, 0.1, 300.0, kf, hot=True, t1_offset=150.0)
    e1, eq = h["e1"][:, 0], h["eq"][:, 0]
    assert abs(h["e0"][0]) > 100.0  # it really starts wrong
    steady = (t >= 20.0) & (t < 60.0)
    assert np.max(np.abs(e1[steady])) < 5.0  # within 5 degC in <= 20 s (reached: ~1.5 s)
    assert rms(e1[steady]) < 2.0  # reached ~1.0 degC
    assert rms(eq[steady]) < 0.5  # reached ~0.4 W
    # after each 10-15 W step (40-60 K in T1) back within 2 degC RMS 10 s later
    for t0, t1 in ((70.0, 120.0), (130.0, 180.0)):
        seg = (t >= t0) & (t < t1)
        assert rms(e1[seg]) < 2.0 and rms(eq[seg]) < 0.6
    sine = t >= 200.0  # +-10 W sine of 120 s: tracked with a small lag
    assert rms(e1[sine]) < 2.5 and rms(eq[sine]) < 1.0


def test_thesis_slice_without_noise():
    """No measurement noise; the filter is told so (sigma 0.01 degC) and may move fast."""
    kf = thesis_filter(sigma=0.01, q_heat=1000.0)
    t, h = run_thermal(kf.rc, thesis_q, 0.1, 300.0, kf, noise=0.0, hot=True, t1_offset=150.0)
    e1 = h["e1"][:, 0]
    assert np.max(np.abs(e1[t >= 5.0])) < 1.0
    assert rms(e1[t >= 20.0]) < 0.1  # over the steps and the sine; reached ~0.03 degC
    # the model is exact at a constant q: the noise-tuned filter also settles to zero error
    kf = thesis_filter()
    t, h = run_thermal(kf.rc, thesis_q, 0.1, 60.0, kf, noise=0.0, hot=True, t1_offset=150.0)
    assert np.max(np.abs(h["e1"][t >= 40.0, 0])) < 0.01


def test_thesis_slice_at_one_second():
    kf = thesis_filter(dt=1.0, q_heat=0.3)
    t, h = run_thermal(kf.rc, thesis_q, 1.0, 300.0, kf, hot=True, t1_offset=150.0)
    e1 = h["e1"][:, 0]
    steady = (t >= 20.0) & (t < 60.0)
    assert np.max(np.abs(e1[steady])) < 5.0
    assert rms(e1[steady]) < 2.0  # reached ~1.5 degC
    assert rms(e1[(t >= 70.0) & (t < 120.0)]) < 2.5


# ------------------------------------------------------------------------------ lab slice
@pytest.mark.parametrize("dt, rms_max", [(10.0, 5.0)])
def test_lab_slice_heat_up_from_ambient(dt, rms_max):
    kf = SliceKalman(SliceRC.from_values([LAB]), dt, NOISE, q_heat=3.0)
    t, h = run_thermal(kf.rc, lab_q, dt, 9 * 3600.0, kf)
    e1, s1 = h["e1"][:, 0], h["s1"][:, 0]
    late = t >= 1800.0
    assert np.max(np.abs(e1[late])) < 20.0  # within 20 degC in <= 30 min (reached: ~9 min)
    assert rms(e1[late]) < rms_max  # reached ~3.3 degC over 8.5 h of heat-up and two steps
    inside = np.mean(np.abs(e1[late]) < 2.0 * s1[late])  # honest std (reached ~0.94)
    assert 0.85 <= inside <= 0.99


@pytest.mark.slow
def test_reported_std_is_honest_when_the_heat_rate_is_a_random_walk():
    """Truth drawn from the filter's own model: the fraction within 2 std must be near 95 %."""
    q_heat, dt = 2.0, 0.1
    rng = np.random.default_rng(7)
    walk = 100.0 + np.cumsum(rng.standard_normal(12001)) * math.sqrt(q_heat * dt)
    rc = SliceRC.from_values([THESIS] * 3)
    kf = SliceKalman(rc, dt, NOISE, q_heat=q_heat)
    t, h = run_thermal(rc, lambda s: walk[int(round(s / dt))], dt, 1200.0, kf, hot=True, t1_offset=50.0, seed=8)
    late = t >= 30.0
    for e, s in ((h["e1"], h["s1"]), (h["eq"], h["sq"])):
        inside = np.mean(np.abs(e[late]) < 2.0 * s[late])
        assert 0.9 <= inside <= 0.98


def test_other_models_are_selectable_and_track():
    """random_walk (T1 a random walk, q from eq 3 over the step) and integrated_random_walk:
    both work; the heat random walk beats them (figures in kalman.py's docstring)."""
    rc = SliceRC.from_values([THESIS])
    res = {}
    for model, kw in (
        ("heat_random_walk", dict(q_heat=0.5)),
        ("random_walk", dict(q_t1=q_t1_from_change(3.0, 1.0))),
        ("integrated_random_walk", dict(q_rate=q_rate_from_change(2.0, 1.0))),
    ):
        kf = SliceKalman(rc, 0.1, NOISE, model, **kw)
        t, h = run_thermal(rc, thesis_q, 0.1, 120.0, kf, hot=True, t1_offset=150.0)
        seg = (t >= 20.0) & (t < 60.0)
        res[model] = rms(h["e1"][seg]), rms(h["eq"][seg])
        assert res[model][0] < 3.0
    assert res["heat_random_walk"][1] < res["integrated_random_walk"][1] < res["random_walk"][1]
    lab = SliceRC.from_values([LAB])
    kf = SliceKalman(lab, 10.0, NOISE, "integrated_random_walk", q_rate=q_rate_from_change(30.0, 3600.0))
    t, h = run_thermal(lab, lab_q, 10.0, 9 * 3600.0, kf)
    assert rms(h["e1"][t >= 1800.0]) < 5.0


# ------------------------------------------------------------------------------ robustness
def test_invalid_measurements_grow_the_std_and_recover():
    rc = SliceRC.from_values([THESIS] * 3)
    bad = np.array([False, True, False])
    outage = (60.0, 70.0)

    def valid(t):
        return ~bad if outage[0] <= t < outage[1] else None

    kf = SliceKalman(rc, 0.1, NOISE, q_heat=0.5)
    ref = SliceKalman(rc, 0.1, NOISE, q_heat=0.5)
    t, h = run_thermal(rc, thesis_q, 0.1, 120.0, kf, hot=True, valid_of_t=valid)
    _, r = run_thermal(rc, thesis_q, 0.1, 120.0, ref, hot=True)
    s1 = h["s1"][:, 1]
    during = (t > outage[0]) & (t < outage[1])
    assert np.all(np.diff(s1[during]) > 0.0)  # grows every step while blind
    assert s1[during][-1] > 3.0 * kf.steady_t1_std[1]
    assert np.all(np.diff(h["sq"][during, 1]) > 0.0)
    after = t >= outage[1] + 15.0
    assert np.max(np.abs(s1[after] / kf.steady_t1_std[1] - 1.0)) < 0.05  # std recovers
    assert rms(h["e1"][after, 1]) < 2.0  # and so does the estimate
    assert kf.at_steady_state.all()
    # the other slices did not notice (same noise draws: same estimates)
    np.testing.assert_allclose(h["e1"][:, ~bad], r["e1"][:, ~bad], atol=1e-6)


def test_non_finite_samples_are_skipped():
    rc = SliceRC.from_values([THESIS] * 2)
    kf = SliceKalman(rc, 0.1, NOISE, q_heat=0.5)
    t1, t2, t3, t4 = rc.steady_state(np.full(2, 100.0), AMB)
    kf.reset(t2, t3, t4)
    for _ in range(300):
        kf.step(t2, t3, t4, 0.1)
    before = kf.t1_std.copy()
    for bad in ((np.array([np.nan, t2[1]]), t3, t4), (t2, t3, np.array([t4[0], np.inf]))):
        kf.step(*bad, 0.1)
    assert np.all(kf.t1_std > before) and np.all(np.isfinite(kf.t1_hat))
    for _ in range(300):
        kf.step(t2, t3, t4, 0.1)
    np.testing.assert_allclose(kf.t1_hat, t1, atol=0.05)


def test_masked_reset_and_vectorised_slices():
    rows = [THESIS, dict(THESIS, r1=2.0, c2=1.5), dict(THESIS, c1=1.0, r2=3.0, r_air=1.0)]
    rc = SliceRC.from_values(rows)
    q = np.array([100.0, 60.0, 150.0])
    kf = SliceKalman(rc, 0.1, NOISE, q_heat=np.array([0.5, 1.0, 2.0]))
    t, h = run_thermal(rc, lambda _: q, 0.1, 60.0, kf, noise=0.0, hot=True, t1_offset=100.0)
    for i, row in enumerate(rows):
        one = SliceKalman(SliceRC.from_values([row]), 0.1, NOISE, q_heat=[0.5, 1.0, 2.0][i])
        _, g = run_thermal(one.rc, lambda _: q[i : i + 1], 0.1, 60.0, one, noise=0.0, hot=True, t1_offset=100.0)
        np.testing.assert_allclose(h["e1"][:, i], g["e1"][:, 0], atol=1e-8)
    t1, t2, t3, t4 = rc.steady_state(q, AMB)
    keep = kf.t1_hat.copy()
    mask = np.array([False, True, False])
    kf.reset(t2, t3, t4, t1_0=np.full(3, -999.0), mask=mask)
    assert kf.t1_hat[1] == -999.0 and kf.t1_std[1] == 300.0
    np.testing.assert_array_equal(kf.t1_hat[~mask], keep[~mask])
    for _ in range(300):
        kf.step(t2, t3, t4, 0.1)
    np.testing.assert_allclose(kf.t1_hat, t1, atol=0.01)
    np.testing.assert_allclose(kf.q_hat, q, atol=0.01)


def test_off_nominal_dt_uses_a_model_for_that_dt():
    rc = SliceRC.from_values([LAB] * 2)
    t1, t2, t3, t4 = rc.steady_state(np.full(2, 700.0), AMB)
    kf = SliceKalman(rc, 10.0, NOISE, q_heat=3.0)
    ref = SliceKalman(rc, 1.0, NOISE, q_heat=3.0)  # what a 1 s filter settles at
    kf.reset(t2, t3, t4)
    for _ in range(50):
        kf.step(t2, t3, t4, 10.0 * (1.0 + 0.08 * (-1) ** _))  # +-8 % jitter: nominal model
    assert len(kf._models) == 1
    for _ in range(3000):
        kf.step(t2, t3, t4, 1.0)  # the loop now runs at 1 s: the 10 s model would be wrong
    np.testing.assert_allclose(kf.t1_hat, t1, atol=0.05)
    np.testing.assert_allclose(kf.t1_std, ref.steady_t1_std, rtol=0.01)  # 2 % dt grid
    assert not np.allclose(kf.steady_t1_std, ref.steady_t1_std, rtol=0.1)


def test_slices_stay_on_the_steady_state_unless_their_measurements_are_lost():
    """The cheap path (steady-state gain, no covariance) is kept by every slice with good data;
    a slice whose measurements are lost leaves it alone (its step costs are benchmarked in
    benchmarks/, not timed here)."""
    rc = SliceRC.from_values([dict(LAB, r1=0.62 * (1 + 0.05 * i)) for i in range(10)])
    kf = SliceKalman(rc, 1.0, NOISE, q_heat=3.0)  # starts on the steady-state covariance
    t1, t2, t3, t4 = rc.steady_state(np.full(10, 700.0), AMB)
    for _ in range(100):
        kf.step(t2, t3, t4, 1.0)
    assert kf.at_steady_state.all()
    for _ in range(5):
        kf.step(t2, t3, t4, 1.0, np.arange(10) != 3)
    assert list(np.flatnonzero(~kf.at_steady_state)) == [3]


def test_steady_path_is_the_matrix_filter_of_eqs_3_to_5():
    """Heat-random-walk model written out from eqs 3-5 (x = [T1, T2, T3, q], T4 linear over the
    step) and filtered with linalg's steady gain: the filter's fast path gives the same."""
    p = THESIS
    g1, g2, g3 = 1 / p["r1"], 1 / p["r2"], 1 / p["r3"]
    c1, c2, c3 = p["c1"], p["c2"], p["c3"]
    ac = np.array(
        [
            [-g1 / c1, g1 / c1, 0.0, 1.0 / c1],
            [g1 / c2, -(g1 + g2) / c2, g2 / c2, 0.0],
            [0.0, g2 / c3, -(g2 + g3) / c3, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )
    bc = np.array([[0.0], [0.0], [g3 / c3], [0.0]])
    dt, q_heat, sig = 0.1, 0.5, NOISE
    f, g0, g1_ = discretize_foh(ac, bc, dt)
    qd = discretize_noise(ac, np.diag([0.0, 0.0, 0.0, q_heat]), dt)
    qd += sig**2 * (g0 @ g0.T + g1_ @ g1_.T)
    h = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    k, _, pf = steady_state_kalman(f, h, qd, sig**2 * np.eye(2))
    kf = SliceKalman(SliceRC.from_values([p]), dt, sig, q_heat=q_heat)  # x = 0, on the steady P
    np.testing.assert_allclose(kf.gain[0], k, rtol=1e-9, atol=1e-12)
    rng = np.random.default_rng(4)
    x, u_prev = np.zeros(4), 0.0
    for _ in range(100):
        y = 300.0 + 10.0 * rng.standard_normal(2)
        u = 250.0 + rng.standard_normal()
        xp = f @ x + g0[:, 0] * u_prev + g1_[:, 0] * u
        x = xp + k @ (y - h @ xp)
        u_prev = u
        t1_hat, q_hat = kf.step(y[:1], y[1:], np.array([u]), dt)
        np.testing.assert_allclose([t1_hat[0], q_hat[0]], [x[0], x[3]], rtol=1e-12, atol=1e-9)
    assert kf.at_steady_state.all()
    np.testing.assert_allclose([kf.t1_std[0], kf.q_std[0]], np.sqrt([pf[0, 0], pf[3, 3]]), rtol=1e-9)


def test_constructor_checks():
    rc = SliceRC.from_values([THESIS])
    with pytest.raises(ValueError, match="q_heat"):
        SliceKalman(rc, 0.1, NOISE)
    with pytest.raises(ValueError, match="q_t1"):
        SliceKalman(rc, 0.1, NOISE, "random_walk")
    with pytest.raises(ValueError):
        SliceKalman(rc, 0.1, 0.0, q_heat=1.0)
    with pytest.raises(ValueError):
        SliceKalman(rc, 0.1, NOISE, "kalman", q_heat=1.0)


# ------------------------------------------------------------------------------ tuning helpers
def test_noise_helpers():
    assert random_walk_density(60.0, 3600.0) == pytest.approx(1.0)
    assert q_heat_from_change(20.0, 1.0) == 400.0
    assert q_t1_from_change(np.array([6.0, 60.0]), 36.0).tolist() == [1.0, 100.0]
    assert q_rate_from_change(10.0, 10.0) == pytest.approx(3 * 100 / 1000)
    assert q_torque_from_change(0.5) == 0.25
    # a random walk of the density drifts by the stated change (one std) over the horizon
    rng = np.random.default_rng(3)
    q = q_heat_from_change(100.0, 600.0)
    drift = np.sum(rng.standard_normal((4000, 60)) * math.sqrt(q * 10.0), axis=1)
    assert np.std(drift) == pytest.approx(100.0, rel=0.05)
    with pytest.raises(ValueError):
        random_walk_density(1.0, 0.0)
    for dt in (1e-3, 1e-2):
        for bw in (20.0, 80.0):
            q = q_torque_for_bandwidth(bw, 0.232, 0.019, dt)
            assert DriveKalman(0.232, 0.0, dt, 0.019, q).bandwidth_rad_s == pytest.approx(bw, rel=0.03)


# ------------------------------------------------------------------------------ drive
OMEGA = 1.9  # rad/s at the motor
FULL_LOAD = 3.0  # N m at the motor (lab kiln)
STEP_AT = 0.5


def run_drive(dt, noise, q_torque, t_end=1.5, seed=1, nan_at=None):
    """Closed speed loop on the lab drive; burden 30 kg -> 193 kg at STEP_AT (0.5 -> 3 N m).
    Returns t, estimate error (N m), the true load and the filter."""
    motor = MotorParams()
    kiln = lab_kiln_load(burden_profile=Profile([(0.0, 30.0), (STEP_AT, 193.0)]))
    plant = DrivePlant(motor, kiln, AmplifierParams(mode="current"), omega0=OMEGA)
    kp, ki = speed_pi_gains(plant.j_eq, motor.k_t, 2.0)
    ctl = CascadeSpeedController(PI(kp, ki, -10.0, 10.0), None, motor.k_t, motor.k_e)
    ctl.reset(plant.load_torque / motor.k_t)
    sigma = max(noise * OMEGA, 1e-3)
    kf = DriveKalman(plant.j_eq, motor.b, dt, sigma, q_torque)
    kf.reset(plant.omega_m, torque0=0.0)
    rng = np.random.default_rng(seed)
    n = int(round(t_end / dt))
    err, load, std = np.zeros(n), np.zeros(n), np.zeros(n)
    w = plant.omega_m
    for k in range(n):
        plant.step(dt, ctl.step_speed(OMEGA, w, dt))
        w = plant.omega_m + noise * OMEGA * float(rng.standard_normal())
        meas = math.nan if nan_at is not None and nan_at[0] <= k * dt < nan_at[1] else w
        err[k] = kf.step(meas, plant.motor_torque, dt) - plant.load_torque
        load[k] = plant.load_torque
        std[k] = kf.torque_std
    return np.arange(1, n + 1) * dt, err, load, std, kf


def _settling(t, err, tol):
    after = t > STEP_AT
    bad = np.abs(err[after]) > tol
    return float(t[after][np.flatnonzero(bad)[-1]] - STEP_AT) if bad.any() else 0.0


@pytest.mark.parametrize("dt, bandwidth", [(1e-3, 300.0), (1e-2, 200.0)])
def test_drive_without_noise_settles_after_a_load_step(dt, bandwidth):
    q = q_torque_for_bandwidth(bandwidth, 0.232, 1e-3, dt)
    t, err, load, _, _ = run_drive(dt, 0.0, q)
    assert load[-1] > 0.95 * FULL_LOAD and load[int(0.4 / dt)] < 0.2 * FULL_LOAD
    assert np.max(np.abs(err[(t > STEP_AT) & (t < STEP_AT + 0.03)])) > 0.1  # the step is seen
    assert 0.002 < _settling(t, err, 0.01 * FULL_LOAD) <= 0.030  # reached 21 ms / 20 ms


@pytest.mark.parametrize("dt, bandwidth", [(1e-3, 40.0), (1e-2, 20.0)])
def test_drive_with_one_percent_speed_noise(dt, bandwidth):
    q = q_torque_for_bandwidth(bandwidth, 0.232, 0.01 * OMEGA, dt)
    t, err, _, std, kf = run_drive(dt, 0.01, q, t_end=3.0)
    late = t > STEP_AT + 0.3
    assert rms(err[late]) < 0.02 * FULL_LOAD  # reached 0.7 % (1 kHz), 0.6 % (100 Hz)
    assert abs(np.mean(err[late])) < 0.005 * FULL_LOAD
    assert np.mean(np.abs(err[late]) < 2.0 * std[late]) > 0.9


def test_drive_step_is_the_steady_state_filter():
    """The float step equals the matrix filter built from linalg (zero-order hold on the new
    motor-torque sample)."""
    j, b, dt, sigma, q = 0.232, 0.01, 1e-3, 0.019, 0.05
    ac = np.array([[-b / j, -1.0 / j], [0.0, 0.0]])
    f, g = discretize(ac, np.array([[1.0 / j], [0.0]]), dt)
    qd = discretize_noise(ac, np.diag([0.0, q]), dt)
    k, _, p = steady_state_kalman(f, np.array([[1.0, 0.0]]), qd, np.array([[sigma**2]]))
    kf = DriveKalman(j, b, dt, sigma, q)
    kf.reset(1.9, 0.7)
    x = np.array([1.9, 0.7])
    rng = np.random.default_rng(5)
    for _ in range(200):
        w, tm = 1.9 + 0.05 * rng.standard_normal(), 1.0 + rng.standard_normal()
        xp = f @ x + g[:, 0] * tm
        x = xp + k[:, 0] * (w - xp[0])
        assert kf.step(w, tm, dt) == pytest.approx(x[1], abs=1e-12)
    assert kf.omega_hat == pytest.approx(x[0], abs=1e-12)
    assert kf.torque_std == pytest.approx(math.sqrt(p[1, 1]), rel=1e-12)


def test_drive_std_is_honest_for_a_random_walk_load():
    """Truth from the filter's own model (load a random walk of density q, 20 substeps per
    sample, motor torque held at the new sample): the error's std matches torque_std."""
    j, dt, sigma = 0.232, 1e-3, 0.019
    q = q_torque_for_bandwidth(40.0, j, sigma, dt)
    kf = DriveKalman(j, 0.0, dt, sigma, q)
    rng = np.random.default_rng(11)
    n, sub = 20000, 20
    h = dt / sub
    steps = (rng.standard_normal((n, sub)) * math.sqrt(q * h)).tolist()
    noise = (rng.standard_normal(n) * sigma).tolist()
    w, load = 1.9, 1.0
    kf.reset(w, load)
    err = np.zeros(n)
    for k in range(n):
        tm = 1.0 + 0.5 * math.sin(k * dt)
        for dl in steps[k]:
            w += h * (tm - load - 0.5 * dl) / j  # load mid-substep
            load += dl
        err[k] = kf.step(w + noise[k], tm, dt) - load
    err = err[1000:]
    assert np.std(err) == pytest.approx(kf.torque_std, rel=0.1)
    assert abs(np.mean(err)) < 0.2 * kf.torque_std
    assert 0.92 <= np.mean(np.abs(err) < 2.0 * kf.torque_std) <= 0.98


def test_drive_skips_missing_speed_samples():
    q = q_torque_for_bandwidth(40.0, 0.232, 0.019, 1e-3)
    t, err, _, std, kf = run_drive(1e-3, 0.01, q, t_end=2.0, nan_at=(1.0, 1.05))
    blind = (t > 1.001) & (t < 1.05)
    assert np.all(np.diff(std[blind]) > 0.0) and np.all(np.isfinite(err))
    assert std[t > 1.6].max() == pytest.approx(kf.torque_std) and kf.at_steady_state
    assert rms(err[t > 1.3]) < 0.02 * FULL_LOAD


def test_drive_time_varying_start_and_dt_rule():
    j = 0.232
    q = q_torque_for_bandwidth(20.0, j, 0.019, 1e-3)
    kf = DriveKalman(j, 0.0, 1e-3, 0.019, q)
    kf.reset(0.0, torque0=0.0, torque_std0=5.0)
    assert not kf.at_steady_state and kf.torque_std == 5.0
    w, load = 0.0, 2.0  # constant load, motor torque 2.5 N m: w' = 0.5 / J
    for _ in range(100):
        w += 1e-3 * 0.5 / j
        kf.step(w, 2.5, 1e-3)
    assert abs(kf.torque_hat - load) < 0.05  # 100 ms; steady gain at 20 rad/s needs ~300 ms
    ref = DriveKalman(j, 0.0, 1e-2, 0.019, q)
    for _ in range(2000):
        w += 1e-2 * 0.5 / j
        kf.step(w, 2.5, 1e-2)  # 10x the nominal dt: the filter uses a 10 ms model
    assert kf.torque_std == pytest.approx(ref.torque_std, rel=0.01)  # 2 % dt grid
    assert abs(kf.torque_hat - load) < 0.01  # model dt within 1 % of 10 ms: ~0.003 N m
    with pytest.raises(ValueError):
        DriveKalman(j, 0.0, 1e-3, 0.0, q)


def test_steady_step_formulations_agree():
    # The steady-state step is formulated three ways: one shared model by matrix products, per
    # slice as structure of arrays (from 64 slices), per slice as batched small products. On one
    # set of slices all three give the same estimates.
    n = 100
    rc = SliceRC.from_values([dict(LAB, r1=0.62 * (1 + 0.01 * (i % 7))) for i in range(n)])
    rng = np.random.default_rng(11)
    t1, t2, t3, t4 = rc.steady_state(np.full(n, 700.0), AMB)
    soa = SliceKalman(rc, 1.0, NOISE, q_heat=3.0)  # per-slice models, n >= 64
    small = [
        SliceKalman(SliceRC.from_values([dict(LAB, r1=0.62 * (1 + 0.01 * (i % 7)))]), 1.0, NOISE, q_heat=3.0)
        for i in range(n)
    ]
    same = SliceRC.from_values([LAB] * n)
    shared = SliceKalman(same, 1.0, NOISE, q_heat=3.0)
    batched_same = SliceKalman(same, 1.0, NOISE, q_heat=3.0)
    assert soa._cur.shared is None and shared._cur.shared is not None
    batched_same._cur.shared = None  # the same slices through the per-slice path
    for _ in range(30):
        y2 = t2 + NOISE * rng.standard_normal(n)
        y3 = t3 + NOISE * rng.standard_normal(n)
        y4 = t4 + NOISE * rng.standard_normal(n)
        a = [v.copy() for v in soa.step(y2, y3, y4, 1.0)]
        steps = [
            [v.copy() for v in f.step(y2[i : i + 1], y3[i : i + 1], y4[i : i + 1], 1.0)] for i, f in enumerate(small)
        ]
        b = [np.concatenate([r[j] for r in steps]) for j in (0, 1)]
        c = [v.copy() for v in shared.step(y2, y3, y4, 1.0)]
        d = [v.copy() for v in batched_same.step(y2, y3, y4, 1.0)]
        for j in (0, 1):
            np.testing.assert_allclose(a[j], b[j], rtol=1e-11, atol=1e-9)
            np.testing.assert_allclose(c[j], d[j], rtol=1e-11, atol=1e-9)
    assert soa.at_steady_state.all() and shared.at_steady_state.all()
