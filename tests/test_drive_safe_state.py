"""The drive's modes and safe state (kilnd.tasks.drive_modes) on the simulated kiln: a lost
encoder or armature current, or repeated overruns, make a hot kiln creep and a cold one stop;
operators can stop it, and leave the safe state only once the cause is gone."""

from __future__ import annotations

import math
import threading
import tomllib

import pytest
from test_tasks_faults import Breaking

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.operator.commands import ModeCommand, SpeedCommand
from kilnd.runtime.backends import load_backend
from kilnd.tasks.drive import DriveTask

CREEP = 0.3


def setup(broken=(), t_fail=1e9, temperature=None, **drive):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["drive"].update(drive)
    data["drive"]["safe_state"] = {"creep_rpm": CREEP, "hot_above_c": 150.0, "stale_s": 0.2, "max_overrun_s": 1.0}
    cfg = parse_config(data)
    d_in, d_out = cfg.drive_points()
    backend = load_backend(cfg)
    hw = Breaking(backend.hardware("drive", d_in, d_out), set(broken), t_fail)
    pub = MemoryPublisher(keep_history=True)
    task = DriveTask(cfg.drive_part(), hw, pub)
    if temperature is not None:
        task.kiln.hottest_c = temperature  # as the thermal task would have it
    return task, backend.drive.plant, Stepper(task)


class Stepper:
    """Runs one task on virtual time up to an absolute time, as often as a test likes."""

    def __init__(self, task) -> None:
        self.task = task
        self.clock = VirtualClock()
        self.runner = TaskRunner(task, self.clock)
        self._never = threading.Event()
        task.start(self.clock.now())
        self.runner.begin(self.clock.now())

    def run(self, until: float) -> None:
        while self.runner.deadline <= until:
            self.clock.sleep_until(self.runner.deadline, self._never)
            self.runner.cycle()

    def overrun(self, since: float, until: float = math.inf) -> None:
        """Each cycle that starts in [since, until) takes 1.5 periods (its read does): an
        overrun every cycle, which the runner counts and the drive task sees."""
        hw, clock, spend = self.task.hw, self.clock, 1.5 * self.task.period
        read = hw.read

        def slow_read(t, dt, image):
            read(t, dt, image)
            if since <= t < until:
                clock.advance(spend)

        hw.read = slow_read


class Window(Breaking):
    """Breaks the named points from t_fail until t_back."""

    def __init__(self, hw, signals, t_fail, t_back):
        super().__init__(hw, signals, t_fail)
        self.t_back = t_back

    def read(self, t, dt, image):
        if t < self.t_back:
            return super().read(t, dt, image)
        self.hw.read(t, dt, image)


@pytest.mark.slow
def test_a_lost_encoder_coasts_the_kiln_and_a_hot_kiln_creeps_once_it_is_back():
    task, plant, sched = setup(temperature=900.0)
    task.hw = Window(task.hw.hw, {"drive/encoder_count"}, 8.0, 30.0)
    sched.run(8.0)
    assert abs(plant.kiln_rpm - 1.9) < 0.1
    held = task.command
    sched.run(8.15)
    assert task.modes.safe_reason is None and task.command == held  # held within stale_s
    sched.run(29.0)
    # Blind, creep is not safe (a held current runs this kiln away, the model stalls it): the
    # drive coasts, and says why.
    assert task.modes.safe_reason == "encoder bad" and task.modes.mode == "stop"
    assert task.command == 0.0 and plant.kiln_rpm < 0.05
    assert task.q_speed == 2  # the model's speed is no measurement
    sched.run(60.0)  # the encoder is back: bumpless re-lock, then closed-loop creep (hot kiln)
    assert task.modes.mode == "creep" and abs(plant.kiln_rpm - CREEP) < 0.05
    assert task.modes.safe_reason == "encoder bad"  # latched until an operator says otherwise


@pytest.mark.slow
def test_a_lost_encoder_on_a_cold_kiln_coasts_it():
    task, plant, sched = setup({"drive/encoder_count"}, t_fail=5.0, temperature=40.0)
    sched.run(25.0)
    assert task.modes.mode == "stop" and task.coasting
    assert task.command == 0.0 and abs(plant.kiln_rpm) < 0.1


@pytest.mark.slow
def test_unknown_kiln_temperature_counts_as_hot():
    task, plant, sched = setup({"drive/armature_current"}, t_fail=5.0)  # no thermal task wired
    sched.run(20.0)
    assert task.modes.safe_reason == "armature current bad" and task.modes.mode == "creep"
    assert abs(plant.kiln_rpm - CREEP) < 0.05  # the encoder still closes the loop


