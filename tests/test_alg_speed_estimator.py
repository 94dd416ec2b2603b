"""Encoder tracking loop: speed at ~1.9 rad/s from a 1 kHz count that wraps at signed 32 bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, MotorParams, lab_kiln_load

CPR = 4096
DT = 1e-3


def _wrap32(c: int) -> int:
    return ((c + 0x8000_0000) & 0xFFFF_FFFF) - 0x8000_0000


def _track(p0_counts: float, omega_of_t, seconds: float, bandwidth_hz=5.0, unsigned=False):
    """Synthetic encoder: exact angle -> floor -> signed 32-bit count; returns (t, w_true, w_hat,
    raw count-difference speed, angle error in counts)."""
    est = EncoderSpeedEstimator(CPR, bandwidth_hz)
    pos = p0_counts
    count = _wrap32(math.floor(pos))
    est.reset(count)  # speed unknown at start
    rows = []
    prev = count
    for k in range(int(round(seconds / DT))):
        t = (k + 1) * DT
        w = omega_of_t(t)
        pos += 0.5 * (omega_of_t(t - DT) + w) * DT * CPR / (2 * math.pi)
        count = _wrap32(math.floor(pos))
        w_hat = est.step(count & 0xFFFF_FFFF if unsigned else count, DT)
        raw = (_wrap32(count - prev)) / DT * 2 * math.pi / CPR
        prev = count
        err = (est.angle - (pos % CPR) * 2 * math.pi / CPR + math.pi) % (2 * math.pi) - math.pi
        rows.append((t, w, w_hat, raw, err * CPR / (2 * math.pi)))
    return np.array(rows)


def test_constant_speed_through_the_positive_wrap():
    start = 2**31 - 2000  # wraps after ~1.6 s at 1.9 rad/s
    r = _track(start, lambda t: 1.9, 4.0)
    settled = r[r[:, 0] >= 1.0]
    assert np.max(np.abs(settled[:, 2] - 1.9)) < 0.01 * 1.9  # including the wrap instant
    assert np.max(np.abs(settled[:, 4])) < 1.0  # angle within one count


def test_wrap_is_really_crossed():
    est = EncoderSpeedEstimator(CPR, 5.0)
    est.reset(2**31 - 1, omega=1.9)
    est.step(-(2**31), DT)  # one count forward across the wrap
    assert est.position_counts == 2**31
    assert est.omega == pytest.approx(1.9, rel=0.05)


def test_accelerating_reverse_through_the_negative_wrap():
    start = -(2**31) + 3000
    r = _track(start, lambda t: -0.5 - 1.0 * t, 4.0)  # -0.5 -> -4.5 rad/s
    settled = r[r[:, 0] >= 1.5]
    assert np.min(settled[:, 1]) < -3.0
    # under constant acceleration the speed reads the true speed of 2 zeta/wn = 64 ms ago
    lag_s = 2.0 / (2 * math.pi * 5.0)
    assert np.max(np.abs(settled[:, 2] - (settled[:, 1] + 1.0 * lag_s))) < 0.01


def test_unsigned_reading_of_the_register_is_the_same():
    a = _track(2**31 - 500, lambda t: 1.9, 1.0)
    b = _track(2**31 - 500, lambda t: 1.9, 1.0, unsigned=True)
    np.testing.assert_array_equal(a[:, 2], b[:, 2])


def test_much_better_than_a_raw_count_difference():
    r = _track(12345.3, lambda t: 1.9, 3.0)
    settled = r[r[:, 0] >= 1.0]
    raw_rms = np.sqrt(np.mean((settled[:, 3] - 1.9) ** 2))
    pll_rms = np.sqrt(np.mean((settled[:, 2] - 1.9) ** 2))
    assert raw_rms > 0.3 * 1.9  # about one count per sample: the raw difference is useless
    assert pll_rms < 0.02 * raw_rms


def test_on_the_drive_plant_encoder_across_the_wrap():
    motor = MotorParams()
    theta0 = (2**31 - 1500) * 2 * math.pi / CPR
    plant = DrivePlant(motor, lab_kiln_load(), AmplifierParams(mode="current"), omega0=1.9, theta0=theta0)
    i_hold = plant.load_torque / motor.k_t
    est = EncoderSpeedEstimator(CPR, 5.0)
    est.reset(plant.encoder_count(CPR), omega=1.9)
    wrapped = False
    for _ in range(3000):
        plant.step(DT, i_hold)
        c = plant.encoder_count(CPR)
        wrapped |= c < 0
        w = est.step(c, DT)
        assert w == pytest.approx(plant.omega_m, rel=0.02)
    assert wrapped
