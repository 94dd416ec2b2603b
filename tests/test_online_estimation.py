"""The least-squares estimator online in the thermal task: it identifies R1, C1 (and R2, C2)
when the heat rate excites them, and does not claim C1 when it does not."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import load_backend
from kilnd.tasks.thermal import ThermalTask

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)


def thesis_kiln(fuel_profile):
    """Three thesis slices (design notes §7) heated by the burner, sampled at 10 Hz, no noise."""
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["thermal"]["slices"] = data["thermal"]["slices"][:3]
    for sl in data["thermal"]["slices"]:
        sl.pop("geometry")
        sl["rc"] = dict(THESIS)
        sl["heat_share"] = 1.0
    data["pyrometers"] = []
    data["thermal"].update(
        estimator={"enabled": True, "q_source": "burner", "beta": 2.0, "sigma_tc_c": 0.01},
        t1_observer={"k1": 1.0, "k2": 0.0, "tau_s": 2.0},
        q_observer={"k1": 1.0, "k2": 0.0, "tau_s": 2.0},
    )
    data["burner"]["wall_fraction"] = 0.1  # ~100 W into each slice, as in the thesis
    data["loop"]["thermal"] = {"rate_hz": 10.0}
    data["sim"].update(tc_noise_c=0.0, fuel_profile=fuel_profile, mfc_time_constant_s=0.5)
    # Noise-free readings do not move, and these scaled slices run hotter than any thermocouple
    # type reads: neither is a fault here.
    data["signals"] = {"frozen_s": 0.0, "tc_type_range": False, "thermocouple": {"low": -50.0, "high": 1e6}}
    return parse_config(data)


def run(cfg, seconds):
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    hw = load_backend(cfg).hardware("thermal", cfg.thermal_points(), [])
    VirtualScheduler([TaskRunner(ThermalTask(cfg.thermal_part(), hw, pub), clock)], clock).run(seconds)
    return pub


STEPS = [[float(t), 15.0 if (t // 20) % 2 == 0 else 21.0] for t in range(0, 400, 20)]
PARAMS = {"c1_hat": 0.4, "r1_hat": 4.0, "c2_hat": 0.8, "r2_hat": 1.5}


@pytest.fixture(scope="module")
def excited():
    return run(thesis_kiln(STEPS), 300.0)


@pytest.mark.slow
def test_an_excited_heat_rate_identifies_all_four_parameters(excited):
    pub = excited
    for n in (1, 2, 3):
        got = {k: pub.latest[f"thermal/slice/{n}/{k}"] for k in ("r1_hat", "c1_hat", "r2_hat", "c2_hat")}
        assert all(s["quality"] == "good" and s["q_source"] == "burner" for s in got.values())
        assert got["r1_hat"]["value"] == pytest.approx(4.0, rel=0.01)
        assert got["c1_hat"]["value"] == pytest.approx(0.4, rel=0.01)
        assert got["r2_hat"]["value"] == pytest.approx(1.5, rel=0.02)
        assert got["c2_hat"]["value"] == pytest.approx(0.8, rel=0.02)


@pytest.mark.slow
def test_a_constant_heat_rate_identifies_r1_but_not_c1():
    pub = run(thesis_kiln([[0.0, 18.0]]), 200.0)
    r1 = pub.latest["thermal/slice/1/r1_hat"]
    c1 = pub.latest["thermal/slice/1/c1_hat"]
    assert r1["quality"] == "good" and r1["value"] == pytest.approx(4.0, rel=0.01)
    assert c1["value"] is None and c1["quality"] == "bad"
    assert c1["excitation"] < r1["excitation"]


def rel_errors(pub, n: int, name: str):
    h = pub.history[f"thermal/slice/{n}/{name}"]
    t = np.array([s[0] for s in h])
    v = np.array([np.nan if s[1] is None else s[1] for s in h])
    return t - t[0], v / PARAMS[name] - 1.0, np.array([s[2] for s in h])


@pytest.mark.slow
def test_a_lost_validation_thermocouple_stops_only_its_slice_and_costs_no_accuracy(excited):
    """Slice 1's T1 reads open for 30 s (60 time constants of the derivative filter) while the
    heat rate keeps stepping: its estimates are frozen, its filters restart on its return, and
    nothing it publishes good is off by more than 3x the normal error (the same run without the
    fault); the other slices estimate on as if nothing had happened. Before, every slice stopped
    and the step after the gap took one period's dt: 9 % off in C1 (~130x the normal error)."""
    at, gap = 150.0, 30.0
    data = thesis_kiln(STEPS).model_dump()
    data["sim"]["faults"] = [{"signal": "thermal/slice/1/t1", "mode": "open", "at_s": at, "until_s": at + gap}]
    pub = run(parse_config(data), 300.0)
    for name in PARAMS:
        t_ref, ref, _ = rel_errors(excited, 1, name)
        after = t_ref >= at
        normal = np.sqrt(np.mean(ref[after] ** 2))
        t, e, q = rel_errors(pub, 1, name)
        good = (t >= at) & (q == "good")
        assert good.any() and np.max(np.abs(e[good])) < 3.0 * normal, name
        lost = (t >= at + 0.5) & (t < at + gap)
        assert np.all(np.diff(e[lost]) == 0.0), name  # frozen: a held T1 is not read as data
        for n in (2, 3):
            _, e_other, _ = rel_errors(pub, n, name)
            _, e_ref, _ = rel_errors(excited, n, name)
            np.testing.assert_allclose(e_other, e_ref, rtol=0, atol=1e-9)
