"""The cyclic loop on a virtual clock: absolute grid, overrun skipping and counting, measured dt."""

import threading

import pytest

from kilnd.loop.clock import VirtualClock
from kilnd.loop.grid import Grid
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler


class ScriptedTask:
    """A task whose compute phase spends a scripted amount of virtual time per cycle."""

    def __init__(self, name, period, clock, work=lambda k: 0.0):
        self.name, self.period, self.clock, self.work = name, period, clock, work
        self.wakes, self.dts, self.started, self.stopped = [], [], False, False

    def start(self, t):
        self.started = True

    def read(self, t, dt):
        self.wakes.append(t)
        self.dts.append(dt)

    def compute(self, t, dt):
        self.clock.advance(self.work(len(self.wakes) - 1))

    def write(self, t, dt):
        pass

    def publish(self, t, wall):
        pass

    def stop(self):
        self.stopped = True


def run(tasks, clock, duration, **kw):
    runners = [TaskRunner(t, clock, **kw) for t in tasks]
    VirtualScheduler(runners, clock).run(duration)
    return runners


def test_grid_is_absolute_and_does_not_drift():
    g = Grid(0.001, 100.0)
    for _ in range(1_000_000):
        g.advance(g.deadline + 0.0004)  # every cycle takes 40 % of the period
    assert g.deadline == pytest.approx(100.0 + 1_000_000 * 0.001, abs=1e-9)
    assert g.overruns == 0


def test_overrun_skips_to_next_future_slot_and_counts():
    g = Grid(0.01, 0.0)
    assert g.advance(0.005) == pytest.approx(0.01)  # on time
    # The cycle of slot 1 (deadline 0.01) ends at 0.037: slots 2 and 3 (0.02, 0.03) are missed.
    assert g.advance(0.037) == pytest.approx(0.04)
    assert (g.overruns, g.consecutive, g.missed_slots) == (1, 1, 2)
    assert g.advance(0.052) == pytest.approx(0.06)  # ends past 0.05: missed slot 5
    assert (g.overruns, g.consecutive, g.missed_slots) == (2, 2, 3)
    assert g.advance(0.061) == pytest.approx(0.07)
    assert g.consecutive == 0 and g.overruns == 2


def test_runner_passes_measured_dt_and_keeps_period_through_overruns():
    clock = VirtualClock()
    # Cycle 3 takes 2.5 periods; the others 10 % of one.
    task = ScriptedTask("drive", 0.001, clock, work=lambda k: 0.0025 if k == 3 else 0.0001)
    (runner,) = run([task], clock, duration=0.02)
    wakes = task.wakes
    # Before the overrun, wakes are exactly on the grid.
    assert wakes[:4] == pytest.approx([0.0, 0.001, 0.002, 0.003])
    # Cycle 3 ended at 0.0056: slots 4 and 5 are skipped, the next wake is slot 6 at 0.006.
    assert wakes[4] == pytest.approx(0.006)
    assert task.dts[4] == pytest.approx(0.003)  # the measured dt, not the nominal period
    assert task.dts[1:4] == pytest.approx([0.001] * 3)
    assert runner.grid.overruns == 1 and runner.grid.missed_slots == 2
    assert all(abs((w / 0.001) - round(w / 0.001)) < 1e-6 for w in wakes)  # always on the grid
    assert task.started and task.stopped


