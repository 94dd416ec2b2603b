"""Hardware in the loop: `kilnd sim-hardware` (Modbus TCP T7, DAQmx gRPC NI 9203, serial MFC on
a pseudo-terminal) and `kilnd run` as separate processes, watched through a Zenoh subscriber."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh
from conftest import wait_until
from daemon_process import Proc, kilnd_args

from sim_hardware.bench import free_port, isolated_bench_config

pytestmark = pytest.mark.hil  # the protocol emulators, on real sockets / a pty

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def bench(tmp_path, key_prefix):
    zport = free_port()
    cfg = isolated_bench_config(tmp_path, key_prefix, zport, "[drive]\nspeed_ref_profile = [[0.0, 1.8], [8.0, 2.0]]\n")
    sim = Proc(kilnd_args("sim-hardware", str(cfg)), stdin=True)
    daemon = None
    try:
        sim.expect("ready", 30)
        daemon = Proc(kilnd_args("run", str(cfg), "--duration", "120"))
        yield sim, daemon, key_prefix, f"tcp/127.0.0.1:{zport}"
    finally:
        if daemon is not None:
            daemon.stop()
        sim.stop()


def subscribe(endpoint: str, keyexpr: str):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    latest: dict[str, dict] = {}
    history: dict[str, list[tuple[float, dict]]] = {}

    def on_sample(sample) -> None:
        key, payload = str(sample.key_expr), json.loads(sample.payload.to_bytes())
        latest[key] = payload
        history.setdefault(key, []).append((time.monotonic(), payload))

    sub = session.declare_subscriber(keyexpr, on_sample)
    return session, sub, latest, history


def test_every_signal_flows_over_the_wire_and_the_drive_follows_a_step(bench):
    sim, daemon, prefix, endpoint = bench
    session, sub, latest, history = subscribe(endpoint, f"{prefix}/**")
    try:
        measured = [f"thermal/slice/{n}/{q}" for n in range(1, 11) for q in ("t1", "t2", "t3", "t4")]
        measured += [
            "pyrometer/1/temperature",
            "pyrometer/2/temperature",
            "burner/fuel_flow",
            "burner/air_flow",
            "drive/speed",
            "drive/armature_current",
        ]
        virtual = [f"thermal/slice/{n}/{q}" for n in range(1, 11) for q in ("t1_hat", "q_hat")]
        virtual += ["drive/torque_hat"]
        keys = [f"{prefix}/{k}" for k in measured + virtual]

        def all_good():
            return all(k in latest and latest[k]["quality"] == "good" for k in keys[: len(measured)]) and all(
                k in latest and latest[k]["quality"] in ("good", "uncertain") for k in keys[len(measured) :]
            )

        assert wait_until(all_good, 40.0), {
            k: latest.get(k, {}).get("quality") for k in keys if latest.get(k, {}).get("quality") != "good"
        }
        for task in ("drive", "thermal"):
            assert wait_until(lambda: latest.get(f"{prefix}/status/devices/{task}", {}).get("ok") is True, 5.0)
        # Plausible values through the wire: the lab kiln starts hot (slice 3's T2 is ~710 degC).
        assert 650 < latest[f"{prefix}/thermal/slice/3/t2"]["value"] < 770
        assert 1150 < latest[f"{prefix}/pyrometer/1/temperature"]["value"] < 1350
        fuel = latest[f"{prefix}/burner/fuel_flow"]["value"]
        assert 17.0 < fuel < 19.0  # read digitally from the serial MFC

        # The speed reference steps from 1.8 to 2.0 kiln rpm 8 s after start (ramped 0.5 rpm/s).
        def speed_settled(target):
            # Over the last 2 s: the mean on target, no sample far off (a loaded CI machine
            # makes a 100 Hz loop over three TCP transactions jittery, not unstable).
            h = history.get(f"{prefix}/drive/speed", [])
            recent = [p["value"] for t, p in h if t > time.monotonic() - 2.0]
            return (
                len(recent) > 10
                and abs(sum(recent) / len(recent) - target) < 0.02 * target
                and all(abs(v - target) < 0.1 * target for v in recent)
            )

        assert wait_until(lambda: speed_settled(2.0), 40.0), (
            history.get(f"{prefix}/drive/speed", [])[-5:],
            latest.get(f"{prefix}/status/drive"),
            daemon.lines[-15:],
        )
        assert latest[f"{prefix}/drive/speed_ref"]["value"] == pytest.approx(2.0)

        # Unplug the T7: its signals go bad, the NI's stay good, the loop keeps running.
        sim.send("stop t7")
        sim.expect("ok t7 stopped", 5)
        t1_key, pyro_key = f"{prefix}/thermal/slice/3/t2", f"{prefix}/pyrometer/1/temperature"
        assert wait_until(lambda: latest[t1_key]["quality"] == "bad", 10.0)
        assert wait_until(lambda: latest[f"{prefix}/drive/speed"]["quality"] == "bad", 5.0)
        assert latest[pyro_key]["quality"] == "good"
        assert wait_until(lambda: latest[f"{prefix}/status/devices/thermal"]["ok"] is False, 5.0)
        cycles = latest[f"{prefix}/status/loop/thermal"]["cycles"]
        assert wait_until(lambda: latest[f"{prefix}/status/loop/thermal"]["cycles"] >= cycles + 2, 5.0)
        # Plug it back in: the daemon reconnects in the background and the signals recover.
        sim.send("start t7")
        sim.expect("ok t7", 5)
        assert wait_until(lambda: latest[t1_key]["quality"] == "good", 40.0)
        assert wait_until(lambda: latest[f"{prefix}/drive/speed"]["quality"] == "good", 10.0)
    finally:
        sub.undeclare()
        session.close()
