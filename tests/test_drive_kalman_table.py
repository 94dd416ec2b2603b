"""DriveKalman under sample-time jitter: every dt of a jittering 1 kHz loop (and of an overrun of
up to 64 periods) is served from the table made at construction; nothing is computed in the step,
and the estimate is the exact per-dt filter's. (Its step cost: benchmarks/drive_kalman.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.drive_kalman import DriveKalman

J_EQ, B = 0.232, 3.9e-4


def jittered(n: int, seed: int = 0) -> tuple[list[float], list[float], list[float]]:
    rng = np.random.default_rng(seed)
    dts = (1e-3 * np.clip(1.0 + 0.15 * rng.standard_normal(n), 0.3, 3.0)).tolist()
    return dts, (1.857 + 0.02 * rng.standard_normal(n)).tolist(), (0.9 + 0.1 * rng.standard_normal(n)).tolist()


def no_model_computed(*_):
    raise AssertionError("a model was computed in the step")


def test_a_jittering_period_and_overruns_compute_nothing_in_the_step():
    kf = DriveKalman(J_EQ, B, 1e-3, 0.02, 0.05)
    kf._coefficients = no_model_computed  # type: ignore[method-assign]
    kf.reset(1.857, 0.9)
    dts, w, tm = jittered(20_000)
    dts[5000] = 0.04  # a stall of 40 periods
    for k in range(len(dts)):
        kf.step(w[k], tm[k], dts[k])
    assert kf.at_steady_state and math.isfinite(kf.torque_hat)


@pytest.mark.slow
def test_the_estimate_is_the_exact_per_dt_filters():
    class Exact(DriveKalman):
        def step(self, omega_meas, motor_torque, dt):
            self._use(self._exact(dt))
            self._dt_last = dt
            return super().step(omega_meas, motor_torque, dt)

    fast, ref = DriveKalman(J_EQ, B, 1e-3, 0.02, 0.05), Exact(J_EQ, B, 1e-3, 0.02, 0.05)
    fast.reset(1.857, 0.9)
    ref.reset(1.857, 0.9)
    dts, w, tm = jittered(5000, seed=3)
    worst = max(abs(fast.step(w[k], tm[k], dts[k]) - ref.step(w[k], tm[k], dts[k])) for k in range(len(dts)))
    assert worst < 1e-4  # N m, of a 3 N m full load
    # The std it publishes at the steady state is that of the dt it runs at.
    for _ in range(10):
        fast.step(1.857, 0.9, 2e-3)
    assert fast.torque_std == pytest.approx(DriveKalman(J_EQ, B, 2e-3, 0.02, 0.05).torque_std, rel=1e-3)


def test_a_dt_beyond_the_table_still_gets_its_own_model():
    kf = DriveKalman(J_EQ, B, 1e-3, 0.02, 0.05)
    kf.reset(1.857, 0.9)
    kf.step(1.857, 0.9, 0.5)  # 500 periods: computed (and cached) when it happens
    ref = DriveKalman(J_EQ, B, 0.5, 0.02, 0.05)
    assert kf._k1 == pytest.approx(ref.gain[1], rel=1e-12)
