"""The `_time` selector of Zenoh's storages: the pure parser the historian and its clients share."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from kilnd.bus.time_range import (
    TimeRange,
    TimeRangeError,
    format_instant,
    parse_duration,
    parse_instant,
    parse_time_range,
    split_parameters,
)

NOW = datetime(2025, 3, 1, 12, 0, 0, tzinfo=UTC).timestamp()


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("30", 30.0),
        ("1.5h", 5400.0),
        ("-10m", -600.0),
        ("250ms", 0.25),
        ("20u", 2e-5),
        ("2d", 172800.0),
        ("1w", 604800.0),
        ("0.5s", 0.5),
        (".5m", 30.0),
        ("1e3", 1000.0),
    ],
)
def test_durations_are_seconds_with_zenohs_units(text, seconds):
    assert parse_duration(text) == pytest.approx(seconds)


@pytest.mark.parametrize("text", ["", "h", "10 minutes", "1y", "--1s", "1.2.3s", "inf", "nan"])
def test_a_bad_duration_says_what_a_duration_is(text):
    with pytest.raises(TimeRangeError, match="duration"):
        parse_duration(text)


@pytest.mark.parametrize(
    ("text", "t"),
    [
        ("now()", NOW),
        ("now(-1h)", NOW - 3600),
        ("now(90)", NOW + 90),
        ("now( -2.5m )", NOW - 150),
        ("2025-03-01T12:00:00Z", NOW),
        ("2025-03-01T11:00:00", NOW - 3600),  # no offset: UTC
        ("2025-03-01 12:00:00.25Z", NOW + 0.25),
        ("2025-03-01T13:00:00+01:00", NOW),
        ("2025-03-01T06:30:00-0530", NOW),
        ("2025-03-01t12:00:00z", NOW),
    ],
)
def test_instants_are_now_relative_or_rfc3339(text, t):
    assert parse_instant(text, NOW) == pytest.approx(t, abs=1e-6)


@pytest.mark.parametrize(
    "text", ["1740830400", "2025-03-01", "yesterday", "now", "now(-1y)", "2025-02-30T00:00:00Z", "2025-03-01T25:00:00Z"]
)
def test_a_bare_number_or_a_date_alone_is_not_an_instant(text):
    with pytest.raises(TimeRangeError):
        parse_instant(text, NOW)


def test_ranges_with_open_ends_and_both_brackets():
    assert parse_time_range("[now(-1h)..]", NOW) == TimeRange(NOW - 3600, None, True, True)
    assert parse_time_range("[..now(-1h)]", NOW) == TimeRange(None, NOW - 3600, True, True)
    assert parse_time_range("[..]", NOW) == TimeRange(None, None)
    r = parse_time_range("]2025-03-01T11:00:00Z..now()[", NOW)
    assert (r.start, r.end, r.start_inclusive, r.end_inclusive) == (NOW - 3600, NOW, False, False)
    assert NOW - 3600 not in r and NOW not in r and NOW - 1 in r
    closed = parse_time_range("[2025-03-01T11:00:00Z..2025-03-01T12:00:00Z]", NOW)
    assert NOW - 3600 in closed and NOW in closed and NOW + 1e-6 not in closed
    assert closed.span == 3600.0 and parse_time_range("[now(-1h)..]", NOW).span == float("inf")


def test_the_duration_form_starts_and_lasts():
    r = parse_time_range("[now(-2h);30m]", NOW)
    assert (r.start, r.end) == (NOW - 7200, NOW - 5400)
    with pytest.raises(TimeRangeError, match="needs a start"):
        parse_time_range("[;30m]", NOW)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("now(-1h)..", "not a time range"),
        ("[now(-1h)]", "expected '..'"),
        ("[now()..now(-1h)]", "empty"),
        ("]now()..now()]", "empty"),
        ("[1740830400..]", "not an instant"),
        ("(now(-1h)..)", "not a time range"),
    ],
)
def test_bad_ranges_are_refused_with_the_reason(text, why):
    with pytest.raises(TimeRangeError, match=why):
        parse_time_range(text, NOW)


def test_parameters_keep_a_bracketed_value_whole():
    assert split_parameters("_time=[now(-1h);30m];_limit=10") == {"_time": "[now(-1h);30m]", "_limit": "10"}
    assert split_parameters("_limit=10;_time=]a..b[") == {"_limit": "10", "_time": "]a..b["}
    assert split_parameters("flag;step=5s") == {"flag": "", "step": "5s"}
    assert split_parameters("") == {}
    assert split_parameters("a=1;;b=2") == {"a": "1", "b": "2"}


@pytest.mark.parametrize(
    ("raw", "why"),
    [("a=1;a=2", "twice"), ("_time=[now(-1h)..", "not closed"), ("_time=[..]x;a=1", "unexpected")],
)
def test_bad_parameters_are_refused(raw, why):
    with pytest.raises(TimeRangeError, match=why):
        split_parameters(raw)


def test_format_instant_reads_back_exactly_to_the_microsecond():
    t = NOW + 0.123456
    text = format_instant(t)
    assert text == "2025-03-01T12:00:00.123456Z"
    assert parse_instant(text, 0.0) == pytest.approx(t, abs=1e-6)
    assert parse_time_range(f"[{text}..{format_instant(t + 60)}]", 0.0).span == pytest.approx(60.0, abs=1e-6)
