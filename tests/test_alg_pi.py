"""PI with anti-windup, the PMDC cascade and its gain rules (thesis Table 2 motor)."""

from __future__ import annotations

import math

import pytest

from kilnd.algorithms.pi import PI, CascadeSpeedController, current_pi_gains, speed_pi_gains
from sim_hardware.plant.drive import DrivePlant
from sim_hardware.plant.drive_params import AmplifierParams, MotorParams, lab_kiln_load

J, B, LA, RA, KE, KT = 0.1590, 3.9323e-4, 3.5e-3, 1.65, 3.0291, 3.0291


def _speed_step(k_aw, ref=20.0, i_max=2.0, dt=1e-3, steps=3000):
    """Bare motor shaft (J dw/dt = kt i) behind a current-limited speed PI."""
    kp, ki = speed_pi_gains(J, KT, 5.0)
    pi = PI(kp, ki, -i_max, i_max, k_aw=k_aw)
    w, peak, outputs, sat = 0.0, 0.0, [], 0
    for _ in range(steps):
        i = pi.step(ref - w, dt)
        outputs.append(i)
        sat += pi.saturated
        w += dt * (KT * i - B * w) / J
        peak = max(peak, w)
    return (peak - ref) / ref, w, outputs, sat


def test_output_clamp_is_respected_and_flagged():
    _, _, outputs, sat = _speed_step(None)
    assert max(outputs) == pytest.approx(2.0) and min(outputs) >= -2.0
    assert sat > 100  # the 20 rad/s step saturates the current for a while


def test_anti_windup_prevents_the_overshoot_of_a_naive_integrator():
    over_aw, final_aw, _, _ = _speed_step(None)
    over_naive, _, _, _ = _speed_step(0.0)  # k_aw = 0: plain integrator that winds up
    assert over_aw < 0.08
    assert over_naive > 0.4 and over_naive > 5 * over_aw
    assert final_aw == pytest.approx(20.0, rel=1e-3)


def test_reset_is_bumpless_and_clamped():
    pi = PI(2.0, 1.0, -5.0, 5.0)
    pi.reset(3.0)
    assert pi.step(0.0, 0.01) == pytest.approx(3.0)
    pi.reset(99.0)
    assert pi.step(0.0, 0.01) == pytest.approx(5.0)
    assert pi.step(-1.0, 0.01, feedforward=-10.0) == -5.0 and pi.saturated


def test_pure_integral_controller_is_clamped_without_windup():
    pi = PI(0.0, 10.0, 0.0, 1.0)
    for _ in range(1000):
        pi.step(1.0, 0.01)
    assert pi.integral <= 1.0 + 0.1 + 1e-9  # the limit plus one sample's ki e dt
    pi.step(-1.0, 0.01)
    assert pi.step(-1.0, 0.01) < 1.0  # leaves saturation one sample after the error turns


def test_current_loop_gains_give_first_order_response_at_crossover():
    """Pole-zero cancellation: i/i_ref = wc/(s + wc), the back EMF removed by feedforward."""
    f_c, dt, w = 200.0, 1e-5, 1.9
    kp, ki = current_pi_gains(LA, RA, f_c)
    assert kp == pytest.approx(LA * 2 * math.pi * f_c)
    assert ki == pytest.approx(RA * 2 * math.pi * f_c)
    ctl = CascadeSpeedController(PI(1.0, 0.0, -5.0, 5.0), PI(kp, ki, -90.0, 90.0), KT, KE)
    ctl.reset(0.0, KE * w, omega=w)
    i, hist = 0.0, []
    a = math.exp(-dt * RA / LA)
    for _ in range(int(5e-3 / dt)):
        v = ctl.step_current(1.0, i, w, dt)
        i = a * i + (1 - a) / RA * (v - KE * w)  # armature stepped exactly, w held
        hist.append(i)
    wc = 2 * math.pi * f_c
    for k, i_k in enumerate(hist):
        assert i_k == pytest.approx(1.0 - math.exp(-wc * (k + 1) * dt), abs=0.02)
    assert max(hist) < 1.0  # no overshoot


@pytest.mark.parametrize("f_c", [2.0, 10.0])
def test_speed_loop_gains_on_the_drive_plant(f_c):
    """Lab kiln at 1 kHz, current-mode amplifier: the speed loop settles at about 1.5/wc."""
    motor = MotorParams()
    plant = DrivePlant(motor, lab_kiln_load(), AmplifierParams(), omega0=1.5)
    kp, ki = speed_pi_gains(plant.j_eq, motor.k_t, f_c)
    ctl = CascadeSpeedController(PI(kp, ki, -10.0, 10.0), None, motor.k_t, motor.k_e)
    ctl.reset(plant.load_torque / motor.k_t)
    ws = []
    for _ in range(int(8.0 / f_c / 1e-3)):
        plant.step(1e-3, ctl.step_speed(1.9, plant.omega_m, 1e-3))
        ws.append(plant.omega_m)
    t90 = next(k for k, w in enumerate(ws) if w > 1.86) * 1e-3
    wc = 2 * math.pi * f_c
    assert 1.0 / wc < t90 < 2.5 / wc
    assert max(ws) < 1.9 + 0.25 * 0.4  # overshoot from the PI zero at wc/4 stays below 25 %
    assert ws[-1] == pytest.approx(1.9, abs=2e-3)
    with pytest.raises(RuntimeError):
        ctl.step_current(0.0, 0.0, 1.9, 1e-3)


def test_full_cascade_on_voltage_mode_drive():
    """Both loops in software at 10 kHz: speed reaches the set point, the current stays within the
    speed PI's limit, the voltage within the current PI's."""
    motor = MotorParams()
    plant = DrivePlant(motor, lab_kiln_load(), AmplifierParams(mode="voltage", i_max=20.0))
    dt = 1e-4
    kpi, kii = current_pi_gains(motor.l_a, motor.r_a, 300.0)
    kps, kis = speed_pi_gains(plant.j_eq, motor.k_t, 20.0)
    ctl = CascadeSpeedController(PI(kps, kis, -3.0, 3.0), PI(kpi, kii, -24.0, 24.0), motor.k_t, motor.k_e)
    i_peak, v_peak = 0.0, 0.0
    for _ in range(int(0.5 / dt)):
        i_ref = ctl.step_speed(1.9, plant.omega_m, dt)
        v = ctl.step_current(i_ref, plant.i_a, plant.omega_m, dt)
        plant.step(dt, v)
        i_peak, v_peak = max(i_peak, abs(plant.i_a)), max(v_peak, abs(v))
    assert plant.omega_m == pytest.approx(1.9, abs=0.01)
    assert i_peak < 3.0 * 1.1 and v_peak <= 24.0
    assert ctl.torque_ref == pytest.approx(plant.load_torque, rel=0.05)
