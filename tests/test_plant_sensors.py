"""Simulated sensors: thermocouples, pyrometers (4-20 mA, NE 43, dust dropouts), 4-20 mA loops,
the armature current sensor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_hardware.plant.sensors import CurrentLoop4_20, CurrentSensor, Pyrometer, Thermocouple


def rng(seed=0):
    return np.random.default_rng(seed)


def test_thermocouple_noise_offset_and_vectorised():
    tc = Thermocouple(2.0, rng(1), offset_c=1.5)
    x = np.array([tc.read(800.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(801.5, abs=0.05)
    assert x.std() == pytest.approx(2.0, rel=0.03)
    arr = tc.read(np.full((4000, 3), 100.0))
    assert arr.shape == (4000, 3)
    assert arr.mean() == pytest.approx(101.5, abs=0.1) and arr.std() == pytest.approx(2.0, rel=0.05)
    assert isinstance(tc.read(20.0), float)
    tc.open_circuit = np.array([False, True, False])
    out = tc.read(np.array([1.0, 2.0, 3.0]))
    assert np.isnan(out[1]) and np.all(np.isfinite(out[[0, 2]]))
    # reproducible from the seed
    a, b = Thermocouple(1.0, rng(7)), Thermocouple(1.0, rng(7))
    assert [a.read(5.0) for _ in range(10)] == [b.read(5.0) for _ in range(10)]


def test_pyrometer_span_mapping_and_clamps():
    p = Pyrometer((600.0, 1600.0), 0.0, rng(), dropout_rate_per_h=0.0)
    p.step(0.0, 1.0)
    assert p.current_ma(600.0) == pytest.approx(4.0)
    assert p.current_ma(1600.0) == pytest.approx(20.0)
    assert p.current_ma(1100.0) == pytest.approx(12.0)
    assert p.current_ma(20.0) == 3.8  # NE 43 under range saturation
    assert p.current_ma(2500.0) == 20.5  # over range
    raw = Pyrometer((600.0, 1600.0), 0.0, rng(), ne43_saturation=False)
    assert raw.current_ma(20.0) == 3.6 and raw.current_ma(2500.0) == 21.5  # physical loop limits
    p.failed = True
    assert p.current_ma(1100.0) == 3.6
    noisy = Pyrometer((600.0, 1600.0), 5.0, rng(3))
    x = np.array([noisy.current_ma(1100.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(12.0, abs=0.01)
    assert x.std() == pytest.approx(5.0 * 16.0 / 1000.0, rel=0.03)


def test_pyrometer_dropout_statistics():
    rate_h, dur, dt, hours = 60.0, 5.0, 1.0, 20.0
    p = Pyrometer((600.0, 1600.0), 0.0, rng(11), dropout_rate_per_h=rate_h, dropout_duration_s=dur, dropout_ma=3.9)
    n = int(hours * 3600 / dt)
    blind = np.zeros(n, dtype=bool)
    currents = np.zeros(n)
    for k in range(n):
        p.step(k * dt, dt)
        blind[k] = p.in_dropout
        currents[k] = p.current_ma(1200.0)
    lam = rate_h / 3600.0
    # events: Poisson(lambda T)
    assert p.dropout_events == pytest.approx(rate_h * hours, abs=4 * math.sqrt(rate_h * hours))
    # blind time fraction 1 - exp(-lambda D) (merged overlapping dropouts)
    frac = 1.0 - math.exp(-lam * dur)
    assert blind.mean() == pytest.approx(frac, rel=0.12)
    # episodes: rising edges of the blind signal ~ lambda T exp(-lambda D)
    edges = int(np.sum(blind[1:] & ~blind[:-1]))
    expected = rate_h * hours * math.exp(-lam * dur)
    assert edges == pytest.approx(expected, abs=4 * math.sqrt(expected))
    # sampled at dt, two episodes with a gap shorter than dt merge (probability ~ lambda dt)
    assert 0 <= p.dropout_episodes - edges <= 4 * lam * dt * p.dropout_episodes + 3
    # during a dropout the loop reads dropout_ma, otherwise the temperature
    assert np.all(currents[blind] == 3.9)
    assert np.allclose(currents[~blind], 4.0 + 16.0 * 600.0 / 1000.0)
    # a dropout lasts its duration: runs of blind samples are multiples of ~D/dt
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, blind.astype(int), 0])))[::2]
    assert runs.min() >= dur / dt - 1


def test_pyrometer_dropouts_reproducible():
    def run(seed):
        p = Pyrometer((600.0, 1600.0), 1.0, rng(seed), 120.0, 3.0, 3.8)
        out = []
        for k in range(3600):
            p.step(k * 1.0, 1.0)
            out.append(p.current_ma(1000.0))
        return out

    assert run(5) == run(5)
    assert run(5) != run(6)


def test_current_loop_for_mass_flow():
    loop = CurrentLoop4_20((0.0, 50.0), 0.0, rng())
    assert loop.current_ma(0.0) == pytest.approx(4.0)
    assert loop.current_ma(50.0) == pytest.approx(20.0)
    assert loop.current_ma(12.5) == pytest.approx(8.0)
    assert loop.value_from_ma(loop.current_ma(33.0)) == pytest.approx(33.0)
    assert loop.current_ma(-10.0) == 3.8 and loop.current_ma(80.0) == 20.5
    noisy = CurrentLoop4_20((0.0, 50.0), 0.02, rng(2))
    x = np.array([noisy.current_ma(25.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(12.0, abs=0.002) and x.std() == pytest.approx(0.02, rel=0.03)
    noisy.failed = True
    assert noisy.current_ma(25.0) == 3.6


def test_armature_current_sensor():
    s = CurrentSensor(0.05, rng(4), offset_a=0.1, gain=1.01, range_a=25.0)
    x = np.array([s.read(3.0) for _ in range(20000)])
    assert x.mean() == pytest.approx(1.01 * 3.0 + 0.1, abs=0.002)
    assert x.std() == pytest.approx(0.05, rel=0.03)
    assert s.read(100.0) == 25.0 and s.read(-100.0) == -25.0
    with pytest.raises(TypeError):
        CurrentSensor(0.1, np.random.RandomState(0))  # only a seeded Generator
