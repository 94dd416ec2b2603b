"""Command parsing, rate limiting and the command queue (kilnd.operator.commands), property-based."""

from __future__ import annotations

import json
import math
import threading

from hypothesis import given, settings
from hypothesis import strategies as st

from kilnd.operator.commands import (
    MAX_PAYLOAD,
    MODES,
    AlarmAck,
    CommandLimits,
    CommandQueue,
    ModeCommand,
    RateLimiter,
    Rejection,
    SpeedCommand,
    TuneCommand,
    parse_command,
)


def _ramp_check(v: float) -> str | None:
    return None if 0.01 <= v <= 5.0 else f"value: {v} out of bounds"


LIMITS = CommandLimits(
    speed_max_rpm=5.0,
    alarm_names=frozenset({"bzt_high", "sensor/thermal/slice/1/t2"}),
    tunables={"drive.speed_ramp_rpm_per_s": _ramp_check},
)
ACCEPTED = (SpeedCommand, ModeCommand, AlarmAck, TuneCommand)

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)
keys = st.sampled_from(["drive/speed", "drive/mode", "alarm/ack", "tune", "", "drive", "drive/speed/x"]) | st.text(
    max_size=20
)
command_like = st.fixed_dictionaries(
    {"id": st.text(max_size=70)},
    optional={
        "speed_rpm": st.floats() | st.integers() | st.text(max_size=5),
        "mode": st.sampled_from(MODES) | st.text(max_size=8),
        "alarm": st.sampled_from(["all", "bzt_high", "nope"]) | st.text(max_size=10),
        "name": st.sampled_from(["drive.speed_ramp_rpm_per_s", "thermal.x"]) | st.text(max_size=10),
        "value": st.floats() | st.integers() | st.none(),
        "extra": st.integers(),
    },
)


def _payload(obj: object) -> bytes:
    return json.dumps(obj).encode()


@given(st.text(max_size=30), st.binary(max_size=2 * MAX_PAYLOAD))
def test_arbitrary_bytes_never_raise(key, payload):
    r = parse_command(key, payload, LIMITS)
    assert isinstance(r, (Rejection,) + ACCEPTED)
    if isinstance(r, Rejection):
        assert r.reason


@given(keys, json_values)
def test_arbitrary_json_never_raises_and_refusals_have_a_reason(key, obj):
    r = parse_command(key, _payload(obj), LIMITS)
    if isinstance(r, Rejection):
        assert isinstance(r.reason, str) and r.reason
    else:  # only a well-formed command of a known kind gets through
        _assert_well_formed(key, obj, r)


def _assert_well_formed(key, obj, r):
    assert isinstance(obj, dict) and isinstance(obj.get("id"), str) and 1 <= len(obj["id"]) <= 64
    if isinstance(r, SpeedCommand):
        assert key == "drive/speed" and set(obj) == {"id", "speed_rpm"}
        assert 0.0 <= r.speed_rpm <= LIMITS.speed_max_rpm
    elif isinstance(r, ModeCommand):
        assert key == "drive/mode" and set(obj) == {"id", "mode"} and r.mode in MODES
    elif isinstance(r, AlarmAck):
        assert key == "alarm/ack" and set(obj) == {"id", "alarm"}
        assert r.alarm == "all" or r.alarm in LIMITS.alarm_names
    else:
        assert isinstance(r, TuneCommand) and key == "tune" and set(obj) == {"id", "name", "value"}
        assert r.name in LIMITS.tunables and 0.01 <= r.value <= 5.0


@given(keys, command_like)
def test_command_shaped_json_is_accepted_only_when_every_field_is_right(key, obj):
    r = parse_command(key, _payload(obj), LIMITS)
    if isinstance(r, Rejection):
        assert r.reason
        if 0 < len(obj["id"]) <= 64:
            assert r.id == obj["id"] or key not in ("drive/speed", "drive/mode", "alarm/ack", "tune")
    else:
        _assert_well_formed(key, obj, r)


@given(st.floats(min_value=0.0, max_value=5.0), st.text(min_size=1, max_size=64))
def test_in_bounds_speed_is_accepted(rpm, cid):
    r = parse_command("drive/speed", _payload({"id": cid, "speed_rpm": rpm}), LIMITS)
    assert isinstance(r, SpeedCommand) and r.speed_rpm == rpm and r.id == cid


