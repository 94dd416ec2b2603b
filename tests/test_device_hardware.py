"""A task's hardware made of drivers: a failing device degrades its own points, is reopened in
the background with backoff, and never stalls the cycle or the other devices."""

import threading
import time

from conftest import wait_until

from drivers.base import DeviceError
from drivers.hardware import DeviceHardware
from kilnd.io.image import IOImage
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)


class ScriptedDriver:
    """Test hardware that fails on purpose: `fail_reads` and `fail_opens` count down."""

    def __init__(self, name, inputs, outputs, value):
        self.name, self.inputs, self.outputs, self.value = name, inputs, outputs, value
        self.fail_reads = self.fail_opens = 0
        self.opens = self.closes = 0
        self.written: list[list[float]] = []
        self.hang_s = 0.0

    def open(self):
        self.opens += 1
        if self.fail_opens:
            self.fail_opens -= 1
            raise DeviceError("connection refused")

    def read(self, values, quality):
        if self.fail_reads:
            self.fail_reads -= 1
            raise DeviceError("timeout")
        for i in range(len(values)):
            values[i], quality[i] = self.value + i, GOOD

    def write(self, values):
        self.written.append(list(values))

    def close(self):
        self.closes += 1


def build(backoff=(0.05, 0.2)):
    inputs = [
        Point("a/1", "analog", "dev_a", "AIN0", "V"),
        Point("b/1", "analog", "dev_b", "ai0", "V"),
        Point("a/2", "analog", "dev_a", "AIN1", "V"),
    ]
    outputs = [Point("a/out", "analog_out", "dev_a", "DAC0", "V")]
    drivers = {}

    def make(dev, ins, outs):
        drivers[dev] = ScriptedDriver(dev, ins, outs, 10.0 if dev == "dev_a" else 20.0)
        return drivers[dev]

    hw = DeviceHardware("thermal", inputs, outputs, make, lambda dev: backoff)
    return hw, drivers, IOImage(inputs, outputs)


def test_points_are_routed_to_their_devices_in_the_tasks_order():
    hw, drivers, img = build()
    hw.open()
    hw.read(1.0, 1.0, img)
    assert img.value == [10.0, 20.0, 11.0] and img.quality == [GOOD] * 3
    img.out[0] = 2.5
    hw.write(1.0, 1.0, img)
    assert drivers["dev_a"].written == [[2.5]] and img.out_quality == [GOOD]
    assert hw.health() == {"dev_a": "ok", "dev_b": "ok"}
    hw.close()


def test_a_failing_device_goes_bad_alone_and_comes_back():
    hw, drivers, img = build()
    hw.open()
    a = drivers["dev_a"]
    a.fail_reads, a.fail_opens = 1, 2  # one failed read, then two failed reopen attempts
    hw.read(1.0, 1.0, img)
    assert img.quality == [BAD, GOOD, BAD]  # dev_b unaffected
    assert hw.health()["dev_a"].startswith("read failed: timeout")
    # While dev_a is out, cycles do not touch it and do not wait for it.
    t0 = time.perf_counter()
    for _ in range(100):
        hw.read(2.0, 1.0, img)
        hw.write(2.0, 1.0, img)
    assert time.perf_counter() - t0 < 0.05
    assert img.quality[1] == GOOD and img.out_quality == [BAD]
    # Reopen at once, then backoff 0.05 s doubling: attempts at ~0, 0.05, 0.15 s; the third succeeds.
    assert wait_until(lambda: hw.health()["dev_a"] == "ok", 3.0)
    assert a.opens == 1 + 3
    hw.read(3.0, 1.0, img)
    assert img.quality == [GOOD] * 3 and img.stamp[0] == 3.0
    hw.close()


def test_a_device_that_cannot_open_at_start_is_retried_without_blocking_the_others():
    hw, drivers, img = build(backoff=(0.5, 1.0))
    # The factory ran in build(); make dev_b refuse its first open and the immediate reopen.
    drivers["dev_b"].fail_opens = 2
    hw.open()
    hw.read(1.0, 1.0, img)
    assert img.quality == [GOOD, BAD, GOOD]
    assert "open failed" in hw.health()["dev_b"]
    assert wait_until(lambda: hw.health()["dev_b"] == "ok", 3.0)
    hw.read(2.0, 1.0, img)
    assert img.quality == [GOOD] * 3
    hw.close()


def test_close_stops_the_reconnect_thread():
    hw, drivers, img = build(backoff=(0.05, 0.05))
    hw.open()
    drivers["dev_a"].fail_reads, drivers["dev_a"].fail_opens = 1, 10**6
    hw.read(1.0, 1.0, img)
    time.sleep(0.12)
    hw.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("kilnd-reopen")]


def test_a_single_lost_reply_is_reopened_at_once():
    """The first reopen does not wait for the backoff: one timed-out transaction costs the
    points a few cycles, not backoff_s (which the drive's safe state would take for a loss)."""
    hw, drivers, img = build(backoff=(5.0, 10.0))
    hw.open()
    drivers["dev_a"].fail_reads = 1
    hw.read(1.0, 1.0, img)
    assert img.quality[0] == BAD
    assert wait_until(lambda: hw.health()["dev_a"] == "ok", 1.0)
    hw.read(2.0, 1.0, img)
    assert img.quality == [GOOD] * 3
    hw.close()
