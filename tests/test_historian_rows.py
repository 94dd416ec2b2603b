"""The one mapping between a bus payload and a historian row (kilnd/tools/pg_schema.py), pure."""

from __future__ import annotations

import json

import pytest

from kilnd.bus.encoding import SignalEncoder, dumps
from kilnd.signals.profiles import profile_payload
from kilnd.tools.pg_schema import payload_row, redact, row_payload

TS = 1765555200.123456


def roundtrip(payload: bytes, fallback: float = 0.0) -> dict:
    key, ts, value, quality, unit, std, extra = payload_row("kiln/1/x", payload, fallback)
    assert key == "kiln/1/x"
    return row_payload(ts, value, quality, unit, std, json.loads(json.dumps(extra)))


def test_a_kilnd_signal_sample_fills_the_columns_and_reads_back():
    enc = SignalEncoder("degC")
    payload = enc.encode(812.25, "uncertain", TS, std=0.4)
    row = payload_row("kiln/1/thermal/slice/3/t1_hat", payload, 0.0)
    assert row == ("kiln/1/thermal/slice/3/t1_hat", TS, 812.25, 1, "degC", 0.4, None)
    assert roundtrip(payload) == json.loads(payload)


@pytest.mark.parametrize(
    "obj",
    [
        {"value": None, "unit": "degC", "quality": "bad", "ts": TS},
        {"value": 1.5, "unit": "K/W", "quality": "good", "ts": TS, "excitation": 3.2, "q_source": "burner"},
        {"value": True, "unit": "", "quality": "good", "ts": TS},  # not a number: kept as it was
        {"value": "on", "ts": TS},
        {"value": None, "ts": TS},
        {"value": None, "foo": 1, "ts": TS},
        {"value": 2.0, "quality": "excellent", "unit": 3, "std": "n/a", "ts": TS},
        {
            "name": "bzt_high",
            "state": "unack",
            "active": True,
            "value": 1290.0,
            "limit": 1280.0,
            "unit": "degC",
            "ts": TS,
        },
        {"task": "thermal", "cycles": 42, "latency_us": {"min": 1.0, "max": 9.0}, "ts": TS},  # loop statistics
        {"ts": TS},
        {"value": 1.0, "ts": "yesterday"},
    ],
)
def test_payloads_read_back_exactly(obj):
    assert roundtrip(dumps(obj)) == obj


def test_an_axial_profile_keeps_its_arrays():
    p = profile_payload([0.0, 0.5, 1.0], [231.5, float("nan"), 240.0], "degC", 0, TS, 17)
    key, ts, value, quality, unit, std, extra = payload_row("kiln/2/shell/profile", dumps(p), 0.0)
    assert (ts, value, quality, unit, std) == (TS, None, None, None, None)
    assert extra["values"] == [231.5, None, 240.0] and extra["quality"] == ["good", "bad", "good"]
    assert roundtrip(dumps(p)) == p


def test_the_time_is_the_payloads_else_the_fallback():
    assert payload_row("k", b'{"value": 1.0}', 99.5)[1] == 99.5
    assert payload_row("k", b'{"value": 1.0, "ts": null}', 99.5)[1] == 99.5
    assert payload_row("k", b'{"value": 1.0, "ts": 12.0}', 99.5)[1] == 12.0


def test_what_postgresql_cannot_store_is_made_storable():
    payload = b'{"value": NaN, "s": "a\\u0000b", "n": Infinity}'
    key, ts, value, quality, unit, std, extra = payload_row("k\x00", payload, 1.0)
    assert key == "k\ufffd" and value is None and extra == {"s": "a\ufffdb", "n": None, "value": None}
    json.dumps(extra, allow_nan=False)


@pytest.mark.parametrize("payload", [b"[1, 2]", b"12", b"not json", b"\xff\xfe"])
def test_a_payload_that_is_not_a_json_object_is_refused(payload):
    with pytest.raises(ValueError):
        payload_row("k", payload, 0.0)


def test_redact_hides_the_password_only():
    assert redact("postgresql://hist:s3cret@db.plant:5432/kilnd") == "postgresql://hist:***@db.plant:5432/kilnd"
    assert redact("postgresql://hist@db/kilnd?sslmode=require") == "postgresql://hist@db/kilnd?sslmode=require"
    assert redact("postgresql:///kilnd") == "postgresql:///kilnd"
