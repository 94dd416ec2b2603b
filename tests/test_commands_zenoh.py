"""Commands over Zenoh against a real `kilnd run` process: a client session sends queries on
{prefix}/cmd/drive/speed and reads the accept/reject replies and the drive's signals."""

from __future__ import annotations

import json
import time

import pytest
from conftest import wait_until
from daemon_process import Collector, subscriber_session

RAMP = 0.5  # lab-kiln speed_ramp_rpm_per_s


def _connect(proc, endpoint):
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and proc.poll() is None:
        session = subscriber_session(endpoint)
        if wait_until(lambda: list(session.info.peers_zid()), 2.0):
            return session
        session.close()
    pytest.fail(f"could not reach the daemon: {proc.stdout.read() if proc.poll() is not None else ''}")


def _send(session, key, payload: bytes) -> dict:
    replies = list(session.get(key, payload=payload, timeout=5.0))
    oks = [r.ok for r in replies if r.ok is not None]
    assert len(oks) == 1, replies
    return json.loads(oks[0].payload.to_bytes())


def test_speed_commands_over_zenoh(daemon):
    proc, prefix, endpoint = daemon
    session = _connect(proc, endpoint)
    got = Collector()
    key = f"{prefix}/cmd/drive/speed"
    ref_key = f"{prefix}/drive/speed_ref"
    try:
        session.declare_subscriber(f"{prefix}/**", got)
        # The lab kiln starts hot and turning; its configured reference is 1.9 rpm.
        assert wait_until(lambda: ref_key in got.keys() and abs(got.last(ref_key)["value"] - 1.9) < 1e-6, 10.0)
        # The queryable may be declared a moment after the publishers: retry until a reply.
        assert wait_until(lambda: list(session.get(f"{prefix}/cmd/drive/nothing", payload=b"{}", timeout=1.0)), 5.0)

        reply = _send(session, key, b'{"id": "up-1", "speed_rpm": 2.4}')
        assert reply["id"] == "up-1" and reply["accepted"] is True and reply["reason"]
        t_sent = time.monotonic()
        assert wait_until(lambda: abs(got.last(ref_key)["value"] - 2.4) < 1e-6, 5.0)
        # Ramp-limited: 0.5 rpm at 0.5 rpm/s takes about a second, not one cycle.
        with got.lock:
            ramp = [(t, s["value"]) for t, s in got.samples[ref_key] if t >= t_sent]
        t_hit = next(t for t, v in ramp if abs(v - 2.4) < 1e-6)
        assert t_hit - t_sent > 0.7 * (2.4 - 1.9) / RAMP
        assert any(1.95 < v < 2.35 for _, v in ramp)  # intermediate values were published
        values = [v for _, v in ramp]
        assert all(b >= a - 1e-9 for a, b in zip(values, values[1:]))
        status_key = f"{prefix}/status/commands"
        assert wait_until(
            lambda: status_key in got.keys() and (got.last(status_key)["last"] or {}).get("id") == "up-1", 3.0
        )
        assert got.last(status_key)["last"] == {
            "id": "up-1",
            "kind": "drive/speed",
            "speed_rpm": 2.4,
            "result": "applied",
            "reason": None,
        }

        bad = _send(session, key, b'{"id": "too-fast", "speed_rpm": 7.0}')
        assert bad == {"id": "too-fast", "accepted": False, "reason": bad["reason"]}
        assert "out of bounds" in bad["reason"]
        bad = _send(session, key, b'{"id": "broken", "speed_rpm": ')
        assert bad["accepted"] is False and bad["reason"] == "malformed JSON"
        bad = _send(session, f"{prefix}/cmd/drive/warp", b'{"id": "w", "speed_rpm": 1.0}')
        assert bad["accepted"] is False and "unknown command key" in bad["reason"]
        time.sleep(1.0)
        assert got.last(ref_key)["value"] == pytest.approx(2.4)  # nothing changed
        assert got.last(status_key)["last"]["id"] == "up-1"

        # A burst beyond the rate limit (burst 5, 2/s): some are refused as rate-limited.
        time.sleep(2.5)  # refill the bucket
        replies = [_send(session, key, json.dumps({"id": f"b{i}", "speed_rpm": 2.4}).encode()) for i in range(12)]
        accepted = [r for r in replies if r["accepted"]]
        limited = [r for r in replies if not r["accepted"]]
        assert 5 <= len(accepted) < 12 and limited
        assert all(r["reason"] == "rate-limited" for r in limited)
        assert {r["id"] for r in limited} <= {f"b{i}" for i in range(12)}
        assert proc.poll() is None
    finally:
        session.close()
    proc.terminate()
    out, _ = proc.communicate(timeout=15)
    lines = [ln for ln in out.splitlines() if f"command {key}" in ln]  # every command is logged
    assert any("id=up-1" in ln and "accepted" in ln for ln in lines)
    assert any("id=too-fast" in ln and "rejected (speed_rpm: 7.0 out of bounds" in ln for ln in lines)
    assert sum("rate-limited" in ln for ln in lines) == len(limited)