def test_a_second_of_overruns_puts_the_drive_in_its_safe_state():
    task, plant, sched = setup(temperature=900.0)
    sched.run(5.0)
    sched.overrun(since=5.0)  # overrunning from here on (wall time counts)
    sched.run(5.9)
    assert task.modes.safe_reason is None
    sched.run(6.1)
    assert task.modes.safe_reason == "overrunning" and task.modes.mode == "creep"


def test_the_safe_state_is_left_only_by_an_operator_once_the_cause_is_gone():
    task, plant, sched = setup(temperature=900.0)
    sched.overrun(since=2.5, until=4.0)
    sched.run(4.0)
    assert task.modes.refuse_mode("auto") is not None  # cause still present
    assert task.modes.refuse_speed() is not None
    assert task.modes.refuse_mode("stop") is None  # an explicit stop is always possible
    sched.run(5.0)  # on time since 4.0
    assert task.modes.safe_reason is not None  # latched
    task._apply(ModeCommand(id="m1", mode="auto"))
    assert task.modes.safe_reason is None and task.modes.mode == "auto"


@pytest.mark.slow
def test_an_operator_stop_on_a_hot_kiln_in_safe_state_is_obeyed():
    task, plant, sched = setup({"drive/armature_current"}, t_fail=3.0, temperature=900.0)
    sched.run(8.0)
    assert task.modes.mode == "creep"
    task._apply(ModeCommand(id="s", mode="stop"))
    sched.run(20.0)
    assert task.modes.mode == "stop" and abs(plant.kiln_rpm) < 0.05


@pytest.mark.slow
def test_modes_stop_then_manual_is_bumpless_and_creep_refuses_setpoints():
    task, plant, sched = setup(temperature=900.0)
    sched.run(6.0)
    task._apply(ModeCommand(id="a", mode="stop"))
    sched.run(14.0)  # 1.9 rpm at 0.5 rpm/s: ~4 s to zero, then held at standstill
    assert task.speed_ref == 0.0 and abs(plant.kiln_rpm) < 0.05
    sched.run(40.0)
    assert abs(plant.kiln_rpm) < 0.05  # held: the eccentric load does not roll it back
    task._apply(ModeCommand(id="b", mode="manual"))
    assert task.setpoint_rpm == 0.0  # manual starts from where the drive is
    task._apply(SpeedCommand(id="c", speed_rpm=1.0))
    sched.run(48.0)
    assert abs(plant.kiln_rpm - 1.0) < 0.05
    task._apply(ModeCommand(id="d", mode="creep"))
    assert task.modes.refuse_speed() is not None
    sched.run(54.0)
    assert abs(plant.kiln_rpm - CREEP) < 0.05


def test_a_speed_setpoint_in_auto_switches_to_manual():
    task, plant, sched = setup(temperature=900.0)
    sched.run(3.0)
    task._apply(SpeedCommand(id="x", speed_rpm=2.2))
    assert task.modes.mode == "manual" and task.setpoint_rpm == 2.2


def test_an_encoder_not_yet_connected_at_start_is_not_a_lost_encoder():
    task, plant, sched = setup({"drive/encoder_count"}, t_fail=0.0, temperature=900.0)
    sched.run(3.0)
    assert task.modes.safe_reason is None and task.modes.mode == "auto"


class Flicker(Breaking):
    """The encoder reads BAD one cycle in every ``every`` from t_fail on."""

    def __init__(self, hw, every, t_fail):
        super().__init__(hw, {"drive/encoder_count"}, t_fail)
        self.every, self.k = every, 0

    def read(self, t, dt, image):
        self.hw.read(t, dt, image)
        self.k += 1
        if t >= self.t_fail and self.k % self.every == 0:
            for i, p in enumerate(image.inputs):
                if p.signal in self.signals:
                    image.quality[i] = 2
                    image.value[i] = float("nan")


@pytest.mark.slow
def test_an_encoder_that_drops_single_samples_is_ridden_through():
    task, plant, sched = setup(temperature=900.0)
    task.hw = Flicker(task.hw.hw, every=30, t_fail=3.0)
    sched.run(20.0)
    assert abs(plant.kiln_rpm - 1.9) < 0.1  # no runaway, no re-lock every gap
    assert task.modes.safe_reason is None and task._started


