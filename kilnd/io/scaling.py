"""Device units to engineering units, with quality. Shared by every driver and the simulation.

4-20 mA per NAMUR NE 43: 3.8-20.5 mA is the measuring range (beyond 4/20 mA the signal is
saturating and still meaningful); below 3.6 mA or above 21 mA is a failure signal.
"""

from __future__ import annotations

import math

from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)

NE43_FAIL_LOW = 3.6
NE43_FAIL_HIGH = 21.0
NE43_RANGE_LOW = 3.8
NE43_RANGE_HIGH = 20.5
TC_INVALID = -9999.0  # what a LabJack T7 thermocouple extended feature returns for no reading


def current_to_value(ma: float, low: float, high: float) -> tuple[float, int]:
    """Scale a loop current (mA) to `low..high` over 4..20 mA; quality per NE 43."""
    if not math.isfinite(ma):
        return math.nan, BAD
    value = low + (ma - 4.0) * (high - low) / 16.0
    if ma < NE43_FAIL_LOW or ma > NE43_FAIL_HIGH:
        return value, BAD
    if ma < NE43_RANGE_LOW or ma > NE43_RANGE_HIGH:
        return value, UNCERTAIN
    return value, GOOD


def value_to_current(value: float, low: float, high: float) -> float:
    """Inverse of current_to_value without any clamping (a transmitter's ideal output)."""
    return 4.0 + (value - low) * 16.0 / (high - low)


def thermocouple(reading_c: float) -> tuple[float, int]:
    """A device-linearised thermocouple reading in deg C; -9999 and non-finite mean no reading."""
    if not math.isfinite(reading_c) or reading_c == TC_INVALID:
        return math.nan, BAD
    return reading_c, GOOD


def analog(volts: float, scale: float, offset_v: float) -> tuple[float, int]:
    if not math.isfinite(volts):
        return math.nan, BAD
    return (volts - offset_v) * scale, GOOD


def analog_out(value: float, full_scale: float, full_scale_v: float, zero_v: float = 0.0) -> float:
    """Command value to output volts: zero_v + value/full_scale * full_scale_v, clamped to
    zero_v +- full_scale_v (a unipolar DAC, 0-5 V, carries a bipolar command around 2.5 V).
    NaN gives zero_v, the zero command."""
    if not math.isfinite(value):
        return zero_v
    v = value / full_scale * full_scale_v
    # max(-full_scale_v, min(full_scale_v, v)) for full_scale_v > 0, without the two calls (1 kHz)
    return zero_v + (full_scale_v if v > full_scale_v else (-full_scale_v if v < -full_scale_v else v))


def volts_to_value(volts: float, full_scale: float, full_scale_v: float, zero_v: float = 0.0) -> float:
    """What a receiving device (the drive's command input) makes of the output volts."""
    return (volts - zero_v) / full_scale_v * full_scale
