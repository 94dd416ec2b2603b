"""DriveKalman step cost under sample-time jitter (a script, not a test; prints figures).

The drive task hands its algorithms the measured period, which jitters around the nominal 1 ms.
This runs `DriveKalman.step` on the lab drive (J_eq 0.232 kg m2, sigma_omega 0.02 rad/s,
q_torque 0.05) for 7 runs of 20 000 steps each with dt = 1 ms x (1 + jitter), jitter none,
uniform +-15 % or normal with a 15 % std (clipped to 0.3 .. 3), and prints the min and median of
the runs' mean step times, the construction time, and how far the torque estimate is from a
filter with the exact steady-state coefficients of every dt (the interpolation's cost).

    .venv/bin/python benchmarks/drive_kalman.py
"""

from __future__ import annotations

import math
import statistics
import sys
import time

import numpy as np

from kilnd.algorithms.drive_kalman import DriveKalman

J_EQ = 0.1590 + 6.38 / (112 / 12) ** 2
B = 3.9323e-4
DT = 1e-3
STEPS = 20_000
RUNS = 7


def jitter(kind: str, rng: np.random.Generator) -> list[float]:
    if kind == "none":
        d = np.zeros(STEPS)
    elif kind == "uniform":
        d = rng.uniform(-1.0, 1.0, STEPS)
    else:
        d = rng.standard_normal(STEPS)
    return (DT * np.clip(1.0 + 0.15 * d, 0.3, 3.0)).tolist()


def inputs(rng: np.random.Generator) -> tuple[list[float], list[float]]:
    return (1.857 + 0.02 * rng.standard_normal(STEPS)).tolist(), (0.9 + 0.1 * rng.standard_normal(STEPS)).tolist()


def mean_step_us(kind: str) -> list[float]:
    out = []
    for run in range(RUNS):
        rng = np.random.default_rng(run)
        dts = jitter(kind, rng)
        w, tm = inputs(rng)
        kf = DriveKalman(J_EQ, B, DT, 0.02, 0.05)
        kf.reset(1.857, 0.9)
        step = kf.step
        t0 = time.perf_counter()
        for k in range(STEPS):
            step(w[k], tm[k], dts[k])
        out.append((time.perf_counter() - t0) / STEPS * 1e6)
    return out


class _ExactPerDt(DriveKalman):
    """The reference: every dt's exact model and steady-state gain (slow; not for a loop)."""

    def step(self, omega_meas: float, motor_torque: float, dt: float) -> float:
        self._use(self._exact(dt))
        self._dt_last = dt
        return super().step(omega_meas, motor_torque, dt)


def interpolation_error() -> tuple[float, float] | None:
    rng = np.random.default_rng(11)
    n = 6000
    dts = (DT * np.clip(1.0 + 0.15 * rng.standard_normal(n), 0.3, 3.0)).tolist()
    w, tm = inputs(rng)
    if not hasattr(DriveKalman, "_exact"):  # an older DriveKalman, without the table
        return None
    fast = DriveKalman(J_EQ, B, DT, 0.02, 0.05)
    ref = _ExactPerDt(J_EQ, B, DT, 0.02, 0.05)
    fast.reset(1.857, 0.9)
    ref.reset(1.857, 0.9)
    d = [abs(fast.step(w[k], tm[k], dts[k]) - ref.step(w[k], tm[k], dts[k])) for k in range(n)]
    return max(d), math.sqrt(sum(x * x for x in d) / n)


def main() -> int:
    t0 = time.perf_counter()
    DriveKalman(J_EQ, B, DT, 0.02, 0.05)
    print(f"DriveKalman construction: {1e3 * (time.perf_counter() - t0):.0f} ms")
    print(f"mean step, {RUNS} runs of {STEPS} steps at 1 kHz (min / median of the runs' means):")
    for kind in ("none", "uniform", "normal"):
        r = mean_step_us(kind)
        label = {"none": "no jitter", "uniform": "uniform +-15 %", "normal": "normal, 15 % std"}[kind]
        print(f"  {label:18s} {min(r):8.2f} / {statistics.median(r):8.2f} us")
    err = interpolation_error()
    if err is not None:
        print(
            f"torque estimate vs the exact per-dt filter (normal 15 % jitter): max {err[0]:.2e}, RMS {err[1]:.2e} N m"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
