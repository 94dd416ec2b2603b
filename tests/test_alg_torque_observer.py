"""Load-torque RISE observer against the simulated PMDC drive train's ground truth (1 kHz)."""

from __future__ import annotations

import statistics

import pytest

from kilnd.algorithms.pi import PI, CascadeSpeedController, speed_pi_gains
from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rise import critically_damped_gains
from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from kilnd.algorithms.torque_observer import LoadTorqueObserver
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, MotorParams, lab_kiln_load

DT = 1e-3
OMEGA = 1.9  # rad/s at the motor: ~1.9 kiln rpm through 112/12
STEP_AT = 0.5  # s, burden 30 kg -> 60 kg


def _drive():
    motor = MotorParams()
    kiln = lab_kiln_load(burden_profile=Profile([(0.0, 30.0), (STEP_AT, 60.0)]))
    plant = DrivePlant(motor, kiln, AmplifierParams(mode="current"), omega0=OMEGA)
    kp, ki = speed_pi_gains(plant.j_eq, motor.k_t, 2.0)
    ctl = CascadeSpeedController(PI(kp, ki, -10.0, 10.0), None, motor.k_t, motor.k_e)
    ctl.reset(plant.load_torque / motor.k_t)
    return motor, plant, ctl


def _run(seconds, bandwidth=200.0, k2=1.0, encoder_cpr=None, pll_hz=5.0):
    motor, plant, ctl = _drive()
    k1, tau = critically_damped_gains(bandwidth)
    obs = LoadTorqueObserver(plant.j_eq, k1, k2, tau, b_visc=motor.b)
    obs.reset(plant.omega_m, torque0=0.0)  # knows nothing about the load
    pll = None
    if encoder_cpr is not None:
        pll = EncoderSpeedEstimator(encoder_cpr, pll_hz)
        pll.reset(plant.encoder_count(encoder_cpr), OMEGA)
    hist = []
    for k in range(int(round(seconds / DT))):
        w = plant.omega_m if pll is None else pll.step(plant.encoder_count(encoder_cpr), DT)
        plant.step(DT, ctl.step_speed(OMEGA, w, DT))
        w = plant.omega_m if pll is None else pll.omega
        hist.append(((k + 1) * DT, obs.step(w, plant.motor_torque, DT), plant.load_torque))
    return obs, hist


def _within(hist, t0, t1, rel):
    return all(abs(th - tl) <= rel * abs(tl) for t, th, tl in hist if t0 <= t < t1)


def test_converges_to_true_load_torque_within_30_ms():
    _, hist = _run(0.45)
    assert hist[-1][2] > 0.3  # a real load (N m at the motor shaft), estimate started at 0
    assert not _within(hist, 0.0, 0.01, 0.03)
    assert _within(hist, 0.030, 0.45, 0.03)


def test_tracks_a_load_step():
    _, hist = _run(0.8)
    before = [tl for t, _, tl in hist if t < STEP_AT]
    after = [tl for t, _, tl in hist if t > STEP_AT + 0.05]
    assert after[-1] > 1.5 * before[-1]  # the burden step roughly doubles the load
    assert _within(hist, STEP_AT + 0.030, 0.8, 0.03)


def test_estimate_has_the_sign_of_the_load():
    """The thesis's sign (estimating T_m) would run away here: the estimate must settle on +T_load
    with the speed model error back at zero."""
    obs, hist = _run(0.3)
    assert hist[-1][1] == pytest.approx(hist[-1][2], rel=0.01)
    assert abs(obs.omega_hat - OMEGA) < 1e-3 and abs(obs.e) < 1e-4


def test_with_encoder_speed_estimate():
    """End to end at 1 kHz: 4096-count encoder -> PLL (5 Hz) -> observer (20 rad/s)."""
    _, hist = _run(2.0, bandwidth=20.0, k2=0.0, encoder_cpr=4096)
    err = [th - tl for t, th, tl in hist if 1.0 <= t]
    load = hist[-1][2]
    assert abs(statistics.mean(err)) < 0.01 * load
    assert statistics.pstdev(err) < 0.03 * load


def test_rejects_bad_parameters():
    with pytest.raises(ValueError):
        LoadTorqueObserver(0.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        LoadTorqueObserver(0.2, -1.0, 0.0, 1.0)


def test_a_gap_longer_than_a_stable_step_restarts_from_the_last_estimate():
    """The caller stops stepping while the armature current is lost; the first step after the
    gap spans it. Past the sampled loop's stable step the observer restarts at the new sample,
    keeping its estimate, and settles within its convergence time (lab gains, critically damped
    at 20 rad/s: 0.24 s)."""
    motor, plant, ctl = _drive()
    obs = LoadTorqueObserver(plant.j_eq, 39.0, 0.0, 0.1, b_visc=motor.b)
    assert obs.max_step_s == pytest.approx(0.1 * (2**0.5 - 1.0))  # a dt (2 + dt/tau) = 4
    assert obs.convergence_s == pytest.approx(4.744 / 20.0, rel=1e-3)
    obs.reset(plant.omega_m, plant.load_torque)
    t, last, hist = 0.0, 0.0, []
    while t < 1.2:
        t += DT
        plant.step(DT, ctl.step_speed(OMEGA, plant.omega_m, DT))
        if 0.4 <= t < 0.6 + DT / 2:  # lost, while the burden steps (at 0.5 s)
            continue
        obs.step(plant.omega_m, plant.motor_torque, t - last)
        if abs(t - 0.6 - DT) < DT / 2:
            assert obs.restarted and obs.omega_hat == plant.omega_m
            assert obs.torque_hat == hist[-1][1]  # the estimate from before the gap
        last = t
        hist.append((t, obs.torque_hat, plant.load_torque))
    assert not obs.restarted
    assert hist[-1][2] > 1.5 * hist[0][2]  # the load did step
    assert not _within(hist, 0.6, 0.6 + 0.5 * obs.convergence_s, 0.03)  # it needed that time
    assert _within(hist, 0.6 + obs.convergence_s, 1.2, 0.03)
