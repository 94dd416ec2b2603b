"""Simulated recordings of kiln slices with a chosen wall-heat profile and thermocouple noise, in
kilnd's recording format (kilnd.tools.csv_format.Recording): the ground-truth plant of
plant/thermal.py stepped exactly, for studying and testing observer gains (`kilnd tune`).

Columns per slice n: thermal/slice/n/t2, t3, t4 (measured: truth + white noise of sigma_c),
optionally thermal/slice/n/t1 (a validation thermocouple, same noise), and the ground truth
sim/thermal/slice/n/t1 and sim/thermal/slice/n/q.
"""

from __future__ import annotations

import numpy as np

from kilnd.algorithms.rc_model import SliceRC
from kilnd.signals.names import slice_key, truth
from kilnd.tools.csv_format import Recording
from sim_hardware.plant.thermal import ThermalPlant

__all__ = ["slice_recording", "staircase_heat"]


def staircase_heat(
    hours: float,
    dt: float,
    seed: int,
    q0: float = 800.0,
    rel_step: float = 0.25,
    dwell_s: float = 1800.0,
    sine: float = 0.0,
    period_s: float = 3600.0,
) -> np.ndarray:
    """Wall heat (W) every dt: levels q0 (1 +- rel_step, uniform) held for exponential dwell times
    (mean dwell_s), plus a sine of sine x q0 with period period_s (random phase)."""
    rng = np.random.default_rng(seed)
    n = int(round(hours * 3600.0 / dt))
    t = np.arange(n) * dt
    q = np.empty(n)
    t_next, level = 0.0, q0
    for k in range(n):
        if t[k] >= t_next:
            level = q0 * (1.0 + rel_step * rng.uniform(-1.0, 1.0))
            t_next = t[k] + rng.exponential(dwell_s)
        q[k] = level
    return q + sine * q0 * np.sin(2.0 * np.pi * t / period_s + rng.uniform(0.0, 2.0 * np.pi))


def slice_recording(
    rc: SliceRC,
    heat: np.ndarray,
    dt: float,
    sigma_c: float = 0.5,
    seed: int = 1,
    t0: float = 1.75e9,
    ambient_c: float = 25.0,
    validation_t1: bool = False,
) -> Recording:
    """N slices (rc) heated by heat ((samples, N) W, held over each step), starting at the steady
    state of the first sample; one row every dt from t0 + dt."""
    heat = np.asarray(heat, dtype=float).reshape(len(heat), -1)
    n, m = heat.shape
    if m != rc.n:
        raise ValueError(f"{m} heat columns for {rc.n} slices")
    t1, t2, t3, _ = rc.steady_state(heat[0], ambient_c)
    plant = ThermalPlant(rc, ambient_c, np.stack([t1, t2, t3], axis=1))
    nodes = np.empty((n, 4, m))
    for k in range(n):
        plant.step(dt, heat[k])
        nodes[k] = plant.t1, plant.t2, plant.t3, plant.t4
    rng = np.random.default_rng(seed)
    values: dict[str, np.ndarray] = {}
    for i in range(m):
        for j, node in enumerate(("t1", "t2", "t3", "t4")):
            if node != "t1" or validation_t1:
                values[slice_key(i + 1, node)] = nodes[:, j, i] + rng.normal(0.0, sigma_c, n)
        values[truth(slice_key(i + 1, "t1"))] = nodes[:, 0, i]
        values[truth(slice_key(i + 1, "q"))] = heat[:, i]
    return Recording.from_arrays(t0 + dt * np.arange(1, n + 1), values)
