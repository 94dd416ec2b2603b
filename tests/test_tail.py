"""``kilnd tail`` against a real zenoh publisher (loopback TCP, scouting off)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from kilnd.bus.publisher import SignalPublisher
from kilnd.bus.session import declare_alive, open_session
from kilnd.config.zenoh import ZenohSettings
from kilnd.tools import tail

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def daemon(zenoh_endpoint, key_prefix):
    """A publisher-side session listening on a free port, like kilnd itself."""
    session = open_session(ZenohSettings(listen=[zenoh_endpoint], multicast_scouting=False))
    pub = SignalPublisher(session, key_prefix)
    try:
        yield session, pub
    finally:
        pub.close()
        session.close()


class Ticker(threading.Thread):
    """Publishes a few signals every 10 ms until stopped (tail runs in the main thread)."""

    def __init__(self, pub: SignalPublisher) -> None:
        super().__init__(daemon=True)
        self.pub = pub
        self.stop = threading.Event()
        self.t1 = pub.declare("thermal/slice/1/t1_hat", "degC")
        self.spd = pub.declare("drive/speed", "rpm")
        self.st = pub.declare("status/loop/drive")

    def run(self) -> None:
        i = 0
        while not self.stop.is_set():
            self.pub.put(self.t1, 800.0 + i, "good", 1700000000.0 + i, std=0.5)
            self.pub.put(self.spd, float("nan"), "good", 1700000000.0 + i)
            self.pub.put_json(
                self.st, {"cycles": i, "overruns": 2, "latency": {"max": 8.5e-5}, "compute": {"mean": 1.2e-4}}
            )
            i += 1
            self.stop.wait(0.01)

    def __enter__(self) -> Ticker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.join(2.0)


def _args(endpoint: str, prefix: str, *extra: str) -> list[str]:
    return [f"{prefix}/**", "--connect", endpoint, "--duration", "8", *extra]


def test_subprocess_prints_three_samples(daemon, zenoh_endpoint, key_prefix, wait_for) -> None:
    session, pub = daemon
    h = pub.declare("thermal/slice/3/t1_hat", "degC")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "kilnd.tools.tail", *_args(zenoh_endpoint, key_prefix, "--count", "3")],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # publish only once tail's subscriber is known, so that no sample is lost on the way in
        assert wait_for(lambda: pub._pubs[h].matching_status.matching or proc.poll() is not None, 8.0)
        assert proc.poll() is None, proc.communicate()
        for i, (v, q) in enumerate([(812.5, "good"), (float("nan"), "good"), (813.25, "uncertain")]):
            assert pub.put(h, v, q, 1700000000.0 + i)
        out, err = proc.communicate(timeout=8)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    key = f"{key_prefix}/thermal/slice/3/t1_hat"
    assert out.splitlines() == [f"{key} 812.5 degC good", f"{key} null degC bad", f"{key} 813.25 degC uncertain"]


def test_lines_show_signals_extras_and_status(daemon, zenoh_endpoint, key_prefix, capsys) -> None:
    session, pub = daemon
    with Ticker(pub):
        rc = tail.main(_args(zenoh_endpoint, key_prefix, "--count", "9"))
    out = capsys.readouterr().out.splitlines()
    assert rc == 0 and len(out) == 9
    by_key = {line.split(" ", 1)[0]: line for line in out}
    t1 = by_key[f"{key_prefix}/thermal/slice/1/t1_hat"].split()
    assert t1[2:4] == ["degC", "good"] and t1[4] == "std=0.5" and float(t1[1]) >= 800
    assert by_key[f"{key_prefix}/drive/speed"].split()[1:] == ["null", "rpm", "bad"]
    status = by_key[f"{key_prefix}/status/loop/drive"]
    assert "overruns=2" in status and "lat_max=85.0us" in status and "compute_mean=120.0us" in status


def test_raw_prints_json_payloads(daemon, zenoh_endpoint, key_prefix, capsys) -> None:
    session, pub = daemon
    with Ticker(pub):
        rc = tail.main(_args(zenoh_endpoint, key_prefix, "--count", "4", "--raw"))
    lines = capsys.readouterr().out.splitlines()
    assert rc == 0 and len(lines) == 4
    for line in lines:
        key, payload = line.split(" ", 1)
        assert key.startswith(key_prefix + "/")
        assert isinstance(json.loads(payload), dict)


def test_once_prints_a_table_with_rates_and_liveliness(daemon, zenoh_endpoint, key_prefix, capsys) -> None:
    session, pub = daemon
    token = declare_alive(session, key_prefix)
    with Ticker(pub):
        rc = tail.main([f"{key_prefix}/**", "--connect", zenoh_endpoint, "--once", "--duration", "0.6"])
    out = capsys.readouterr().out
    assert rc == 0 and "\x1b[" not in out  # not a terminal: no escapes
    rows = {line.split()[0]: line.split() for line in out.splitlines()[2:]}
    t1 = rows[f"{key_prefix}/thermal/slice/1/t1_hat"]
    assert "degC" in t1 and "good" in t1
    assert 20 < float(t1[-1]) < 200  # ~100 Hz publisher
    assert rows[f"{key_prefix}/status/alive"][1] == "ALIVE"
    assert "cycles=" in " ".join(rows[f"{key_prefix}/status/loop/drive"])
    token.undeclare()


def test_duration_exits_without_samples(zenoh_endpoint, key_prefix, capsys) -> None:
    t0 = time.monotonic()
    rc = tail.main([f"{key_prefix}/**", "--duration", "0.3"])
    assert rc == 0 and 0.25 < time.monotonic() - t0 < 3.0
    assert capsys.readouterr().out == ""


@pytest.mark.integration
@pytest.mark.parametrize(
    "argv, needle",
    [
        (["kiln/a#b", "--duration", "0.1"], "key expression"),
        (["--connect", "127.0.0.1:7447", "--duration", "0.1"], "--connect"),
        (["--mode", "client", "--connect", "tcp/127.0.0.1:1", "--duration", "0.1"], "zenoh.connect"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(argv, needle, capsys) -> None:
    assert tail.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("kilnd tail: error:") and needle in err and "Traceback" not in err


def test_format_helpers() -> None:
    assert (
        tail.format_line("k/x", b'{"value":1.5,"unit":"K","quality":"good","ts":1,"std":0.1,"new":"y"}')
        == "k/x 1.5 K good std=0.1 new=y"
    )
    assert tail.format_line("k/x", b'{"value":2,"quality":"bad","ts":1}') == "k/x 2 - bad"
    assert tail.format_line("k/x", b"", deleted=True) == "k/x <deleted>"
    assert tail.format_line("k/x", b"\x00\x01").startswith("k/x <non-JSON 2 B")
    assert (
        tail.format_line(
            "k/status/loop/thermal",
            b'{"cycles_total":1,"cycles":7,"overruns":0,"latency_max_us":12.5,"phases":{"compute":{"mean_ms":1.5}}}',
        )
        == "k/status/loop/thermal cycles=7 overruns=0 lat_max=12.5us compute_mean=1.50ms"
    )
    assert tail.status_summary({}) == "cycles=null overruns=null lat_max=? compute_mean=?"
    # the shape of kilnd's own loop report (kilnd.loop.stats.LoopStats.report)
    report = {
        "task": "drive",
        "period_s": 0.01,
        "cycles": 500,
        "overruns": 1,
        "consecutive_overruns": 0,
        "latency_us": {"min": 3.0, "mean": 20.1, "max": 85.2},
        "compute_us": {"min": 50.0, "mean": 120.4, "max": 300.0},
        "ts": 1.0,
    }
    assert tail.status_summary(report) == "cycles=500 overruns=1 lat_max=85.2us compute_mean=120.4us"
    # today's report has percentiles too (an older daemon's, above, has not): shown when there
    report["latency_us"].update(p50=20.0, p99=61.0, p99_9=80.0)
    report["busy_us"] = {"min": 9.0, "mean": 30.0, "max": 410.0, "p50": 28.0, "p99": 250.0, "p99_9": 400.0}
    assert tail.status_summary(report) == (
        "cycles=500 overruns=1 lat_max=85.2us compute_mean=120.4us lat_p99=61.0us busy_p99=250.0us"
    )
    assert (
        tail.status_summary({"cycles": 1, "overruns": 0, "latency_us": {"max": None}})
        == "cycles=1 overruns=0 lat_max=? compute_mean=?"
    )