def test_mode_tune_and_alarm_ack_over_zenoh(daemon):
    """An operator's view: retune an alarm limit so the BZT alarm raises, acknowledge it, put the
    drive in creep (a setpoint is then refused with the reason), and back to manual."""
    proc, prefix, endpoint = daemon
    session = _connect(proc, endpoint)
    got = Collector()
    alarm_key = f"{prefix}/alarms/bzt_high"
    status_key = f"{prefix}/status/drive"
    ref_key = f"{prefix}/drive/speed_ref"
    try:
        session.declare_subscriber(f"{prefix}/**", got)
        assert wait_until(lambda: alarm_key in got.keys() and status_key in got.keys(), 15.0)
        assert got.last(alarm_key)["state"] == "normal" and got.last(status_key)["mode"] == "auto"
        assert wait_until(lambda: list(session.get(f"{prefix}/cmd/drive/nothing", payload=b"{}", timeout=1.0)), 5.0)

        # Malformed, unknown and out-of-bounds are refused with a reason; nothing changes.
        bad = _send(session, f"{prefix}/cmd/tune", b'{"id": "t0", "name": "alarms.bzt_high.limit", "value": -5}')
        assert bad["accepted"] is False and "out of bounds" in bad["reason"]
        bad = _send(session, f"{prefix}/cmd/tune", b'{"id": "t1", "name": "loop.drive.rate_hz", "value": 5}')
        assert bad["accepted"] is False and "not tunable" in bad["reason"]
        bad = _send(session, f"{prefix}/cmd/alarm/ack", b'{"id": "k0", "alarm": "no_such_alarm"}')
        assert bad["accepted"] is False and "no alarm named" in bad["reason"]

        # The lab kiln's burning zone runs above 1000 degC: a 500 degC limit raises the alarm
        # after its 5 s on-delay; the limit back up clears it, and it stays latched until acked.
        ok = _send(session, f"{prefix}/cmd/tune", b'{"id": "t2", "name": "alarms.bzt_high.limit", "value": 500}')
        assert ok["accepted"] is True
        assert wait_until(lambda: got.last(alarm_key)["state"] == "unack", 15.0)
        a = got.last(alarm_key)
        assert a["active"] and a["value"] > 500 and a["limit"] == 500 and a["since"] is not None
        _send(session, f"{prefix}/cmd/tune", b'{"id": "t3", "name": "alarms.bzt_high.limit", "value": 1500}')
        assert wait_until(lambda: got.last(alarm_key)["state"] == "rtn_unack", 10.0)
        ok = _send(session, f"{prefix}/cmd/alarm/ack", b'{"id": "k1", "alarm": "bzt_high"}')
        assert ok["accepted"] is True
        assert wait_until(lambda: got.last(alarm_key)["state"] == "normal", 5.0)

        ok = _send(session, f"{prefix}/cmd/drive/mode", b'{"id": "m1", "mode": "creep"}')
        assert ok["accepted"] is True
        assert wait_until(lambda: got.last(status_key)["mode"] == "creep", 5.0)
        assert wait_until(lambda: abs(got.last(ref_key)["value"] - 0.3) < 1e-6, 10.0)  # lab creep_rpm
        refused = _send(session, f"{prefix}/cmd/drive/speed", b'{"id": "s1", "speed_rpm": 2.0}')
        assert refused["accepted"] is False and "mode creep" in refused["reason"]
        bad = _send(session, f"{prefix}/cmd/drive/mode", b'{"id": "m2", "mode": "turbo"}')
        assert bad["accepted"] is False and "mode" in bad["reason"]
        ok = _send(session, f"{prefix}/cmd/drive/mode", b'{"id": "m3", "mode": "manual"}')
        assert ok["accepted"] is True
        ok = _send(session, f"{prefix}/cmd/drive/speed", b'{"id": "s2", "speed_rpm": 1.0}')
        assert ok["accepted"] is True
        assert wait_until(lambda: abs(got.last(ref_key)["value"] - 1.0) < 1e-6, 10.0)
        assert got.last(status_key)["mode"] == "manual" and got.last(status_key)["safe_state"] is None
    finally:
        session.close()
