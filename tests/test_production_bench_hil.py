"""The production kiln over the wire: `kilnd sim-hardware config/production-bench.toml` (the
production kiln's own shell scanner behind an OPC UA server, its NI cDAQ modules behind NI-DAQmx
gRPC device servers) and `kilnd run config/production-bench.toml` as separate processes, watched
through a Zenoh subscriber: the section keys docs/production-kiln.md documents arrive with sane
values and qualities, and a stuck or a stopped scanner degrades its signals and nothing else."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import wait_until
from daemon_process import Proc, kilnd_args
from test_bench_hil import subscribe
from test_production_daemon import documented_keys

from kilnd.config import load_config
from kilnd.config.examples import example_path
from kilnd.signals.profiles import parse_profile
from sim_hardware.bench import free_port, isolated_bench_config

pytestmark = [pytest.mark.hil, pytest.mark.slow]

N = 28
TYRES_M = (8.75, 33.75, 61.25)
# 5 rpm (the Table 1 drive's voltage allows about 5.7): a revolution every 12 s; the scanner is
# lost after 30 s without one.
EXTRA = """
[drive]
speed_ref_rpm = 5.0
speed_max_rpm = 6.0
[drive.safe_state]
# This test is about the scanner: on a shared test machine the emulators' process can stall for
# a second or two, which with the default 0.5 s would latch the drive's safe state (creep: then
# a revolution takes minutes). tests/test_drive_safe_state.py covers that path.
stale_s = 5.0
[sections.scanner]
timeout_s = 30.0
"""


@pytest.fixture
def bench(tmp_path, key_prefix):
    zport = free_port()
    cfg = isolated_bench_config(tmp_path, key_prefix, zport, EXTRA, base=example_path("production-bench"))
    sim = Proc(kilnd_args("sim-hardware", str(cfg)), stdin=True)
    daemon = None
    try:
        sim.expect("ready", 60)
        daemon = Proc(kilnd_args("run", str(cfg), "--duration", "280"))
        yield sim, daemon, key_prefix, f"tcp/127.0.0.1:{zport}", load_config(cfg)
    finally:
        if daemon is not None:
            daemon.stop()
        sim.stop()


def test_the_production_kiln_over_the_wire(bench):
    sim, daemon, prefix, endpoint, cfg = bench
    session, sub, latest, history = subscribe(endpoint, f"{prefix}/**")

    def get(key: str) -> dict:
        return latest.get(f"{prefix}/{key}", {})

    def quality(key: str) -> str | None:
        return get(key).get("quality")

    def revolutions() -> int:
        return get("status/scanner").get("revolutions", 0)

    try:
        # Every documented key of a revolution over the wire (the simulation's truth is not: a
        # plant has none), after the observers' start and one step on it.
        keys = [k for k in documented_keys(N) if not k.startswith("sim/")]
        assert wait_until(lambda: revolutions() >= 2 and all(get(k) for k in keys), 120.0), (
            [k for k in keys if not get(k)],
            get("status/scanner"),
            [round(p["value"], 2) for _, p in history.get(f"{prefix}/drive/speed", [])][::40],
            [line for line in daemon.lines if "WARNING" in line and "overruns" not in line][-10:],
        )
        for k in ("inlet/temperature", "outlet/temperature", "burner/fuel_flow", "drive/speed"):
            assert quality(k) == "good", (k, get(k))
        assert 900.0 < get("inlet/temperature")["value"] < 1100.0  # the NI 9203's loops, scaled
        assert 9.0 < get("burner/fuel_flow")["value"] < 11.0
        assert get("drive/speed")["value"] == pytest.approx(5.0, abs=0.3), daemon.lines[-10:]
        assert 500.0 < get("drive/armature_current")["value"] < 2500.0  # the NI 9215's volts, 1000 A/V

        # The sections: the scanner's mean (good, a tyre's too: it hides half of one), T_I hat
        # and q hat (uncertain while the observers settle), with the Kalman filter's std.
        centres = cfg.sections.centres()
        for n in range(1, N + 1):
            ts, ti, q = (get(f"thermal/section/{n}/{x}") for x in ("ts", "ti_hat", "q_hat"))
            assert 150.0 < ts["value"] < 450.0 and ts["quality"] == "good", (n, ts)
            assert ts["value"] < ti["value"] < 1700.0 and ti["quality"] == "uncertain" and ti["std"] > 0.0, (n, ti)
            assert q["value"] > 0.0 and q["quality"] == "uncertain", (n, q)
        bzt = get("thermal/bzt_hat")
        assert bzt["position_m"] == pytest.approx(centres[bzt["section"] - 1]) and bzt["quality"] == "uncertain"
        assert bzt["value"] == pytest.approx(get(f"thermal/section/{bzt['section']}/ti_hat")["value"])

        # The profiles: the scanner's 1000 points in kiln metres (its calibration reversed on the
        # wire), bad behind the tyres; every section's T_I hat at the centres.
        z, v, qz, unit, ts_shell, rev = parse_profile(get("shell/profile"))
        assert len(z) == 1000 and unit == "degC" and z[0] == pytest.approx(0.0, abs=0.01) and z[-1] > 69.9
        for zt in TYRES_M:
            behind = np.abs(z - zt) < 0.6
            assert np.all(np.isnan(v[behind])) and np.all(qz[behind] == 2)
        assert np.mean(qz == 0) > 0.85 and 150.0 < np.nanmean(v) < 450.0
        zi, vi, qi, _, ts_ti, rev_ti = parse_profile(get("thermal/profile/ti_hat"))
        np.testing.assert_allclose(zi, centres)
        assert rev_ti == rev == get("status/scanner")["revolution"] and ts_ti == ts_shell
        assert math.isclose(ts_shell, time.time(), abs_tol=60.0)  # the scanner's end of revolution
        status = get("status/scanner")
        assert status["lost"] is False and status["stuck"] == 0

        # A stuck scanner: the same image with a new counter. The driver makes the revolution and
        # its points bad; the sections hold their means (uncertain), the rest stays good.
        sim.send("fault scanner stuck")
        sim.expect("ok scanner fault stuck", 10)
        stuck_at = revolutions()

        def held() -> bool:
            return get("status/scanner").get("stuck", 0) >= 1 and quality("thermal/section/5/ts") == "uncertain"

        assert wait_until(held, 60.0), get("status/scanner")
        assert wait_until(lambda: get("shell/profile").get("revolution", 0) == get("status/scanner")["revolution"], 5.0)
        assert revolutions() > stuck_at
        _, v, qz, *_ = parse_profile(get("shell/profile"))
        assert np.all(qz == 2) and np.all(np.isnan(v))  # the stuck image: no value at all
        assert all(quality(f"thermal/section/{n}/ts") == "uncertain" for n in range(1, N + 1))
        assert quality("inlet/temperature") == quality("drive/speed") == quality("burner/fuel_flow") == "good"
        assert get("status/scanner")["lost"] is False
        sim.send("fault scanner ok")
        sim.expect("ok scanner fault ok", 10)
        assert wait_until(lambda: quality("thermal/section/5/ts") == "good", 60.0), get("status/scanner")

        # The scanner's server stops: the driver's session ends, the device is out (its point
        # bad, reopened in the background), no revolution comes: after sections.scanner.timeout_s
        # the scanner is lost and the sections' means age (uncertain). The NI's signals go on.
        sim.send("stop scanner")
        sim.expect("ok scanner stopped", 10)
        assert wait_until(lambda: get("status/devices/thermal").get("ok") is False, 20.0)
        assert "scanner" in str(get("status/devices/thermal"))
        assert wait_until(lambda: get("status/scanner").get("lost") is True, 60.0), get("status/scanner")
        assert quality("thermal/section/5/ts") == "uncertain" and quality("thermal/section/5/ti_hat") == "uncertain"
        assert wait_until(lambda: get("alarms/sensor/shell/profile").get("active") is True, 20.0)
        cycles = get("status/loop/thermal")["cycles"]
        assert wait_until(lambda: get("status/loop/thermal")["cycles"] >= cycles + 2, 10.0)
        assert quality("inlet/temperature") == quality("drive/speed") == "good"
        # Back: the driver reconnects and the revolutions come again.
        sim.send("start scanner")
        sim.expect("ok scanner", 10)
        assert wait_until(lambda: get("status/scanner").get("lost") is False, 90.0), daemon.lines[-10:]
        assert wait_until(lambda: quality("thermal/section/5/ts") == "good", 60.0), (
            get("status/scanner"),
            get("thermal/section/5/ts"),
            get("status/devices/thermal"),
            daemon.lines[-10:],
        )
        assert get("status/devices/thermal")["ok"] is True
    finally:
        sub.undeclare()
        session.close()
