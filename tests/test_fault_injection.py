"""Fault injection through the protocol emulators, against `kilnd run` as a separate process:
an open thermocouple (-9999 over Modbus), a 2 mA pyrometer loop (over DAQmx gRPC), a frozen and
an impossible reading. Each is asserted where an operator sees it -- the signal's quality and
fault, the virtual sensors derived from it, the sensor alarm -- and the drive task, which
shares the T7, keeps cycling with its signals good."""

from __future__ import annotations

import time

import pytest
from conftest import wait_until
from daemon_process import Proc, kilnd_args
from test_bench_hil import subscribe

from sim_hardware.bench import free_port, isolated_bench_config

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty


def _cycles(latest, prefix):
    return latest.get(f"{prefix}/status/loop/drive", {}).get("cycles", 0)


def test_sensor_faults_degrade_only_their_signals_and_raise_alarms(tmp_path, key_prefix):
    zport = free_port()
    cfg = isolated_bench_config(tmp_path, key_prefix, zport, "[signals]\nfrozen_s = 3.0\n[thermal]\nsettle_s = 0.0\n")
    sim = Proc(kilnd_args("sim-hardware", str(cfg)), stdin=True)
    daemon = session = sub = None
    try:
        sim.expect("ready", 30)
        daemon = Proc(kilnd_args("run", str(cfg), "--duration", "120"))
        session, sub, latest, history = subscribe(f"tcp/127.0.0.1:{zport}", f"{key_prefix}/**")
        p = key_prefix

        def q(sig):
            return latest.get(f"{p}/{sig}", {}).get("quality")

        assert wait_until(
            lambda: (
                q("thermal/slice/3/t2") == "good"
                and q("pyrometer/1/temperature") == "good"
                and q("drive/speed") == "good"
                and q("thermal/slice/3/t1_hat") == "good"
            ),
            40.0,
        ), daemon.lines[-20:]
        cycles0, t0 = _cycles(latest, p), time.monotonic()

        # Open thermocouple: the T7 returns -9999; that signal is bad (device), its slice's
        # observers hold the last good value (uncertain), the sensor alarm raises.
        sim.send("sensor thermal/slice/3/t2 open")
        sim.expect("ok sensor", 5)
        assert wait_until(lambda: q("thermal/slice/3/t2") == "bad", 5.0)
        assert latest[f"{p}/thermal/slice/3/t2"]["fault"] == "device"
        assert wait_until(lambda: q("thermal/slice/3/t1_hat") == "uncertain", 5.0)
        alarm = f"{p}/alarms/sensor/thermal/slice/3/t2"
        assert wait_until(lambda: latest.get(alarm, {}).get("state") == "unack", 6.0)
        # 2 mA on the pyrometer loop (NAMUR NE 43 failure), over the real nidaqmx path.
        sim.send("sensor ni ai0 current 2.0")
        sim.expect("ok sensor", 5)
        assert wait_until(lambda: q("pyrometer/1/temperature") == "bad", 5.0)
        # A frozen reading (bit-identical) and a physically impossible one.
        sim.send("sensor thermal/slice/5/t3 freeze")
        sim.expect("ok sensor", 5)
        sim.send("sensor thermal/slice/2/t4 value 3000")
        sim.expect("ok sensor", 5)
        assert wait_until(lambda: latest.get(f"{p}/thermal/slice/5/t3", {}).get("fault") == "frozen", 10.0)
        assert wait_until(lambda: latest.get(f"{p}/thermal/slice/2/t4", {}).get("fault") == "out_of_range", 5.0)
        assert wait_until(lambda: q("thermal/slice/5/t1_hat") == "uncertain", 3.0)

        # Everything else stays good: other slices, the other NI channel, the drive.
        for sig in (
            "thermal/slice/1/t2",
            "thermal/slice/3/t3",
            "thermal/slice/1/t1_hat",
            "pyrometer/2/temperature",
            "burner/fuel_flow",
            "drive/speed",
            "drive/torque_hat",
        ):
            assert q(sig) == "good", (sig, latest.get(f"{p}/{sig}"))
        # The drive task (on the same T7) kept its rate through it all.
        assert wait_until(lambda: _cycles(latest, p) > cycles0, 3.0)
        elapsed = time.monotonic() - t0
        rate = latest[f"{p}/status/loop/drive"]["period_s"]
        assert _cycles(latest, p) - cycles0 >= 0.8 * (elapsed - 1.5) / rate
        assert latest[f"{p}/status/loop/drive"]["errors"] == 0

        # Cleared: qualities recover; the (unlatched) sensor alarm returns to normal.
        sim.send("sensor clear-all")
        sim.expect("ok", 5)
        assert wait_until(
            lambda: (
                q("thermal/slice/3/t2") == "good"
                and q("pyrometer/1/temperature") == "good"
                and q("thermal/slice/5/t3") == "good"
                and q("thermal/slice/2/t4") == "good"
            ),
            10.0,
        )
        assert wait_until(lambda: latest[alarm]["state"] == "normal", 5.0)
        assert wait_until(lambda: q("thermal/slice/3/t1_hat") == "good", 5.0)
    finally:
        if sub is not None:
            sub.undeclare()
            session.close()
        if daemon is not None:
            daemon.stop()
        sim.stop()
