"""Alarm states (ISA-18.2): on-delay, deadband, latching, acknowledge; property-based where the
rule is general."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from kilnd.operator.alarms import ACKED, NORMAL, RTN_UNACK, UNACK, Alarm, AlarmBoard


def high(**kw):
    return Alarm("bzt_high", "BZT high", "degC", **{"limit": 100.0, "deadband": 5.0, "delay_s": 2.0, **kw})


def test_on_delay_deadband_latch_and_ack():
    a = high()
    a.update_value(101.0, 0.0)
    a.update_value(101.0, 1.9)
    assert a.state == NORMAL and not a.active  # not yet 2 s
    a.update_value(101.0, 2.0)
    assert a.state == UNACK and a.active and a.since == 2.0
    a.update_value(97.0, 3.0)  # inside the deadband: still active
    assert a.active
    a.update_value(94.9, 4.0)  # below limit - deadband: clears, but latched
    assert a.state == RTN_UNACK and not a.active
    assert a.ack() and a.state == NORMAL
    assert not a.ack()  # nothing left to acknowledge


def test_acked_while_active_returns_to_normal_when_it_clears():
    a = high(delay_s=0.0)
    a.update_value(150.0, 0.0)
    assert a.ack() and a.state == ACKED
    a.update_value(50.0, 1.0)
    assert a.state == NORMAL


def test_a_dip_restarts_the_on_delay_and_nan_changes_nothing():
    a = high()
    a.update_value(101.0, 0.0)
    a.update_value(90.0, 1.0)
    a.update_value(101.0, 1.5)
    a.update_value(101.0, 3.0)
    assert not a.active  # 1.5 s since the condition came back
    a.update_value(math.nan, 3.6)
    a.update_value(101.0, 3.6)
    assert a.active


def test_unlatched_alarm_clears_without_ack():
    a = Alarm("sensor/x", "x failed", latch=False, delay_s=0.0)
    a.update_condition(True, 0.0)
    assert a.state == UNACK
    a.update_condition(False, 1.0)
    assert a.state == NORMAL


@given(st.lists(st.tuples(st.floats(min_value=0, max_value=200, allow_nan=False), st.booleans()), max_size=60))
def test_a_latched_alarm_never_returns_to_normal_unacknowledged(events):
    """Once it has gone active, it reaches normal only through an ack."""
    a = high(delay_s=0.0)
    acked_since_active = True
    for k, (v, ack) in enumerate(events):
        was_active = a.active
        a.update_value(v, float(k))
        if a.active and not was_active:
            acked_since_active = False
        if ack and a.ack():
            acked_since_active = True
        if a.state == NORMAL:
            assert acked_since_active
        assert a.state in (NORMAL, UNACK, ACKED, RTN_UNACK)
        assert a.active == (a.state in (UNACK, ACKED))


def test_board_publishes_changes_at_once_and_everything_at_the_republish_interval():
    a, b = high(delay_s=0.0), Alarm("sensor/y", "y failed", latch=False)
    board = AlarmBoard([a, b], republish_s=1.0)
    seen = []
    board.publish(0.0, lambda al: seen.append(al.name))
    assert seen == ["bzt_high", "sensor/y"]
    seen.clear()
    board.publish(0.5, lambda al: seen.append(al.name))
    assert seen == []
    a.update_value(120.0, 0.6)
    board.publish(0.6, lambda al: seen.append(al.name))
    assert seen == ["bzt_high"]
    seen.clear()
    board.publish(1.0, lambda al: seen.append(al.name))
    assert seen == ["bzt_high", "sensor/y"]
    assert board.ack("all") == ["bzt_high"] and board.ack("nope") == []
    j = a.to_json(1000.6, 1001.0)
    assert j["state"] == ACKED and j["active"] and j["acked"] and j["value"] == 120.0 and j["since"] == 1000.6


def test_an_unchanged_alarm_is_republished_as_its_last_payload_with_the_new_ts():
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.operator.alarm_sets import AlarmOutput

    hi = Alarm("bzt_high", "BZT high", "degC", limit=1450.0, deadband=5.0)
    sensor = Alarm("sensor/x", "x failed")
    board = AlarmBoard([hi, sensor], republish_s=1.0)
    pub = MemoryPublisher()
    out = AlarmOutput(board, pub)
    wall0 = 1.7e9

    def step(t: float, temp: float, bad: bool) -> dict:
        hi.update_value(temp, t)
        sensor.update_condition(bad, t)
        out.publish(t, wall0 + t)
        return pub.latest

    for t, temp, bad in [(0.0, 1400.0, False), (1.0, 1400.0, False), (2.0, 1460.0, True), (3.0, 1460.0, True)]:
        latest = step(t, temp, bad)
        for a in (hi, sensor):  # what a full encoding of each alarm now says
            since = None if a.since is None else a.since + wall0
            assert latest[f"alarms/{a.name}"] == a.to_json(since, wall0 + t)
    assert pub.counts["alarms/sensor/x"] == 4 and hi.active and sensor.active
