"""The whole daemon on the in-process simulated kiln, on virtual time: the drive follows its
reference, the virtual sensors track the plant's ground truth, nothing is published bad."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.runtime.daemon import Daemon


def lab(**sim):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["sim"].update(sim)
    return data


def run(data, seconds):
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(parse_config(data), pub, clock=VirtualClock())
    daemon.run(seconds)
    return daemon, pub


def series(pub, key):
    h = pub.history[key]
    return np.array([t for t, _, _ in h]), np.array([np.nan if v is None else v for _, v, _ in h])


@pytest.fixture(scope="module")
def lab_run():
    return run(lab(), 20.0)


def test_drive_ramps_to_the_speed_reference_and_holds_it(lab_run):
    daemon, pub = lab_run
    t, speed = series(pub, "drive/speed")
    _, true_speed = series(pub, "sim/drive/speed")
    ref = daemon.cfg.drive.speed_ref_rpm
    late = t > t[0] + 10.0  # the 0.5 rpm/s ramp takes 3.8 s
    assert np.all(np.abs(true_speed[late] - ref) < 0.02 * ref)
    assert np.all(np.abs(speed[late] - true_speed[late]) < 0.02 * ref)  # the encoder estimate
    assert np.max(true_speed) < 1.05 * ref  # no large overshoot through the ramp


def test_torque_observer_tracks_the_varying_load(lab_run):
    _, pub = lab_run
    t, hat = series(pub, "drive/torque_hat")
    _, true = series(pub, "sim/drive/torque")
    rel = t - t[0]
    rated = 3.0
    # The load varies by +-0.5 N m with the kiln's eccentricity (one turn in 32 s) and burden
    # noise; once the ramp is over, torque_hat follows it within 1 % of the rated torque (RMS).
    steady = rel > 8.0
    assert np.std(true[steady]) > 0.1  # there is something to track
    assert np.sqrt(np.mean((hat[steady] - true[steady]) ** 2)) < 0.01 * rated
    assert abs(np.mean(hat[steady]) - np.mean(true[steady])) < 0.002 * rated


def test_every_slice_publishes_virtual_sensors_close_to_ground_truth(lab_run):
    daemon, pub = lab_run
    err_t1, err_q, q_true = [], [], []
    for n in range(1, 11):
        _, t1_hat = series(pub, f"thermal/slice/{n}/t1_hat")
        _, t1 = series(pub, f"sim/thermal/slice/{n}/t1")
        _, q_hat = series(pub, f"thermal/slice/{n}/q_hat")
        _, q = series(pub, f"sim/thermal/slice/{n}/q")
        assert len(t1_hat) >= 20 and np.all(np.isfinite(t1_hat)) and np.all(np.isfinite(q_hat))
        err_t1.append(t1_hat - t1)
        err_q.append(q_hat - q)
        q_true.append(q)
        assert pub.latest[f"thermal/slice/{n}/t1_hat"]["quality"] == "uncertain"  # still settling
    err_t1, err_q, q_true = map(np.array, (err_t1, err_q, q_true))
    # Hot start at the steady state, 0.5 degC thermocouple noise. T1 hat's noise is about
    # R1 C2 (k1 + 1) x 0.5 degC = 7.5 degC with the lab gains; q hat's about 40 W of ~500 W.
    assert np.sqrt(np.mean(err_t1**2)) < 10.0
    assert abs(np.mean(err_t1)) < 3.0
    assert np.sqrt(np.mean(err_q**2)) < 0.1 * np.mean(q_true)
    assert abs(np.mean(err_q)) < 0.03 * np.mean(q_true)


def test_measured_signals_are_good_and_carry_units(lab_run):
    _, pub = lab_run
    for key, unit in (
        ("thermal/slice/3/t2", "degC"),
        ("burner/fuel_flow", "SLPM"),
        ("drive/armature_current", "A"),
        ("drive/speed", "rpm"),
    ):
        s = pub.latest[key]
        assert s["quality"] == "good" and s["unit"] == unit, key
    fuel = pub.value("burner/fuel_flow")
    assert fuel == pytest.approx(18.0, abs=0.5)  # lab config's fuel profile at t < 1800 s
    assert pub.value("burner/heat_rate") == pytest.approx(fuel * 597.0, rel=1e-9)


def test_loop_statistics_are_published_for_both_tasks(lab_run):
    daemon, pub = lab_run
    drive = pub.latest["status/loop/drive"]
    thermal = pub.latest["status/loop/thermal"]
    assert drive["cycles"] == pytest.approx(20_001, abs=2)
    assert thermal["cycles"] == 21
    assert drive["errors"] == 0 and thermal["errors"] == 0


@pytest.mark.slow
def test_a_cold_start_heats_up_and_the_observer_follows():
    # Ambient start with the burner on: T1 rises fastest; T1 hat must follow from the outer
    # thermocouples. Only the thermal task runs, so that four hours of virtual time take seconds.
    from kilnd.loop.runner import TaskRunner
    from kilnd.loop.scheduler import VirtualScheduler
    from kilnd.runtime.backends import load_backend
    from kilnd.tasks.thermal import ThermalTask

    data = lab(start="ambient", tc_noise_c=0.0)
    data["loop"]["thermal"]["rate_hz"] = 0.1
    cfg = parse_config(data)
    pub = MemoryPublisher(keep_history=True)
    hw = load_backend(cfg).hardware("thermal", cfg.thermal_points(), [])
    clock = VirtualClock()
    VirtualScheduler([TaskRunner(ThermalTask(cfg.thermal_part(), hw, pub), clock)], clock).run(4 * 3600.0)
    _, t1_hat = series(pub, "thermal/slice/3/t1_hat")
    _, t1 = series(pub, "sim/thermal/slice/3/t1")
    assert t1[-1] > 300.0  # the kiln did heat up
    assert abs(t1_hat[-1] - t1[-1]) < 0.1 * (t1[-1] - 25.0)


@pytest.mark.parametrize("hot_above_c", [20.0, 5000.0])
def test_the_drive_sees_the_thermal_tasks_kiln_temperature(hot_above_c):
    data = lab()
    data["drive"].setdefault("safe_state", {})["hot_above_c"] = hot_above_c
    daemon, pub = run(data, 3.0)
    hottest = daemon.thermal.hottest_c
    assert 20.0 < hottest < 5000.0  # known: the thermal task has read the thermocouples
    # Unknown would count as hot: only the thermal task's temperature makes this kiln cold.
    assert pub.latest["status/drive"]["hot"] is (hot_above_c < hottest)
    assert daemon.drive.modes.hot is (hot_above_c < hottest)


def test_stop_writes_the_safe_drive_output(lab_run):
    daemon, pub = lab_run
    # The drive was turning and commanding current; stop() wrote zero current.
    _, i_ref = series(pub, "drive/current_ref")
    assert np.abs(i_ref).max() > 0.05
    assert daemon.backend.drive.command == 0.0


def test_ground_truth_can_be_left_off_the_bus():
    data = lab()
    data["zenoh"]["publish_sim_truth"] = False
    _, pub = run(data, 1.0)
    assert "drive/torque_hat" in pub.latest and "thermal/slice/1/t1_hat" in pub.latest
    assert not [k for k in pub.latest if k.startswith("sim/")]


def test_the_daemon_closing_the_current_loop_also_follows_the_reference():
    data = lab()
    data["drive"].update(
        current_loop="daemon",
        current_crossover_hz=50.0,
        command={"device": "t7", "channel": "DAC0", "full_scale": 90.0, "full_scale_v": 2.5, "zero_v": 2.5},
    )
    daemon, pub = run(data, 12.0)
    assert not daemon.backend.drive.plant.current_mode  # the simulated amplifier takes volts
    t, true_speed = series(pub, "sim/drive/speed")
    late = t > t[0] + 8.0
    assert np.all(np.abs(true_speed[late] - 1.9) < 0.02 * 1.9)


def test_the_drive_follows_a_speed_reference_profile():
    data = lab()
    data["drive"]["speed_ref_profile"] = [[0.0, 1.8], [8.0, 2.0]]
    daemon, pub = run(data, 16.0)
    t, ref = series(pub, "drive/speed_ref")
    _, true_speed = series(pub, "sim/drive/speed")
    rel = t - t[0]
    assert np.all(np.abs(true_speed[(rel > 5) & (rel < 8)] - 1.8) < 0.02 * 1.8)
    assert np.all(np.abs(true_speed[rel > 13] - 2.0) < 0.02 * 2.0)
    assert np.all(ref[rel > 8.5] > 1.8)  # the ramp limiter took the step at 0.5 rpm/s


def test_a_restart_on_a_turning_kiln_is_bumpless():
    from kilnd.loop.runner import TaskRunner
    from kilnd.loop.scheduler import VirtualScheduler
    from kilnd.runtime.backends import load_backend
    from kilnd.tasks.drive import DriveTask

    cfg = parse_config(lab())
    backend = load_backend(cfg)
    clock = VirtualClock()
    d_in, d_out = cfg.drive_points()

    def drive_run(seconds):
        pub = MemoryPublisher(keep_history=True)
        task = DriveTask(cfg.drive_part(), backend.hardware("drive", d_in, d_out), pub)
        VirtualScheduler([TaskRunner(task, clock)], clock).run(seconds)
        return pub

    drive_run(8.0)  # the kiln is up to speed
    plant = backend.drive.plant
    # Stopping wrote zero current: the kiln coasts. Restart at once, as systemd would.
    assert plant.kiln_rpm > 1.5
    pub = drive_run(3.0)
    _, speed = series(pub, "sim/drive/speed")
    # No reversal and no dip to a standstill: the new daemon picks the kiln up where it is.
    assert speed.min() > 1.5 and speed[-1] == pytest.approx(1.9, abs=0.05)


@pytest.mark.slow
def test_the_kalman_alternative_tracks_the_plant_and_publishes_its_std():
    data = lab(start="ambient")
    data["thermal"].update(method="kalman", kalman={"q_heat": 3.0, "sigma_tc_c": 0.5}, settle_s=0.0)
    data["drive"].update(torque_method="kalman", torque_kalman={"sigma_omega": 0.02, "q_torque": 0.05})
    data["loop"]["thermal"]["rate_hz"] = 0.1
    # Only the thermal task for a long heat-up, on virtual time.
    from kilnd.loop.runner import TaskRunner
    from kilnd.loop.scheduler import VirtualScheduler
    from kilnd.runtime.backends import load_backend
    from kilnd.tasks.drive import DriveTask
    from kilnd.tasks.thermal import ThermalTask

    cfg = parse_config(data)
    backend = load_backend(cfg)
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    VirtualScheduler(
        [
            TaskRunner(
                ThermalTask(cfg.thermal_part(), backend.hardware("thermal", cfg.thermal_points(), []), pub), clock
            )
        ],
        clock,
    ).run(3 * 3600.0)
    t, t1_hat = series(pub, "thermal/slice/3/t1_hat")
    _, t1 = series(pub, "sim/thermal/slice/3/t1")
    late = t > t[0] + 1800.0  # the filter's own target: within 20 degC in 30 min of a cold start
    assert np.all(np.abs(t1_hat[late] - t1[late]) < 20.0)
    assert np.sqrt(np.mean((t1_hat[late] - t1[late]) ** 2)) < 5.0
    sample = pub.latest["thermal/slice/3/t1_hat"]
    assert 0.0 < sample["std"] < 10.0 and pub.latest["thermal/slice/3/q_hat"]["std"] > 0.0

    d_in, d_out = cfg.drive_points()
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    VirtualScheduler(
        [TaskRunner(DriveTask(cfg.drive_part(), backend.hardware("drive", d_in, d_out), pub), clock)], clock
    ).run(12.0)
    t, hat = series(pub, "drive/torque_hat")
    _, true = series(pub, "sim/drive/torque")
    steady = t > t[0] + 8.0
    assert np.sqrt(np.mean((hat[steady] - true[steady]) ** 2)) < 0.02 * 3.0
    assert pub.latest["drive/torque_hat"]["std"] > 0.0
