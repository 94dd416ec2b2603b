"""The loop threads' real-time options, as the daemon applies and reports them: locked memory
(loop.mlockall), the garbage collector kept to the thermal task's slack (loop.gc) and timed, the
drive's spin before its deadline (loop.drive.spin_us); and the slack collector's timing."""

from __future__ import annotations

import gc
import time

import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import load_config, parse_config
from kilnd.loop.gc_policy import GcMonitor, SlackCollector
from kilnd.loop.realtime import is_degraded, locked_kb
from kilnd.loop.slack import Slack
from kilnd.runtime.daemon import Daemon


def _run(seconds: float, **loop) -> tuple[Daemon, MemoryPublisher]:
    data = load_config(None).model_dump()
    data["loop"].update(loop.pop("loop", {}))
    for task, extra in loop.items():
        data["loop"][task].update(extra)
    pub = MemoryPublisher()
    daemon = Daemon(parse_config(data), pub)  # real time, no bus
    daemon.run(seconds)
    return daemon, pub


@pytest.mark.slow
def test_locked_memory_collections_and_spin_are_reported():
    was = gc.isenabled()
    daemon, pub = _run(3.2, loop={"mlockall": True, "gc": "slack"}, drive={"spin_us": 40.0})
    drive, thermal = pub.latest["status/loop/drive"], pub.latest["status/loop/thermal"]
    # mlockall: locked (the tests run as root here) or, without the privilege, said so
    mem = drive["rt"]["mlockall"]
    assert mem is True or (isinstance(mem, str) and mem.startswith("failed"))
    assert drive["rt"]["degraded"] == is_degraded(drive["rt"]) and thermal["rt"]["mlockall"] == mem
    assert locked_kb() == 0  # unlocked when the run ended
    # the collector ran from the thermal task's thread only, and is back on afterwards
    assert set(daemon.gc_monitor.by_task) <= {"thermal"} and daemon.gc_monitor.by_task.get("thermal", 0) >= 2
    assert drive["gc"]["in_task"] == 0 and len(drive["gc"]["collections"]) == 3
    assert thermal["gc"]["in_task"] >= 1 and thermal["gc"]["max_us"] > 0
    assert gc.isenabled() == was
    # the spin: at most its budget per cycle (less when the sleep itself woke late), its share
    # of a CPU at most budget x rate
    spin = drive["spin_us"]
    assert 0.0 < spin["mean"] <= 45.0 and spin["max"] <= 2000.0
    assert 0.0 < spin["cpu_share"] < 0.06
    assert "spin_us" not in thermal


@pytest.mark.slow
def test_automatic_collection_is_left_to_python():
    daemon, pub = _run(2.2, loop={"gc": "automatic"})
    assert gc.isenabled()
    assert "mlockall" not in pub.latest["status/loop/drive"]["rt"]  # not asked for, not reported
    assert "gc" in pub.latest["status/loop/drive"]


def test_the_slack_collector_waits_for_the_drive_cycle_then_collects():
    clock = [100.0]
    collected = []
    slack = SlackCollector(Slack(lambda: clock[0] + 0.0004, 1e-3, now=lambda: clock[0], margin_s=150e-6))
    real = gc.collect
    try:
        gc.collect = lambda gen=2: collected.append(gen) or 0  # type: ignore[assignment]
        t0 = time.monotonic()
        for _ in range(100):
            slack.after_cycle()
        waited = time.monotonic() - t0
    finally:
        gc.collect = real
    assert collected.count(2) == 1 and collected.count(1) == 9 and collected.count(0) == 90
    assert waited >= 100 * 550e-6 * 0.9  # slept to 0.4 ms + 0.15 ms past "now" each time


def test_the_slow_task_steps_aside_around_the_fast_cycle():
    now = [10.0]
    s = Slack(lambda: 10.001, 1e-3, now=lambda: now[0], guard_s=300e-6, margin_s=150e-6)
    now[0] = 10.0005  # the fast cycle is 0.5 ms away: go on
    assert s.wait() == 0.0
    now[0] = 10.0008  # 0.2 ms away: sleep past it, to 0.15 ms after its deadline
    assert abs(s.wait() - 0.00035) < 1e-12
    now[0] = 10.00005  # 50 us into the cycle that began at 10.0: wait for it to end
    assert abs(s.wait() - 0.0001) < 1e-12
    assert Slack(lambda: None, 1e-3).wait() == 0.0  # before the fast task runs


def test_the_monitor_times_collections_by_window_and_thread():
    mon = GcMonitor()
    mon.install()
    try:
        mon.watch("drive")
        gc.collect(0)
        gc.collect(1)
        w = mon.take("drive")
        assert w["collections"][:2] == [1, 1] and w["in_task"] == 2 and w["max_us"] > 0
        assert mon.take("drive")["collections"] == [0, 0, 0]  # a new window
    finally:
        mon.uninstall()
    assert mon._callback not in gc.callbacks
