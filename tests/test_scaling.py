"""Device units to engineering units: NAMUR NE 43 for 4-20 mA, the T7's -9999, output clamps."""

import math

import pytest

from kilnd.io import scaling
from kilnd.signals.quality import Quality

G, U, B = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)


@pytest.mark.parametrize(
    "ma, quality",
    [
        (3.59, B),
        (3.6, U),
        (3.79, U),
        (3.8, G),
        (4.0, G),
        (12.0, G),
        (20.0, G),
        (20.5, G),
        (20.51, U),
        (21.0, U),
        (21.01, B),
        (0.0, B),
        (float("nan"), B),
    ],
)
def test_ne43_quality_bands(ma, quality):
    assert scaling.current_to_value(ma, 600.0, 1800.0)[1] == quality


def test_span_scaling_and_its_inverse():
    assert scaling.current_to_value(4.0, 600.0, 1800.0)[0] == 600.0
    assert scaling.current_to_value(20.0, 600.0, 1800.0)[0] == 1800.0
    assert scaling.current_to_value(12.0, 0.0, 50.0)[0] == 25.0
    assert scaling.value_to_current(1200.0, 600.0, 1800.0) == pytest.approx(12.0)


def test_thermocouple_no_reading():
    assert scaling.thermocouple(1234.5) == (1234.5, G)
    v, q = scaling.thermocouple(-9999.0)
    assert math.isnan(v) and q == B
    assert scaling.thermocouple(float("inf"))[1] == B


def test_analog_output_clamps_and_maps_nan_to_zero():
    assert scaling.analog_out(2.5, 5.0, 10.0) == 5.0
    assert scaling.analog_out(50.0, 5.0, 10.0) == 10.0
    assert scaling.analog_out(-50.0, 5.0, 10.0) == -10.0
    assert scaling.analog_out(float("nan"), 5.0, 10.0) == 0.0
    assert scaling.volts_to_value(5.0, 5.0, 10.0) == 2.5
