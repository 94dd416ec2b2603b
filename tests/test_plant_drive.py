"""Simulated drive train: PMDC motor, amplifier, gear and kiln load (eqs 48-51, errata 6-7)."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest

from kilnd.algorithms.profile import Profile
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import (
    AmplifierParams,
    G,
    KilnLoadParams,
    MotorParams,
    lab_kiln_estimate,
    lab_kiln_load,
    table1_amplifier,
    table1_kiln_load,
)

MOTOR = MotorParams()


def _plant(mode="voltage", kiln=None, seed=0, **amp):
    return DrivePlant(MOTOR, kiln or lab_kiln_load(), AmplifierParams(mode=mode, **amp), np.random.default_rng(seed))


def _run(p: DrivePlant, seconds: float, cmd: float, dt: float = 1e-3):
    for _ in range(int(round(seconds / dt))):
        p.step(dt, cmd)


def test_parameters_and_equivalent_inertia():
    m = MotorParams()
    assert (m.j_m, m.b, m.l_a, m.r_a, m.k_e, m.k_t) == (0.1590, 3.9323e-4, 3.5e-3, 1.65, 3.0291, 3.0291)
    t1 = table1_kiln_load()
    assert t1.j_eq(0.159) == pytest.approx(6.1805, abs=5e-4)  # erratum 6 (not 6.108)
    want = (
        0.4 * 580e3 * G * math.cos(math.radians(35)) * 2.17
        + 2 * 0.001 * 16.512e6 / 2 * math.cos(math.pi / 6) * (0.7155 + 0.5475) / 2
    ) / 1076.5
    assert t1.coulomb_torque_motor_nm() == pytest.approx(want, rel=1e-12)
    lab = lab_kiln_load()
    est = lab_kiln_estimate()
    assert 300.0 <= est["mass_kg"] <= 400.0
    assert lab.gear_ratio == pytest.approx(112 / 12)
    assert DrivePlant(MOTOR, lab, AmplifierParams()).j_eq == pytest.approx(0.159 + est["j_kiln"] / (112 / 12) ** 2)


@pytest.mark.parametrize("volts", [20.0, -35.0])
@pytest.mark.parametrize("kiln", ["lab", "unloaded"])
def test_constant_voltage_steady_state_matches_dc_motor(volts, kiln):
    load = lab_kiln_load() if kiln == "lab" else lab_kiln_load(burden_mass_kg=0.0, kiln_weight_n=0.0)
    p = _plant("voltage", load, v_max=90.0, i_max=100.0)
    _run(p, 1.0, volts)  # ~25 mechanical time constants (J R / (kt ke) = 42 ms)
    tc = load.coulomb_torque_motor_nm() * math.copysign(1.0, volts)  # |w| >> w_eps: tanh = +-1
    r, ke, kt, b = MOTOR.r_a, MOTOR.k_e, MOTOR.k_t, MOTOR.b
    w = (kt * volts / r - tc) / (kt * ke / r + b)
    i = (volts - ke * w) / r
    assert p.omega_m == pytest.approx(w, rel=1e-9)
    assert p.i_a == pytest.approx(i, rel=1e-6, abs=1e-9)
    assert p.v_a == volts
    assert p.kiln_rpm == pytest.approx(w / (112 / 12) * 60 / (2 * math.pi), rel=1e-9)
    assert p.motor_torque == pytest.approx(b * w + p.load_torque, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("crossover_hz", [1000.0, 250.0])
def test_current_mode_tracks_reference_with_crossover_time_constant(crossover_hz):
    p = _plant("current", current_crossover_hz=crossover_hz, v_max=90.0, i_max=10.0)
    h = 1e-5
    tau = 1.0 / (2 * math.pi * crossover_hz)
    ref = 2.0
    ts, cur = [0.0], [0.0]
    for k in range(int(round(10 * tau / h))):
        p.step(h, ref)
        ts.append((k + 1) * h)
        cur.append(p.i_a)
    cur = np.array(cur)
    k63 = int(np.argmax(cur >= ref * (1 - math.exp(-1))))
    t63 = ts[k63 - 1] + (ref * (1 - math.exp(-1)) - cur[k63 - 1]) / (cur[k63] - cur[k63 - 1]) * h
    assert t63 == pytest.approx(tau, rel=0.15)  # first order wc/s closed loop
    assert cur.max() <= ref * 1.02  # pole-zero cancellation: no overshoot to speak of
    assert cur[-1] == pytest.approx(ref, rel=1e-3)
    assert p.omega_m > 0.0  # the motor turns meanwhile; the back-EMF feedforward covers it
    _run(p, 0.2, ref)  # accelerating at ~kt*2/J: the loop keeps tracking against a rising EMF
    assert p.omega_m > 4.0 and p.i_a == pytest.approx(ref, rel=1e-4)


def test_current_mode_limits():
    p = _plant("current", v_max=12.0, i_max=5.0)
    _run(p, 0.01, 50.0)
    assert p.i_a == pytest.approx(5.0, rel=1e-3)  # reference clamped to i_max
    p = _plant("current", v_max=3.0, i_max=50.0)
    p.step(1e-3, 20.0)
    assert p.v_a == 3.0  # voltage rail
    p = _plant("voltage", v_max=90.0, i_max=8.0)
    peak = 0.0
    for _ in range(200):
        p.step(1e-3, 90.0)  # stall current would be 90/1.65 = 55 A
        peak = max(peak, abs(p.i_a))
    assert peak <= 8.0 + 1e-9 and peak > 7.9


@pytest.mark.parametrize("volts", [15.0, -15.0])
def test_load_torque_opposes_motion(volts):
    p = _plant("voltage")
    _run(p, 0.5, volts)
    assert p.omega_m * volts > 0
    assert p.load_torque * p.omega_m > 0  # T_load is subtracted: it brakes in both directions
    assert abs(p.load_torque) == pytest.approx(lab_kiln_load().coulomb_torque_motor_nm(), rel=1e-9)


def test_coasting_stops_without_chatter():
    kiln = lab_kiln_load()
    p = DrivePlant(MOTOR, kiln, AmplifierParams(), omega0=2.0)
    p.enabled = False
    decel = kiln.coulomb_torque_motor_nm() / p.j_eq
    ws = []
    for _ in range(int(1.5 * 2.0 / decel / 1e-3)):
        p.step(1e-3, 0.0)
        ws.append(p.omega_m)
    ws = np.array(ws)
    assert p.i_a == 0.0
    assert np.all(np.diff(ws) <= 1e-15)  # monotone deceleration, never reverses
    assert ws.min() > -1e-9 and abs(ws[-1]) < 1e-9
    assert abs(p.load_torque) < 1e-6  # no +-T_c square wave at standstill


@pytest.mark.parametrize("eps_rpm", [1e-3, 1e-6])
def test_holds_below_breakaway_and_breaks_away_above(eps_rpm):
    # stiff case: T_c ~3.8 kN m at the motor; at eps 1e-6 rpm the friction slope T_c/w_eps makes
    # an explicit substep unstable (h T_c / (J w_eps) ~ 270): the implicit speed update must hold
    kiln = table1_kiln_load(sign_eps_kiln_rpm=eps_rpm)
    tc = kiln.coulomb_torque_motor_nm()
    p = DrivePlant(MOTOR, kiln, table1_amplifier())
    _run(p, 0.5, 0.5 * tc / MOTOR.k_t)
    # regularised Coulomb friction: it holds with a creep of w_eps atanh(0.5)
    assert p.kiln_rpm == pytest.approx(eps_rpm * math.atanh(0.5), rel=1e-3)
    assert p.load_torque == pytest.approx(p.motor_torque, rel=1e-3)
    _run(p, 2.0, 1.5 * tc / MOTOR.k_t)
    assert p.kiln_rpm > 0.3  # accelerating at 0.5 T_c / J_eq
    assert p.load_torque == pytest.approx(tc, rel=1e-9)


def test_breakaway_ratio_raises_startup_torque_only():
    kiln = lab_kiln_load(breakaway_ratio=2.5)
    tc = kiln.coulomb_torque_motor_nm()
    eps = kiln.omega_eps_motor()
    assert kiln.load_torque_motor_nm(4 * eps) == pytest.approx(2.5 * tc, rel=0.01)
    assert kiln.load_torque_motor_nm(2.0) == pytest.approx(tc, rel=1e-9)
    assert kiln.load_torque_motor_nm(-2.0) == pytest.approx(-tc, rel=1e-9)


def test_burden_profile_changes_load():
    kiln = lab_kiln_load(burden_profile=Profile([(0.0, 0.0), (0.5, 20.0)]))
    p = _plant("voltage", kiln)
    _run(p, 0.4, 20.0)
    empty = p.load_torque
    _run(p, 0.4, 20.0)
    assert p.burden_kg == 20.0
    extra = 0.4 * 20.0 * G * math.cos(math.radians(35)) * kiln.radius_m / kiln.gear_ratio
    assert p.load_torque - empty == pytest.approx(extra, rel=1e-6)


def test_load_noise_is_reproducible_from_the_seed():
    kiln = lab_kiln_load(load_noise_std_nm=0.02, load_noise_tau_s=0.05)
    trace = {}
    for seed in (1, 1, 2):
        p = _plant("current", kiln, seed=seed)
        out = []
        for _ in range(300):
            p.step(1e-3, 0.5)
            out.append((p.omega_m, p.load_torque))
        trace.setdefault(seed, []).append(out)
    assert trace[1][0] == trace[1][1]
    assert trace[1][0] != trace[2][0]


def test_encoder_count_and_wrap():
    p = _plant("voltage")
    cpr = 4096
    _run(p, 0.3, 30.0)
    assert p.encoder_count(cpr) == math.floor(p.theta_m * cpr / (2 * math.pi))
    assert p.encoder_count(cpr) > 0
    step = 2 * math.pi / cpr
    p.theta_m = (2**31 - 1 + 0.5) * step  # last count before the wrap
    assert p.encoder_count(cpr) == 2**31 - 1
    p.theta_m = (2**31 + 5.5) * step
    assert p.encoder_count(cpr) == -(2**31) + 5
    p.theta_m = -(2**31 + 1.5) * step  # floor -> -(2^31 + 2) -> wraps to 2^31 - 2
    assert p.encoder_count(cpr) == 2**31 - 2
    p.theta_m = -0.5 * step
    assert p.encoder_count(cpr) == -1


def test_dt_independence_of_the_trajectory():
    # the plant's result does not depend on how the caller slices time (substeps <= 50 us)
    a, b = _plant("current"), _plant("current")
    for _ in range(200):
        a.step(1e-3, 1.0)
    for _ in range(40):
        b.step(5e-3, 1.0)
    assert a.omega_m == pytest.approx(b.omega_m, rel=1e-3)
    assert a.theta_m == pytest.approx(b.theta_m, rel=1e-3)


def test_invalid_parameters():
    with pytest.raises(ValueError):
        AmplifierParams(mode="torque")
    with pytest.raises(ValueError):
        replace(lab_kiln_load(), breakaway_ratio=0.5)
    with pytest.raises(TypeError):
        KilnLoadParams(gear_ratio=10.0)  # geometry is required


def _running(discretisation="exact", seed=3):
    """The lab kiln's plant (eccentric, breakaway, burden noise) run up to ~2 rad/s under a
    current reference, in the regime of the exact steps."""
    kiln = lab_kiln_load(unbalance_kg_m=0.5, breakaway_ratio=2.5, load_noise_std_nm=0.02, load_noise_tau_s=2.0)
    p = DrivePlant(MOTOR, kiln, AmplifierParams(mode="current"), np.random.default_rng(seed))
    p.discretisation = discretisation
    for _ in range(1500):
        p.step(1e-3, 0.4 if p.omega_m < 2.0 else 0.12)
    return p


def _one_step(p: DrivePlant, dt: float, cmd: float, mode: str, h: float = 50e-6) -> DrivePlant:
    q = copy.deepcopy(p)  # the same state, random stream included
    q.discretisation = mode
    q.max_substep_s = h
    q.step(dt, cmd)
    return q


def test_exact_step_is_the_limit_of_the_substeps():
    # From one state, the exact step against substeps of 50 and 5 us. The difference comes from
    # the amplifier's PI running at the substep rate: it is proportional to the step in the
    # current the step starts with (its transient) and to h (10x finer substeps, ~10x
    # closer). With the reference held the steps agree to the eccentric load's variation.
    p = _running()
    for amp in (0.0, 0.002, 0.05, 0.5):  # A; the speed PI moves it by ~1e-3 A per cycle
        worst = {50e-6: np.zeros(3), 5e-6: np.zeros(3)}
        q = p
        for k in range(12):
            cmd = 0.12 + amp * math.sin(k)
            step = abs(cmd - q.i_a)  # the current loop's error the step starts with
            exact = _one_step(q, 1e-3, cmd, "exact")
            assert exact.exact_steps == q.exact_steps + 1
            for h in worst:
                sub = _one_step(q, 1e-3, cmd, "substep", h)
                err = np.abs([exact.omega_m - sub.omega_m, exact.i_a - sub.i_a, exact.theta_m - sub.theta_m])
                if h == 50e-6:  # per A of the current's error: 3e-4 rad/s, 1.8e-3 A, 2e-7 rad
                    bound = np.array([3.5e-4, 2.5e-3, 2.5e-7]) * step + [3e-8, 1e-12, 1e-10]
                    assert np.all(err <= bound), (amp, err, bound)
                worst[h] = np.maximum(worst[h], err)
            q = exact
        if amp > 0.0:
            assert np.all(worst[5e-6][:2] < worst[50e-6][:2] / 5)  # theta: down to the held load


def test_exact_steps_only_where_the_model_is_linear():
    p = _plant("current")
    p.step(1e-3, 0.5)
    assert (p.exact_steps, p.substepped_steps) == (0, 1)  # standstill: the friction's steep zone
    p = _running()
    n = p.exact_steps
    p.step(1e-3, 0.12)
    assert p.exact_steps == n + 1
    q = copy.deepcopy(p)
    q.step(1e-3, 10.0)  # a 10 A step drives the amplifier (22 ohm of kp) to its 90 V rail
    assert q.exact_steps == p.exact_steps and q.substepped_steps == p.substepped_steps + 1
    q = copy.deepcopy(p)
    q.step(3e-3, 0.12)  # longer than max_exact_step_s
    assert q.exact_steps == p.exact_steps
    q = copy.deepcopy(p)
    q.enabled = False
    q.step(1e-3, 0.12)
    assert q.exact_steps == p.exact_steps and q.i_a == 0.0
    v = DrivePlant(MOTOR, lab_kiln_load(), AmplifierParams(mode="voltage"), omega0=2.0)
    v.step(1e-3, 6.0)
    assert (v.exact_steps, v.substepped_steps) == (0, 1)  # voltage mode: the current limit is not linear


def test_substep_count_is_not_thrown_by_rounding():
    # 1e-3 as a virtual clock's grid gives it past 100 s is 20 substeps of 50 us, not 21.
    p = _plant("current")
    assert p._coefficients(0.00100000000009)[0] == 20
    assert p._coefficients(1e-3)[0] == 20
    assert p._coefficients(1.01e-3)[0] == 21


def test_exact_steps_on_a_jittering_clock():
    # A real clock's dt jitters: each distinct length (on the 1 us grid) gets its map once, the
    # part of dt off the grid is carried (no time lost), and the result stays the substeps' one.
    rng = np.random.default_rng(7)
    dts = 1e-3 + rng.uniform(-60e-6, 60e-6, 3000)
    exact, sub = _running(), _running("substep")
    t0 = exact.time_s
    for dt in dts:
        exact.step(float(dt), 0.12)
        sub.step(float(dt), 0.12)
    assert exact.time_s - t0 == pytest.approx(float(dts.sum()), rel=1e-12)
    assert exact.maps_made <= 122  # 1 ms +- 60 us on a 1 us grid (and the 1 ms made up front)
    assert abs(exact._carry) <= 0.5e-6
    # closed to nothing: the same reference open loop, so the speeds drift apart only by the
    # substeps' own error accumulated over 3 s
    assert exact.omega_m == pytest.approx(sub.omega_m, rel=1e-4)
    assert exact.i_a == pytest.approx(sub.i_a, abs=2e-5)
