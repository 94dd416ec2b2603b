"""Axial profiles: the preallocated form a reader fills, and the documented bus payload."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kilnd.signals.profiles import AxialProfile, is_profile, parse_profile, profile_payload
from kilnd.signals.quality import Quality

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)


def test_a_revolution_is_written_in_place_and_a_missing_value_is_bad():
    p = AxialProfile(8)
    before = p.values
    p.set([0.0, 1.0, 2.0], [250.0, math.nan, 260.0], GOOD, revolution=7, ts=100.0)
    pos, vals, q = p.view()
    assert p.values is before  # no new array per revolution
    assert list(pos) == [0.0, 1.0, 2.0] and vals[0] == 250.0 and math.isnan(vals[1])
    assert list(q) == [GOOD, BAD, GOOD] and p.revolution == 7 and p.ts == 100.0


def test_a_revolution_larger_than_the_capacity_is_refused():
    with pytest.raises(ValueError, match="does not fit"):
        AxialProfile(2).set([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], GOOD, 1, 0.0)


def test_the_payload_round_trips_through_json():
    payload = profile_payload([0.0, 0.5, 1.0], [231.5, math.nan, 240.25], "degC", GOOD, 1765555200.0, 12)
    obj = json.loads(json.dumps(payload))
    assert obj["values"] == [231.5, None, 240.25] and obj["quality"] == ["good", "bad", "good"]
    assert is_profile(obj)
    pos, vals, q, unit, ts, rev = parse_profile(obj)
    assert list(pos) == [0.0, 0.5, 1.0] and vals[2] == 240.25 and math.isnan(vals[1])
    assert list(q) == [GOOD, BAD, GOOD] and unit == "degC" and ts == 1765555200.0 and rev == 12


def test_one_label_stands_for_every_point_when_all_are_present():
    payload = profile_payload(np.arange(3.0), np.ones(3), "degC", "uncertain", 1.0, 1)
    assert payload["quality"] == "uncertain"
    assert list(parse_profile(payload)[2]) == [int(Quality.UNCERTAIN)] * 3


@pytest.mark.parametrize(
    "obj, match",
    [
        ({"values": [1.0]}, "not a profile"),
        ({"positions_m": [0.0, 1.0], "values": [1.0]}, "one length"),
        ({"positions_m": [1.0, 0.0], "values": [1.0, 2.0], "ts": 0.0}, "increasing"),
        ({"positions_m": [0.0], "values": ["x"], "ts": 0.0}, "numbers"),
        ({"positions_m": [0.0], "values": [1.0], "quality": "fine", "ts": 0.0}, "quality"),
        ({"positions_m": [0.0], "values": [1.0], "quality": ["good", "bad"], "ts": 0.0}, "quality"),
        ({"positions_m": [0.0], "values": [1.0]}, "ts a number"),
    ],
)
def test_a_malformed_payload_is_a_clear_error(obj, match):
    with pytest.raises(ValueError, match=match):
        parse_profile(obj)


def test_a_profile_input_gets_a_preallocated_profile_in_the_image():
    from kilnd.io.image import IOImage
    from kilnd.signals.points import Point

    scanner = Point("shell/profile", "shell_profile", "scanner", "profile", "degC", {"capacity": 600})
    tc = Point("burner/fuel_flow", "current_4_20", "ni", "ai0", "SLPM")
    image = IOImage([scanner, tc], [])
    assert set(image.profiles) == {"shell/profile"}
    assert image.profiles["shell/profile"].capacity == 600 and image.profiles["shell/profile"].unit == "degC"
