"""The speed loop with the encoder's tracking loop inside it (kilnd.algorithms.speed_loop): its
transfer functions against the real estimator, the margins the config check holds it to, and a
10 % unramped speed step through the estimator on the simulated drive at the lab and bench rates."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from kilnd.algorithms.pi import PI, CascadeSpeedController, speed_pi_gains
from kilnd.algorithms.speed_estimator import EncoderSpeedEstimator
from kilnd.algorithms.speed_loop import SpeedFilter, SpeedLoop
from kilnd.bus.memory import MemoryPublisher
from kilnd.config import ConfigError, parse_config
from kilnd.config.examples import example_path
from kilnd.config.load import _read_with_extends
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.runtime.backends import load_backend
from kilnd.tasks.drive import DriveTask
from kilnd.tools.check_config import main as check_config

J_EQ = 0.1590 + 6.38 / (112 / 12) ** 2
KT = 3.0291
RATES = {"lab-kiln": (1000.0, 5.0, 10.0), "bench": (100.0, 2.0, 4.0)}  # rate, crossover, tracking loop


def config_data(name: str) -> dict:
    data = _read_with_extends(example_path(name))
    data["backend"] = {"kind": "sim"}  # the bench's devices, simulated in-process
    return data


# ---------------------------------------------------------------------------------------------
# the transfer functions are those of the code
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("feedback", ["rate", "omega"])
@pytest.mark.parametrize("f_hz", [0.5, 3.0, 12.0])
def test_the_feedback_transfer_function_is_the_estimators(feedback, f_hz):
    """A sinusoidal shaft angle through EncoderSpeedEstimator (and the filter): amplitude and
    phase of what the PI would be fed match Y(z) F(z)."""
    fs, fe = 1000.0, 10.0
    dt = 1.0 / fs
    loop = SpeedLoop(J_EQ, KT, 1.0, 1.0, dt, fe, feedback=feedback, filter_hz=50.0 if feedback == "rate" else None)
    cpr = 1 << 20  # fine enough that quantisation does not matter here
    est = EncoderSpeedEstimator(cpr, fe)
    filt = SpeedFilter(50.0)
    est.reset(0)
    w = 2 * math.pi * f_hz
    amp = 0.05  # rad
    n = int(round(20.0 / f_hz * fs))
    out = np.empty(n)
    for k in range(n):
        theta = amp * math.sin(w * (k + 1) * dt)
        est.step(round(theta / (2 * math.pi) * cpr), dt)
        out[k] = filt.step(est.rate, dt) if feedback == "rate" else est.omega
    t = (np.arange(n) + 1) * dt
    late = t > 10.0 / f_hz
    basis = np.column_stack([np.sin(w * t[late]), np.cos(w * t[late])])
    (a, b), *_ = np.linalg.lstsq(basis, out[late], rcond=None)
    measured = (a + 1j * b) / amp  # out = |G| amp sin(w t + arg G) = a sin + b cos
    expected = complex(loop.feedback_response(np.array([w]))[0])
    assert abs(measured - expected) < 1e-4 * abs(expected)


def test_the_speed_filter_has_its_exact_pole_at_any_dt():
    f = SpeedFilter(10.0)
    f.reset(0.0)
    assert f.step(1.0, 0.01) == pytest.approx(1.0 - math.exp(-2 * math.pi * 10.0 * 0.01))
    f.reset(0.0)
    assert 0.0 < f.step(1.0, 5.0) <= 1.0  # an overrun's long dt: it settles, it does not overshoot
    with pytest.raises(ValueError):
        SpeedFilter(0.0)


# ---------------------------------------------------------------------------------------------
# margins, and the config check
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lab-kiln", "bench"])
def test_the_shipped_speed_loops_keep_45_degrees_the_old_feedback_did_not(name):
    fs, fc, fe = RATES[name]
    kp, ki = speed_pi_gains(J_EQ, KT, fc)
    rate = SpeedLoop(J_EQ, KT, kp, ki, 1 / fs, fe, filter_hz=5 * fe, current_crossover_hz=1000.0).margins()
    omega = SpeedLoop(J_EQ, KT, kp, ki, 1 / fs, fe, feedback="omega", current_crossover_hz=1000.0).margins()
    assert rate.phase_margin_deg >= 50.0 and rate.gain_margin_db >= 10.0
    assert 20.0 < omega.phase_margin_deg < 30.0  # what the PI fed the tracking loop's speed had
    cfg = parse_config(config_data(name))
    assert cfg.drive.speed_loop(fs).margins() == rate


def test_a_speed_loop_without_margin_is_refused_with_a_fix_that_works():
    data = config_data("lab-kiln")
    data["drive"]["speed_feedback"] = "omega"
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    (msg,) = exc.value.errors
    assert msg.startswith("drive.speed_crossover_hz: the speed loop through the encoder's tracking loop")
    assert "26 deg of phase margin" in msg and 'speed_feedback = "rate"' in msg
    # The crossover it names keeps 45 deg with this feedback.
    fc = float(msg.split("speed_crossover_hz <= ")[1].split(" Hz")[0])
    assert 1.0 < fc < 5.0
    data["drive"]["speed_crossover_hz"] = fc
    assert parse_config(data).drive.speed_loop(1000.0).margins().phase_margin_deg >= 45.0
    # Crossover and tracking loop too close together is refused with the rate feedback too.
    data = config_data("lab-kiln")
    data["drive"]["speed_crossover_hz"] = 20.0
    data["loop"]["drive"] = {"rate_hz": 1000.0}
    with pytest.raises(ConfigError, match=r"speed_crossover_hz.*phase margin.*encoder_bandwidth_hz above 10 Hz"):
        parse_config(data)


def test_check_config_prints_the_speed_loop_margin(capsys):
    assert check_config([str(example_path("lab-kiln"))]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "speed loop" in x)
    assert "phase margin 58 deg, crossover 5.7 Hz" in line and "feedback rate through a 50 Hz low-pass" in line


# ---------------------------------------------------------------------------------------------
# closed loop through the estimator, on the simulated drive
# ---------------------------------------------------------------------------------------------
def run_drive(name: str, t_end: float, *, omega_feedback: bool = False, **drive):
    """DriveTask on the in-process simulated drive on virtual time; returns (t, kiln rpm, i_ref)."""
    data = config_data(name)
    data["drive"].update(drive)
    cfg = parse_config(data)
    if omega_feedback:  # the old design, which the config check refuses: bypass it
        cfg = cfg.model_copy(update={"drive": cfg.drive.model_copy(update={"speed_feedback": "omega"})})
    d_in, d_out = cfg.drive_points()
    backend = load_backend(cfg)
    task = DriveTask(cfg.drive_part(), backend.hardware("drive", d_in, d_out), MemoryPublisher())
    plant = backend.drive.plant
    clock, never = VirtualClock(), threading.Event()
    runner = TaskRunner(task, clock)
    task.start(clock.now())
    runner.begin(clock.now())
    rows = []
    while runner.deadline <= t_end:
        clock.sleep_until(runner.deadline, never)
        runner.cycle()
        rows.append((clock.now(), plant.kiln_rpm, task.i_ref))
    return np.array(rows).T


def overshoot(name: str, **kw) -> float:
    t_step, ref0, ref1 = 5.0, 1.9, 2.09  # a 10 % step, unramped
    t, rpm, _ = run_drive(
        name, t_step + 4.0, speed_ref_profile=[[0.0, ref0], [t_step, ref1]], speed_ramp_rpm_per_s=1000.0, **kw
    )
    before = rpm[(t > t_step - 1.0) & (t < t_step)].mean()
    assert abs(before - ref0) < 0.02 * ref0  # settled at the first reference
    return float((rpm[t >= t_step].max() - ref1) / (ref1 - before))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lab-kiln", "bench"])
def test_an_unramped_10_percent_step_overshoots_at_most_25_percent(name):
    assert overshoot(name) <= 0.25
    assert overshoot(name, omega_feedback=True) > 0.5  # the PI fed the tracking loop's speed
    # The setpoint weight takes most of what is left out, the loop unchanged.
    assert overshoot(name, speed_setpoint_weight=0.5) < 0.05


@pytest.mark.slow
def test_the_eccentric_load_is_rejected_as_well_as_before():
    """The lab kiln's eccentric potting and burden noise at a constant 1.9 rpm: the speed error
    is no larger than with the old feedback (same integral gain), the current reference's noise
    stays a small part of the rated current."""
    errs = {}
    for omega in (False, True):
        t, rpm, i_ref = run_drive("lab-kiln", 35.0, omega_feedback=omega, speed_ramp_rpm_per_s=1000.0)
        late = t > 3.0
        errs[omega] = np.sqrt(np.mean((rpm[late] / 1.9 - 1.0) ** 2))
        if not omega:
            noise = np.std(np.diff(i_ref[late])) / math.sqrt(2.0)
            assert noise < 0.02 * 3.0 / KT  # 2 % of the rated current
    assert errs[False] < 0.002 and errs[False] < 1.05 * errs[True]


def test_the_setpoint_weight_is_bumpless_and_leaves_the_loop_alone():
    kp, ki = speed_pi_gains(J_EQ, KT, 5.0)
    ctl = CascadeSpeedController(PI(kp, ki, -5.0, 5.0), None, KT, KT, setpoint_weight=0.5)
    ctl.reset(i_ref=0.7, omega=1.8)
    assert ctl.step_speed(1.8, 1.8, 1e-3) == pytest.approx(0.7)  # no bump at the start
    # The same error in the speed (a load disturbance) gets the full kp; a reference step half.
    a = ctl.step_speed(1.8, 1.7, 1e-3) - 0.7
    ctl.reset(i_ref=0.7, omega=1.8)
    b = ctl.step_speed(1.9, 1.8, 1e-3) - 0.7
    assert a == pytest.approx(kp * 0.1) and b == pytest.approx(0.5 * kp * 0.1)  # the integral acts next
    with pytest.raises(ValueError):
        CascadeSpeedController(PI(kp, ki, -5.0, 5.0), None, KT, KT, setpoint_weight=1.5)
