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


def test_the_array_image_gets_the_same_checks_as_the_list_image():
    # The thermal task's image is numpy arrays and its validator works on all inputs at once:
    # bad from the device, out of range (NaN too), frozen and recovering, input by input as the
    # loop over a list image decides.
    import numpy as np

    rng = np.random.default_rng(4)
    pts = [Point(f"thermal/slice/{i}/t2", "thermocouple", "t7", f"AIN{i}", "degC", {"tc": "K"}) for i in range(40)]
    pts += [Point("pyrometer/1/temperature", "current_4_20", "ni", "ai0", "degC", {}), pts[0]]
    lists, arrays = IOImage(pts, []), IOImage(pts, [], arrays=True)
    checks = InputChecks(frozen_s=3.0)
    a, b = InputValidator(lists, checks, 1.0), InputValidator(arrays, checks, 1.0)
    values = 800.0 + rng.normal(0.0, 1.0, len(pts))
    seen: set = set()
    for t in range(60):
        moving = rng.random(len(pts)) < 0.6  # the others repeat bit for bit: frozen after 3 s
        values = np.where(moving, values + rng.normal(0.0, 1.0, len(pts)), values)
        v = values.copy()
        v[rng.random(len(pts)) < 0.05] = np.nan
        v[rng.random(len(pts)) < 0.05] = 1500.0  # above a type K's range
        q = np.where(rng.random(len(pts)) < 0.05, BAD, GOOD)
        lists.value[:], lists.quality[:] = v.tolist(), q.tolist()
        arrays.value[:], arrays.quality[:] = v, q
        a.apply(float(t))
        b.apply(float(t))
        assert lists.quality == arrays.quality.tolist()
        assert a.fault == b.fault
        seen |= set(a.fault)
    assert seen == {None, "device", OUT_OF_RANGE, FROZEN}  # every path was taken


def test_an_input_without_checks_is_still_bad_for_nan():
    img, v = make()
    read(img, 0.0, 800.0, enc=math.nan)  # the encoder has no range and no frozen check
    v.apply(0.0)
    assert img.quality[1] == BAD and v.fault[1] == OUT_OF_RANGE
    read(img, 1.0, 800.5, enc=3.0)
    img.quality[1] = BAD
    v.apply(1.0)
    assert v.fault[1] == "device"
    read(img, 2.0, 801.0, enc=4.0)
    v.apply(2.0)
    assert img.quality[1] == GOOD and v.fault[1] is None
