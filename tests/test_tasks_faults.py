"""Tasks under input faults, with test hardware that breaks the simulated kiln's readings on
purpose: bad inputs degrade what is derived from them, and nothing else."""

from __future__ import annotations

import tomllib

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import load_backend
from kilnd.signals.quality import Quality
from kilnd.tasks.drive import DriveTask
from kilnd.tasks.thermal import ThermalTask

BAD = int(Quality.BAD)


class Breaking:
    """Wraps a task's simulated hardware; from `t_fail` on, the named points read BAD."""

    def __init__(self, hw, signals: set[str], t_fail: float) -> None:
        self.hw, self.signals, self.t_fail = hw, signals, t_fail
        self.truth = hw.truth

    def open(self):
        self.hw.open()

    def read(self, t, dt, image):
        self.hw.read(t, dt, image)
        if t >= self.t_fail:
            for i, p in enumerate(image.inputs):
                if p.signal in self.signals:
                    image.quality[i] = BAD
                    image.value[i] = float("nan")

    def write(self, t, dt, image):
        self.hw.write(t, dt, image)

    def close(self):
        self.hw.close()

    def health(self):
        return self.hw.health()


def config(**thermal):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["thermal"].update(thermal)
    return parse_config(data)


def run(task, seconds):
    clock = VirtualClock()
    VirtualScheduler([TaskRunner(task, clock)], clock).run(seconds)


def qualities(pub, key):
    return [q for _, _, q in pub.history[key]]


def test_an_open_thermocouple_makes_its_slice_uncertain_then_bad_and_spares_the_others():
    cfg = config(settle_s=0.0, max_hold_s=20.0)
    hw = Breaking(load_backend(cfg).hardware("thermal", cfg.thermal_points(), []), {"thermal/slice/2/t2"}, t_fail=10.0)
    pub = MemoryPublisher(keep_history=True)
    run(ThermalTask(cfg.thermal_part(), hw, pub), 60.0)
    q2 = qualities(pub, "thermal/slice/2/t1_hat")
    # t = 0..9 good; from 10 s the last good T2 (of t = 9 s) is held: uncertain; 20 s later, bad.
    assert q2[:10] == ["good"] * 10
    assert set(q2[10:30]) == {"uncertain"}
    assert set(q2[30:]) == {"bad"}
    assert qualities(pub, "thermal/slice/2/t2")[12] == "bad"
    for n in (1, 3, 10):
        assert set(qualities(pub, f"thermal/slice/{n}/t1_hat")) == {"good"}
        assert set(qualities(pub, f"thermal/slice/{n}/q_hat")) == {"good"}
    # The held value keeps the estimate finite and near where it was.
    values = [v for _, v, _ in pub.history["thermal/slice/2/t1_hat"]]
    assert abs(values[25] - values[9]) < 30.0


def test_a_shell_thermocouple_failure_does_not_touch_the_virtual_sensors():
    cfg = config(settle_s=0.0)
    hw = Breaking(
        load_backend(cfg).hardware("thermal", cfg.thermal_points(), []),
        {"thermal/slice/4/t4", "thermal/slice/4/t1"},
        t_fail=0.0,
    )
    pub = MemoryPublisher(keep_history=True)
    run(ThermalTask(cfg.thermal_part(), hw, pub), 10.0)
    assert set(qualities(pub, "thermal/slice/4/t1_hat")) == {"good"}  # T4 and T1 are not inputs
    assert set(qualities(pub, "thermal/slice/4/t4")) == {"bad"}


def test_an_encoder_failure_marks_speed_and_torque_bad_and_holds_the_command():
    cfg = config()
    d_in, d_out = cfg.drive_points()
    hw = Breaking(load_backend(cfg).hardware("drive", d_in, d_out), {"drive/encoder_count"}, t_fail=6.0)
    pub = MemoryPublisher(keep_history=True)
    task = DriveTask(cfg.drive_part(), hw, pub)
    run(task, 8.0)
    h = pub.history
    late = [(t, q) for (t, _, q) in h["drive/torque_hat"] if t - h["drive/torque_hat"][0][0] > 6.05]
    assert late and {q for _, q in late} == {"bad"}
    assert {q for t, _, q in h["drive/speed"] if t - h["drive/speed"][0][0] > 6.05} == {"bad"}
    cmds = [v for t, v, _ in h["drive/current_ref"] if t - h["drive/current_ref"][0][0] > 6.05]
    assert len(set(cmds)) == 1  # held, not integrating on a frozen speed


def test_a_current_sensor_failure_with_the_daemon_current_loop_commands_zero_current():
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["drive"].update(
        current_loop="daemon",
        current_crossover_hz=50.0,
        command={"device": "t7", "channel": "DAC0", "full_scale": 90.0, "full_scale_v": 2.5, "zero_v": 2.5},
    )
    cfg = parse_config(data)
    d_in, d_out = cfg.drive_points()
    backend = load_backend(cfg)
    hw = Breaking(backend.hardware("drive", d_in, d_out), {"drive/armature_current"}, t_fail=6.0)
    pub = MemoryPublisher(keep_history=True)
    run(DriveTask(cfg.drive_part(), hw, pub), 7.0)
    plant = backend.drive.plant
    # Commanding the back-EMF leaves (almost) no armature current: no wind-up, no full-torque swing.
    assert abs(plant.i_a) < 0.1 and abs(plant.kiln_rpm) < 2.5


class Window(Breaking):
    """Breaking, with the points back from `t_back` on; records the drive's sensor alarm at each read."""

    def __init__(self, hw, signals, t_fail, t_back, task_alarm) -> None:
        super().__init__(hw, signals, t_fail)
        self.t_back, self.task_alarm, self.seen = t_back, task_alarm, []

    def read(self, t, dt, image):
        if t >= self.t_back:
            self.t_fail = float("inf")
        alarm = self.task_alarm()
        if alarm is not None:
            self.seen.append((t, alarm.active, alarm.state))
        super().read(t, dt, image)


def test_a_drive_sensor_alarm_goes_active_while_its_input_is_bad_and_returns_after_it():
    cfg = config()
    d_in, d_out = cfg.drive_points()
    name = "sensor/drive/armature_current"
    box: list[DriveTask] = []
    hw = Window(
        load_backend(cfg).hardware("drive", d_in, d_out),
        {"drive/armature_current"},
        t_fail=6.0,
        t_back=9.0,
        task_alarm=lambda: box[0].alarms.alarms[name] if box else None,
    )
    task = DriveTask(cfg.drive_part(), hw, MemoryPublisher())
    box.append(task)
    alarm = task.alarms.alarms[name]
    assert alarm.delay_s == 2.0 and not alarm.latch  # the shipped config's
    run(task, 11.0)
    t0 = hw.seen[0][0]

    def states(lo, hi):
        return {(a, s) for t, a, s in hw.seen if lo <= t - t0 < hi}

    assert states(0.0, 8.0) == {(False, "normal")}  # good, then bad for less than its delay
    assert states(8.1, 9.0) == {(True, "unack")}
    assert states(9.1, 11.0) == {(False, "normal")}  # not latched: back to normal with its input
