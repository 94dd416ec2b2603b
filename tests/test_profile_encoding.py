"""The bulk encoding of a profile payload: the very bytes json.dumps gives of profile_payload."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kilnd.signals.profiles import ProfileEncoder, json_numbers, parse_profile, profile_payload

pytestmark = pytest.mark.unit

DECIMALS = [None, 0, 1, 2, 3, 4]


def reference(positions, values, unit, quality, ts, rev, decimals) -> bytes:
    obj = profile_payload(positions, values, unit, quality, ts, rev, decimals)
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def awkward_values(rng: np.random.Generator, n: int) -> np.ndarray:
    """Shell temperatures, negatives, halves that round either way, -0.0 and values near it,
    NaN and inf (no value), tiny and huge magnitudes."""
    v = rng.normal(250.0, 80.0, n)
    v[rng.random(n) < 0.1] *= -1.0
    pick = rng.random(n)
    v[pick < 0.05] = np.nan
    v[(0.05 <= pick) & (pick < 0.07)] = np.inf
    v[(0.07 <= pick) & (pick < 0.09)] = -np.inf
    v[(0.09 <= pick) & (pick < 0.12)] = -0.0
    v[(0.12 <= pick) & (pick < 0.15)] = rng.uniform(-0.01, 0.01, n)[(0.12 <= pick) & (pick < 0.15)]
    v[(0.15 <= pick) & (pick < 0.20)] = np.round(rng.uniform(-500, 500, n), 1)[(0.15 <= pick) & (pick < 0.20)] + 0.05
    v[(0.20 <= pick) & (pick < 0.23)] = rng.integers(-(10**6), 10**6, n)[(0.20 <= pick) & (pick < 0.23)]
    v[(0.23 <= pick) & (pick < 0.25)] = 1e-7
    return v


@pytest.mark.parametrize("decimals", DECIMALS)
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("n", [40, 500])  # per value, and in bulk
def test_the_numbers_are_json_dumps_of_the_rounded_values(decimals, seed, n):
    rng = np.random.default_rng(seed)
    v = awkward_values(rng, n)
    rounded = v if decimals is None else np.round(v, decimals)
    want = ",".join(json.dumps(float(x)) if math.isfinite(x) else "null" for x in rounded)
    assert json_numbers(v, decimals).decode() == want


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # np.round of 1e308
@pytest.mark.parametrize("decimals", DECIMALS)
@pytest.mark.parametrize(
    "big",
    [
        [1e14 - 0.5, -(1e14 - 0.5), 123456789012.3456],  # 15 digits or more of k, at the edge
        [1e15, -3e17, 1.5e16, 9.99e20],  # repr switches to an exponent at 1e16
        [1e300, -1e308, 1.7e308],  # rounding them overflows to inf: null, as json of the payload
        [5e-5, -5e-5, 4.9999e-5, 0.00015, 1e-300],  # where d = 4 rounds to 0.0001, -0.0 or 0.0
    ],
)
def test_big_and_tiny_values_are_the_same_text_too(decimals, big):
    v = np.concatenate([big, awkward_values(np.random.default_rng(7), 300)])  # enough for the bulk path
    rounded = v if decimals is None else np.round(v, decimals)
    want = ",".join(json.dumps(float(x)) if math.isfinite(x) else "null" for x in rounded)
    assert json_numbers(v, decimals).decode() == want


def test_no_values_no_text():
    assert json_numbers(np.zeros(0), 1) == b"" and json_numbers([], None) == b""


@pytest.mark.parametrize("decimals", [(None, None), (3, 1), (3, None), (0, 0), (2, 4), (4, 2)])
@pytest.mark.parametrize("form", ["label", "int", "codes"])
@pytest.mark.parametrize("seed", range(4))
def test_the_payload_is_the_bytes_of_json_dumps(decimals, form, seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 1200))
    # increasing, by more than the positions' last decimal, off its grid
    z = np.cumsum(rng.uniform(1.1, 3.0, n)) * 10.0 ** -(3 if decimals[0] is None else decimals[0]) - 0.0003
    v = awkward_values(rng, n)
    quality = {
        "label": str(rng.choice(["good", "uncertain", "bad"])),
        "int": int(rng.integers(0, 3)),
        "codes": rng.integers(0, 3, n).astype(np.int8),
    }[form]
    ts = 1765555200.0 + float(rng.uniform(0, 1e6))
    enc = ProfileEncoder("degC", decimals)
    got = enc.encode(z, v, quality, ts, 1234 + seed)
    assert got == reference(z, v, "degC", quality, ts, 1234 + seed, decimals)
    # the same encoder again: new values, the positions' and labels' text kept, still exact
    v2 = v + 0.37
    assert enc.encode(z, v2, quality, ts + 30.0, 1235) == reference(z, v2, "degC", quality, ts + 30.0, 1235, decimals)
    # and new positions (a recalibration) are seen
    z2 = z + 0.5
    assert enc.encode(z2, v2, quality, ts, 7) == reference(z2, v2, "degC", quality, ts, 7, decimals)


def test_all_present_values_keep_one_label_and_a_missing_one_makes_it_per_point():
    enc = ProfileEncoder("degC", (3, 1))
    one = json.loads(enc.encode([0.0, 1.0], [250.04, 251.0], "uncertain", 1.0, 1))
    assert one["quality"] == "uncertain" and one["values"] == [250.0, 251.0]
    some = json.loads(enc.encode([0.0, 1.0], [250.04, math.nan], "uncertain", 1.0, 2))
    assert some["quality"] == ["uncertain", "bad"] and some["values"] == [250.0, None]
    # a code array changing from one revolution to the next is re-encoded, not reused
    a = json.loads(enc.encode([0.0, 1.0], [1.0, 2.0], np.array([0, 1], np.int8), 1.0, 3))
    b = json.loads(enc.encode([0.0, 1.0], [1.0, 2.0], np.array([1, 0], np.int8), 1.0, 4))
    assert a["quality"] == ["good", "uncertain"] and b["quality"] == ["uncertain", "good"]


def test_a_non_ascii_unit_is_utf8_as_on_the_bus():
    got = ProfileEncoder("°C").encode([0.0], [1.5], "good", 2.0, 3)
    assert got == reference([0.0], [1.5], "°C", "good", 2.0, 3, (None, None))
    assert parse_profile(json.loads(got))[3] == "°C"


@pytest.mark.parametrize(
    "args, match",
    [
        (([0.0, 1.0], [1.0], "good"), "values for 2 positions"),
        (([0.0, 1.0], [1.0, 2.0], "fine"), "quality 'fine'"),
        (([0.0, 1.0], [1.0, 2.0], np.zeros(3, np.int8)), "quality codes"),
        (([0.0, math.nan], [1.0, 2.0], "good"), "finite and increasing"),
        (([1.0, 0.0], [1.0, 2.0], "good"), "finite and increasing"),
        (([0.0001, 0.0002], [1.0, 2.0], "good"), "finite and increasing"),  # equal at (3, 1)
    ],
)
def test_a_malformed_profile_is_refused_not_encoded(args, match):
    with pytest.raises(ValueError, match=match):
        ProfileEncoder("degC", (3, 1)).encode(*args, 1.0, 1)
