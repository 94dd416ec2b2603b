"""Simulated thermal plant: exact stepping of the slice RC model, heat input chain (profiles,
mass-flow controllers, burner)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kilnd.algorithms.profile import Profile
from kilnd.algorithms.rc_model import SliceRC
from sim_hardware.plant.burner import METHANE_LHV_W_PER_SLPM, Burner, MassFlowController
from sim_hardware.plant.thermal import ThermalPlant

THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
LAB = dict(r1=0.62, r2=0.58, r3=5e-4, c1=10800.0, c2=24100.0, c3=7500.0, r_air=0.22)
AMB = 25.0


def _rhs(p: dict, t_amb: float, q: float, x: tuple[float, float, float]):
    """Eqs 3-5 written as in the thesis, with the massless surface node solved for T4."""
    t1, t2, t3 = x
    t4 = (t3 / p["r3"] + t_amb / p["r_air"]) / (1.0 / p["r3"] + 1.0 / p["r_air"])
    return (
        (q - (t1 - t2) / p["r1"]) / p["c1"],
        ((t1 - t2) / p["r1"] - (t2 - t3) / p["r2"]) / p["c2"],
        ((t2 - t3) / p["r2"] - (t3 - t4) / p["r3"]) / p["c3"],
    )


def _rk4(p: dict, t_amb: float, q: float, x, h: float, n: int):
    for _ in range(n):
        k1 = _rhs(p, t_amb, q, x)
        k2 = _rhs(p, t_amb, q, tuple(a + 0.5 * h * k for a, k in zip(x, k1)))
        k3 = _rhs(p, t_amb, q, tuple(a + 0.5 * h * k for a, k in zip(x, k2)))
        k4 = _rhs(p, t_amb, q, tuple(a + h * k for a, k in zip(x, k3)))
        x = tuple(a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
    return x


def _steady(rc: SliceRC, q: float):
    return np.array([t[0] for t in rc.steady_state(np.array([q]), AMB)])


@pytest.mark.slow
@pytest.mark.parametrize(
    "params, q, dt, duration",
    [(THESIS, 100.0, 0.1, 150.0), (THESIS, 100.0, 10.0, 150.0), (LAB, 400.0, 10.0, 15 * 30812.0)],
    ids=["thesis-dt0.1", "thesis-dt10", "lab-dt10"],
)
def test_converges_to_steady_state(params, q, dt, duration):
    rc = SliceRC.from_values([params])
    plant = ThermalPlant(rc, AMB, AMB)
    assert plant.eigen_time_constants_s.max() * 15 <= duration + 1.0
    steps = int(round(duration / dt))
    peak = -math.inf
    for _ in range(steps):
        plant.step(dt, np.array([q]))
        peak = max(peak, float(plant.t1[0]))
    want = _steady(rc, q)
    got = plant.temperatures[0]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * (want[0] - AMB))
    # heating from ambient with a constant q is monotone: no overshoot, no oscillation
    assert peak <= want[0] + 1e-9
    np.testing.assert_allclose(plant.heat_loss_w, [q], rtol=1e-4)


def test_huge_step_lands_on_steady_state_for_stiff_slices():
    # exact discretisation: unconditionally stable, dt -> infinity gives the equilibrium
    rc = SliceRC.from_values([THESIS, LAB])
    plant = ThermalPlant(rc, AMB, [900.0, 20.0])
    q = np.array([100.0, 400.0])
    plant.step(1e8, q)
    want = np.stack([np.array(t) for t in rc.steady_state(q, AMB)], axis=1)
    np.testing.assert_allclose(plant.temperatures, want, rtol=1e-9)


@pytest.mark.parametrize(
    "params, dt, h, q_seq",
    [
        (THESIS, 0.5, 1e-3, [100.0, 100.0, 0.0, 250.0, 50.0, 50.0, 0.0, 0.0] * 4),
        (LAB, 600.0, 2.0, [2000.0] * 12 + [0.0] * 6 + [800.0] * 12),
    ],
    ids=["thesis", "lab"],
)
def test_exact_discretisation_matches_fine_rk4(params, dt, h, q_seq):
    rc = SliceRC.from_values([params])
    plant = ThermalPlant(rc, AMB, 60.0)
    x = (60.0, 60.0, 60.0)
    n = int(round(dt / h))
    worst = 0.0
    for q in q_seq:
        plant.step(dt, np.array([q]))
        x = _rk4(params, AMB, q, x, h, n)
        t4 = (x[2] / params["r3"] + AMB / params["r_air"]) / (1 / params["r3"] + 1 / params["r_air"])
        got = plant.temperatures[0]
        worst = max(worst, float(np.max(np.abs(got - np.array([*x, t4])))))
    assert worst < 1e-6


def test_energy_balance():
    # stored energy change = integral of (q_in - loss), with the loss integrated by the test
    # (Simpson on a fine grid) rather than by the plant
    rc = SliceRC.from_values([THESIS, LAB])
    plant = ThermalPlant(rc, AMB, AMB)
    e0 = plant.stored_energy_j()
    dt = 0.01
    q_of = lambda k: np.array([100.0 if k < 1000 else 30.0, 600.0 if k < 1500 else 0.0])
    e_in = np.zeros(2)
    losses = [plant.heat_loss_w]
    for k in range(3000):  # 30 s; q changes only at even step counts -> Simpson pairs are smooth
        q = q_of(k)
        e_in += q * dt
        plant.step(dt, q)
        losses.append(plant.heat_loss_w)
    loss = np.array(losses)
    e_loss = dt / 3.0 * (loss[0] + loss[-1] + 4 * loss[1:-1:2].sum(0) + 2 * loss[2:-1:2].sum(0))
    de = plant.stored_energy_j() - e0
    np.testing.assert_allclose(de, e_in - e_loss, rtol=1e-6, atol=1e-9 * e_in.max())
    assert np.all(de > 0.0)


def test_ambient_change_and_vectorised_slices():
    rc = SliceRC.from_values([THESIS, THESIS])
    plant = ThermalPlant(rc, AMB, AMB)
    plant.step(1e6, np.array([0.0, 100.0]))
    np.testing.assert_allclose(plant.t1, [AMB, _steady(rc, 100.0)[0]], rtol=1e-12)
    plant.ambient_c = 40.0  # the plant follows a new ambient
    plant.step(1e6, np.array([0.0, 100.0]))
    np.testing.assert_allclose(plant.t1, [40.0, _steady(rc, 100.0)[0] + 15.0], rtol=1e-12)
    np.testing.assert_allclose(plant.q_w, [0.0, 100.0])
    with pytest.raises(ValueError):
        plant.step(1.0, np.array([np.nan, 1.0]))


# ---------------------------------------------------------------------------- heat input chain
def test_profile_step_and_linear():
    p = Profile([(0.0, 1.0), (10.0, 3.0), (10.0, 5.0), (20.0, 7.0)], kind="step")
    assert [p.value(t) for t in (-1.0, 0.0, 9.99, 10.0, 15.0, 25.0)] == [1, 1, 1, 5, 5, 7]
    q = Profile([(0.0, 0.0), (10.0, 10.0), (10.0, 20.0), (20.0, 0.0)], kind="linear")
    assert q.value(-5.0) == 0.0
    assert q.value(5.0) == pytest.approx(5.0)
    assert q.value(10.0) == pytest.approx(20.0)
    assert q.value(15.0) == pytest.approx(10.0)
    assert q.value(99.0) == 0.0
    with pytest.raises(ValueError):
        Profile([(1.0, 0.0), (0.0, 1.0)])


def test_mfc_first_order_lag_and_clipping():
    tau, dt = 5.0, 0.1
    mfc = MassFlowController(Profile([(0.0, 0.0), (1.0, 8.0)]), time_constant_s=tau, full_scale=10.0)
    trace = []
    for k in range(160):
        mfc.step(k * dt, dt)
        trace.append(((k + 1) * dt, mfc.flow))
    t = 16.0
    # set point sampled at the step start: the lag starts at the step beginning at t = 1.0
    for tt, f in trace:
        want = 0.0 if tt <= 1.0 + 1e-9 else 8.0 * (1.0 - math.exp(-(tt - 1.0) / tau))
        assert f == pytest.approx(want, abs=1e-9)
    # clipped to full scale and to zero
    mfc.command(50.0)
    mfc.step(t, dt)
    assert mfc.setpoint == 10.0
    mfc.step(t, 1e3)
    assert mfc.flow == pytest.approx(10.0) and mfc.flow <= 10.0
    mfc.command(-3.0)
    mfc.step(t, 1e3)
    assert mfc.setpoint == 0.0
    assert mfc.flow == pytest.approx(0.0, abs=1e-12) and mfc.flow >= 0.0
    mfc.command(None)  # back to the profile (8.0)
    mfc.step(t, 1e6)
    assert mfc.flow == pytest.approx(8.0)


def test_burner_heat_to_slices_and_thermal_plant():
    fuel = MassFlowController(Profile([(0.0, 10.0)]), time_constant_s=0.0, full_scale=20.0)
    air = MassFlowController(Profile([(0.0, 120.0)]), time_constant_s=0.0, full_scale=200.0)
    burner = Burner(fuel, air, METHANE_LHV_W_PER_SLPM, 0.5, np.array([1.0, 2.0, 1.0]))
    burner.step(0.0, 1.0)
    q = burner.heat_to_slices()
    assert METHANE_LHV_W_PER_SLPM == pytest.approx(596.67, abs=0.01)
    np.testing.assert_allclose(q, 0.5 * 596.6667 * 10.0 * np.array([0.25, 0.5, 0.25]), rtol=1e-5)
    assert q.sum() == pytest.approx(0.5 * burner.heat_release_w)
    # oxygen-limited combustion when asked for: 50 SLPM air burns 50/9.52 SLPM methane
    lean = Burner(
        fuel,
        MassFlowController(Profile([(0.0, 50.0)]), 0.0, 200.0),
        METHANE_LHV_W_PER_SLPM,
        0.5,
        np.ones(3),
        stoich_air_fuel=9.52,
    )
    lean.step(0.0, 1.0)
    assert lean.heat_release_w == pytest.approx(596.6667 * 50.0 / 9.52, rel=1e-5)
    # feeds the thermal plant
    rc = SliceRC.from_values([LAB] * 3)
    plant = ThermalPlant(rc, AMB, AMB)
    plant.step(1e8, burner.heat_to_slices())
    np.testing.assert_allclose(plant.heat_loss_w, q, rtol=1e-9)