def test_an_operator_stop_survives_a_later_fault():
    task, plant, sched = setup(temperature=900.0)
    sched.run(3.0)
    task._apply(ModeCommand(id="s", mode="stop"))
    sched.run(12.0)
    sched.overrun(since=12.0)
    sched.run(14.0)
    assert task.modes.safe_reason == "overrunning" and task.modes.mode == "stop"
    assert abs(plant.kiln_rpm) < 0.05


def test_an_operator_creep_on_a_cold_kiln_in_safe_state_is_kept():
    task, plant, sched = setup({"drive/armature_current"}, t_fail=3.0, temperature=40.0)
    sched.run(6.0)
    assert task.modes.mode == "stop"
    task._apply(ModeCommand(id="c", mode="creep"))
    sched.run(16.0)
    assert task.modes.mode == "creep" and abs(plant.kiln_rpm - CREEP) < 0.05


def test_hot_and_cold_have_hysteresis():
    task, plant, sched = setup({"drive/armature_current"}, t_fail=3.0, temperature=160.0)
    sched.run(5.0)
    assert task.modes.mode == "creep"
    task.kiln.hottest_c = 140.0  # below 150, but not 20 below: still hot
    sched.run(6.0)
    assert task.modes.mode == "creep"
    task.kiln.hottest_c = 125.0
    sched.run(7.0)
    assert task.modes.mode == "stop"


def test_a_sensor_never_good_counts_as_lost_after_the_start_up_grace():
    task, plant, sched = setup({"drive/armature_current"}, t_fail=0.0, temperature=900.0)
    sched.run(9.0)
    assert task.modes.safe_reason is None
    sched.run(11.0)
    assert task.modes.safe_reason == "armature current bad"


def test_retuning_the_torque_gain_does_not_jump_the_estimate():
    from kilnd.operator.commands import TuneCommand

    # From k1 = 39 to 120: the proportional gain tripled (the test's noise bound is for that).
    task, plant, sched = setup(temperature=900.0, torque_observer={"k1": 39.0, "k2": 0.0, "tau_s": 0.1})
    sched.run(5.0)
    before = task.torque_hat
    task._apply(TuneCommand(id="k", name="drive.torque_observer.k1", value=120.0))
    sched.run(5.002)
    assert abs(task.torque_hat - before) < 0.05 * abs(before) + 0.01


def test_overrunning_from_the_first_cycle_is_timed_from_the_first_cycle():
    task, plant, sched = setup(temperature=900.0)
    sched.overrun(since=0.0)
    sched.run(0.5)
    assert task.modes.safe_reason is None
    sched.run(1.2)
    assert task.modes.safe_reason == "overrunning"


class Restarting(Breaking):
    """The encoder is lost for one cycle at t_fail and comes back counting from zero (a device
    reopened after a lost reply restarts its counter)."""

    def __init__(self, hw, t_fail):
        super().__init__(hw, {"drive/encoder_count"}, t_fail)
        self.offset = None

    def read(self, t, dt, image):
        self.hw.read(t, dt, image)
        i = [p.signal for p in image.inputs].index("drive/encoder_count")
        if self.offset is None and t >= self.t_fail:
            self.offset = image.value[i]
            image.quality[i], image.value[i] = 2, float("nan")
        elif self.offset is not None:
            image.value[i] = float((int(image.value[i]) - int(self.offset)) & 0xFFFFFFFF)


@pytest.mark.slow
def test_an_encoder_that_restarts_its_count_after_a_short_gap_is_locked_onto_anew():
    task, plant, sched = setup(temperature=900.0)
    task.hw = Restarting(task.hw.hw, t_fail=5.0)
    sched.run(15.0)
    assert task.modes.safe_reason is None  # no overspeed from the count's jump
    assert abs(plant.kiln_rpm - 1.9) < 0.1


def test_overspeed_is_a_cause_when_it_lasts():
    from kilnd.config.safety import SafeState
    from kilnd.tasks.drive_modes import DriveModes

    m = DriveModes(SafeState(stale_s=0.5))
    for k in range(40):  # 0.4 s above the limit: an estimator transient
        m.observe(k * 0.01, False, False, 0.0, 900.0, overspeed=True)
    m.observe(0.41, False, False, 0.0, 900.0, overspeed=False)
    assert m.safe_reason is None
    for k in range(60):
        m.observe(1.0 + k * 0.01, False, False, 0.0, 900.0, overspeed=True)
    assert m.safe_reason == "overspeed" and m.mode == "creep"
