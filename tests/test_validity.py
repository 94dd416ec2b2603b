"""Input plausibility (kilnd.io.validity): out of range, frozen -- each BAD with its reason,
and a recovery when the cause goes."""

from __future__ import annotations

import math

from kilnd.config.safety import InputChecks
from kilnd.io.image import IOImage
from kilnd.io.validity import FROZEN, OUT_OF_RANGE, InputValidator
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)


def make(checks=InputChecks(frozen_s=3.0), period=1.0):
    pts = [
        Point("thermal/slice/1/t2", "thermocouple", "t7", "AIN50", "degC", {"tc": "K"}),
        Point("drive/encoder_count", "encoder", "t7", "DIO0", "count", {}),
    ]
    img = IOImage(pts, [])
    return img, InputValidator(img, checks, period)


def read(img, t, tc, enc=0.0):
    img.value[:] = [tc, enc]
    img.quality[:] = [GOOD, GOOD]
    img.stamp[:] = [t, t]


def test_out_of_the_thermocouple_types_range_is_bad():
    img, v = make()
    read(img, 0.0, 1400.0)  # a type K reads at most 1372 degC
    v.apply(0.0)
    assert img.quality[0] == BAD and v.fault[0] == OUT_OF_RANGE
    read(img, 1.0, 1300.0)
    v.apply(1.0)
    assert img.quality[0] == GOOD and v.fault[0] is None


def test_a_bit_identical_value_is_frozen_after_frozen_s_and_recovers_when_it_moves():
    img, v = make()
    for t in range(5):
        read(img, float(t), 812.25, enc=7.0)  # the encoder does not move either: it is exempt
        v.apply(float(t))
    assert img.quality[0] == BAD and v.fault[0] == FROZEN
    assert img.quality[1] == GOOD
    read(img, 5.0, 812.26)
    v.apply(5.0)
    assert img.quality[0] == GOOD and v.fault[0] is None


def test_a_device_bad_reading_keeps_its_quality_and_says_device():
    img, v = make()
    read(img, 0.0, math.nan)
    img.quality[0] = BAD
    v.apply(0.0)
    assert img.quality[0] == BAD and v.fault[0] == "device"


def test_a_fault_breaks_a_frozen_run():
    img, v = make()
    for t in range(2):
        read(img, float(t), 812.25)
        v.apply(float(t))
    img.quality[0] = BAD  # a failed read in between
    v.apply(2.0)
    for t in (3.0, 4.0):
        read(img, t, 812.25)
        v.apply(t)
    assert img.quality[0] == GOOD  # 1 s since the run restarted, not 4