class OverrunCountingTask(ScriptedTask):
    """Records the overruns in a row its runner keeps in `consecutive_overruns`, at each read."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.consecutive_overruns = -1  # the runner's from the start
        self.seen = []

    def read(self, t, dt):
        super().read(t, dt)
        self.seen.append(self.consecutive_overruns)


def test_the_runner_keeps_a_tasks_consecutive_overruns():
    clock = VirtualClock()
    # Cycles 3, 4 and 5 take 1.5 periods each: three overruns in a row, then on time again.
    task = OverrunCountingTask("drive", 0.001, clock, work=lambda k: 0.0015 if 3 <= k <= 5 else 0.0001)
    run([task], clock, duration=0.02)
    assert task.seen[:9] == [0, 0, 0, 0, 1, 2, 3, 0, 0]  # each cycle sees those before it


def test_two_tasks_interleave_on_virtual_time_faster_than_real_time():
    clock = VirtualClock()
    fast = ScriptedTask("drive", 0.001, clock)
    slow = ScriptedTask("thermal", 1.0, clock)
    run([fast, slow], clock, duration=10.0)
    assert len(slow.wakes) == 11  # t = 0..10 inclusive
    assert len(fast.wakes) == pytest.approx(10001, abs=1)
    assert clock.now() == pytest.approx(10.0)


def test_stats_are_reported_each_interval_and_count_overruns():
    clock = VirtualClock()
    reports = []
    task = ScriptedTask("drive", 0.01, clock, work=lambda k: 0.025 if k in (10, 11) else 0.002)
    run([task], clock, duration=3.0, stats_interval=1.0, stats_sink=lambda name, r: reports.append(r))
    assert [r["task"] for r in reports] == ["drive"] * len(reports)
    assert 2 <= len(reports) <= 3
    first = reports[0]
    assert first["overruns"] == 2 and first["missed_slots"] >= 2
    assert first["compute_us"]["max"] == pytest.approx(25000.0, rel=1e-6)
    assert first["compute_us"]["min"] == pytest.approx(2000.0, rel=1e-6)
    assert reports[1]["compute_us"]["max"] == pytest.approx(2000.0, rel=1e-6)  # window was reset
    assert reports[-1]["cycles"] > first["cycles"]


def test_an_exception_in_a_cycle_is_counted_and_the_loop_goes_on():
    clock = VirtualClock()

    class Flaky(ScriptedTask):
        def compute(self, t, dt):
            if len(self.wakes) % 3 == 0:
                raise RuntimeError("bug")

    task = Flaky("thermal", 0.1, clock)
    (runner,) = run([task], clock, duration=1.0)
    assert len(task.wakes) == 11
    assert runner.stats.errors == 3
    assert runner.stats.cycles == 11


def test_threaded_scheduler_stops_on_request():
    from kilnd.loop.clock import MonotonicClock
    from kilnd.loop.scheduler import ThreadedScheduler

    clock = MonotonicClock()
    tasks = [ScriptedTask("a", 0.002, clock), ScriptedTask("b", 0.05, clock)]
    tasks[0].compute = tasks[1].compute = lambda t, dt: None
    sched = ThreadedScheduler([TaskRunner(t, clock) for t in tasks])
    sched.start()
    threading.Event().wait(0.3)
    sched.request_stop()
    sched.join(timeout=2.0)
    assert all(t.stopped for t in tasks)
    assert len(tasks[0].wakes) > 50 and len(tasks[1].wakes) >= 4


def test_a_task_that_cannot_start_stops_the_others_and_is_reported():
    from kilnd.loop.clock import MonotonicClock
    from kilnd.loop.scheduler import ThreadedScheduler

    clock = MonotonicClock()
    good = ScriptedTask("drive", 0.002, clock)
    good.compute = lambda t, dt: None

    class NoDevice(ScriptedTask):
        def start(self, t):
            raise OSError("device not found")

    bad = NoDevice("thermal", 1.0, clock)
    sched = ThreadedScheduler([TaskRunner(good, clock), TaskRunner(bad, clock)])
    sched.start()
    sched.join(timeout=5.0)
    assert isinstance(sched.failures[0], OSError) and sched.stop_event.is_set()
    assert good.stopped and bad.stopped and not good.wakes  # no half-started loop ran


def test_a_task_thread_that_dies_stops_the_scheduler():
    from kilnd.loop.clock import MonotonicClock
    from kilnd.loop.scheduler import ThreadedScheduler

    clock = MonotonicClock()
    other = ScriptedTask("drive", 0.002, clock)
    other.compute = lambda t, dt: None

    class Dies(ScriptedTask):
        def compute(self, t, dt):
            if len(self.wakes) == 3:
                raise SystemExit("not an Exception: the runner does not catch it")

    dying = Dies("thermal", 0.01, clock)
    sched = ThreadedScheduler([TaskRunner(other, clock), TaskRunner(dying, clock)])
    sched.start()
    assert sched.stop_event.wait(5.0)
    sched.join(timeout=5.0)
    assert isinstance(sched.failures[0], SystemExit)
    assert other.stopped and dying.stopped
