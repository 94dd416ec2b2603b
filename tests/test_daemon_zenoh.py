"""The daemon as a user runs it: `kilnd run` in its own process on the simulated lab kiln, and a
separate real Zenoh session subscribing to its documented keys."""

from __future__ import annotations

import signal
import time

from conftest import wait_until
from daemon_process import Collector, subscriber_session

N_SLICES = 10


def test_a_separate_subscriber_sees_every_documented_signal(daemon):
    proc, prefix, endpoint = daemon
    got = Collector()
    session = None
    # The daemon needs a moment to import and bind its port: connect until the session has a peer.
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and proc.poll() is None:
        session = subscriber_session(endpoint)
        if wait_until(lambda: list(session.info.peers_zid()), 2.0):
            break
        session.close()
        session = None
    assert session is not None, f"could not reach the daemon: {proc.stdout.read() if proc.poll() is not None else ''}"
    try:
        sub = session.declare_subscriber(f"{prefix}/**", got)
        slices = range(1, N_SLICES + 1)
        wanted = {
            f"{prefix}/thermal/slice/{n}/{q}" for n in slices for q in ("t1_hat", "q_hat", "t1", "t2", "t3", "t4")
        }
        wanted |= {
            f"{prefix}/{k}"
            for k in (
                "drive/speed",
                "drive/speed_ref",
                "drive/armature_current",
                "drive/torque_hat",
                "drive/kiln_torque_hat",
                "drive/motor_speed",
                "drive/current_ref",
                "drive/command",
                "pyrometer/1/temperature",
                "pyrometer/2/temperature",
                "burner/fuel_flow",
                "burner/air_flow",
                "burner/heat_rate",
                "status/loop/drive",
                "status/loop/thermal",
                "sim/drive/torque",
                "sim/drive/speed",
                "sim/thermal/slice/3/t1",
                "sim/thermal/slice/3/q",
            )
        }
        assert wait_until(lambda: wanted <= got.keys(), 10.0), f"missing: {sorted(wanted - got.keys())}"
        time.sleep(3.0)  # let the rates show

        for key in (f"{prefix}/drive/speed", f"{prefix}/thermal/slice/3/t1_hat"):
            sample = got.last(key)
            assert set(sample) >= {"value", "unit", "quality", "ts"}
            assert isinstance(sample["value"], float) and sample["quality"] in ("good", "uncertain")
            assert abs(sample["ts"] - time.time()) < 5.0  # Unix seconds
        assert got.last(f"{prefix}/drive/torque_hat")["unit"] == "N*m"
        assert got.last(f"{prefix}/thermal/slice/1/q_hat")["unit"] == "W"
        assert got.last(f"{prefix}/thermal/slice/1/t1_hat")["unit"] == "degC"
        # Configured rates: drive signals at publish_hz = 50, thermal ones at 1 Hz.
        assert 35.0 < got.rate(f"{prefix}/drive/speed", 2.5) < 65.0
        assert 0.6 < got.rate(f"{prefix}/thermal/slice/5/t1_hat", 2.5) < 1.5
        status = got.last(f"{prefix}/status/loop/drive")
        assert status["cycles"] > 1000 and {"overruns", "latency_us", "compute_us"} <= set(status)
        # min/mean/max as ever, and the histograms' percentiles; the thread settings, the
        # collections of the interval (none in the drive's own thread: loop.gc = "slack")
        assert set(status["latency_us"]) == set(status["busy_us"]) == {"min", "mean", "max", "p50", "p99", "p99_9"}
        assert status["latency_us"]["p99"] <= status["latency_us"]["max"]
        assert status["rt"]["degraded"] is False and status["gc"]["in_task"] == 0

        # The daemon is alive on the liveliness key, and the token goes away when it stops.
        alive = f"{prefix}/status/alive"
        replies = list(session.liveliness().get(alive, timeout=3.0))
        assert any(r.ok is not None and str(r.ok.key_expr) == alive for r in replies)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        assert wait_until(lambda: not [r for r in session.liveliness().get(alive, timeout=1.0) if r.ok], 5.0)
        sub.undeclare()
    finally:
        session.close()