@given(st.floats(allow_nan=False, allow_infinity=False).filter(lambda x: x < 0.0 or x > 5.0))
def test_out_of_bounds_speed_is_refused_with_its_id(rpm):
    r = parse_command("drive/speed", _payload({"id": "c1", "speed_rpm": rpm}), LIMITS)
    assert isinstance(r, Rejection) and "out of bounds" in r.reason and r.id == "c1"


def test_each_refusal_says_why():
    def reason(key, payload):
        r = parse_command(key, payload, LIMITS)
        assert isinstance(r, Rejection)
        return r.reason

    assert reason("drive/speed", b"{not json") == "malformed JSON"
    assert reason("drive/speed", b"").startswith("empty payload")
    assert "unknown command key" in reason("drive/warp", b'{"id": "a", "speed_rpm": 1}')
    assert reason("drive/speed", b'{"id": "a", "speed_rpm": 1, "force": true}') == "force: unknown field"
    assert reason("drive/speed", b'{"id": "a"}') == "speed_rpm: missing field"
    assert "valid number" in reason("drive/speed", b'{"id": "a", "speed_rpm": "1.9"}')  # strict
    assert "valid number" in reason("drive/speed", b'{"id": "a", "speed_rpm": true}')
    assert "finite" in reason("drive/speed", b'{"id": "a", "speed_rpm": NaN}')
    assert "too large" in reason("drive/speed", b" " * (MAX_PAYLOAD + 1))
    lim = RateLimiter(1.0, 1)
    ok = b'{"id": "a", "speed_rpm": 1}'
    assert isinstance(parse_command("drive/speed", ok, LIMITS, lim, 0.0), SpeedCommand)
    r = parse_command("drive/speed", ok, LIMITS, lim, 0.1)
    assert r == Rejection("rate-limited", "a")


@settings(max_examples=300)
@given(
    st.floats(min_value=0.0, max_value=50.0),
    st.integers(1, 20),
    st.lists(st.floats(min_value=0.0, max_value=10.0), max_size=200),
)
def test_rate_limiter_bound_over_any_window(rate, burst, gaps):
    lim = RateLimiter(rate, burst)
    times, t = [], 0.0
    for g in gaps:
        t += g
        times.append(t)
    allowed = [t for t in times if lim.allow(t)]
    # In every window [t_i, t_j] of arrivals at most burst + rate * (t_j - t_i) get through.
    for i in range(len(allowed)):
        for j in range(i, len(allowed)):
            assert j - i + 1 <= burst + rate * (allowed[j] - allowed[i]) + 1e-9
    # and a burst of `burst` is always allowed on a fresh limiter
    fresh = RateLimiter(rate, burst)
    assert all(fresh.allow(0.0) for _ in range(burst))


@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), max_size=100))
def test_rate_limiter_with_time_going_backwards_stays_bounded(times):
    lim = RateLimiter(1.0, 3)
    allowed = sum(lim.allow(t) for t in times)
    span = max(times) - times[0] if times else 0.0
    assert allowed <= 3 + max(span, 0.0) * 1.0 + 1e-9


@given(st.integers(1, 32), st.lists(st.one_of(st.just("put"), st.integers(0, 40)), max_size=200))
def test_queue_never_exceeds_its_bound_and_keeps_order(maxlen, ops):
    q = CommandQueue(maxlen)
    model: list[int] = []
    n = 0
    for op in ops:
        if op == "put":
            ok = q.put(n)
            assert ok == (len(model) < maxlen)
            if ok:
                model.append(n)
            n += 1
        else:
            got = list(q.drain(op))
            assert got == model[:op]
            del model[:op]
        assert len(q) == len(model) <= maxlen


def test_a_full_queue_rejects_without_blocking_and_an_empty_drain_allocates_nothing():
    q = CommandQueue(4)
    done = threading.Event()

    def flood():
        for i in range(10_000):
            q.put(i)
        done.set()

    threads = [threading.Thread(target=flood) for _ in range(4)]
    for th in threads:
        th.start()
    assert done.wait(5.0)
    for th in threads:
        th.join(5.0)
    assert len(q) == 4
    assert len(q.drain(10)) == 4
    empty = q.drain(10)
    assert empty == () and empty is q.drain(3)  # the shared empty tuple: nothing allocated


def test_speed_command_model_is_strict_and_frozen():
    import pydantic
    import pytest

    cmd = SpeedCommand(id="x", speed_rpm=1.0)
    assert cmd.kind == "drive/speed"
    with pytest.raises(pydantic.ValidationError):
        cmd.speed_rpm = 2.0  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        SpeedCommand(id="", speed_rpm=1.0)
    assert not math.isnan(cmd.speed_rpm)
