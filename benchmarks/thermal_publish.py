"""Benchmark (not a test): the thermal task's publish() through a real Zenoh SignalPublisher.

The lab kiln (10 slices) on the simulated backend, a Zenoh peer on loopback with its own prefix;
optionally a subscriber to every key in another process (`--subscriber`), which makes each put
cost more (zenoh then serialises and sends). Prints the median and minimum of publish() per
cycle, the samples and status objects it puts, and the same with the simulation's ground truth
turned off (`publish_sim_truth = false`: what a real kiln publishes). `--method kalman` runs the
Kalman filter (its estimates carry `std`).

    python benchmarks/thermal_publish.py --cycles 200
    python benchmarks/thermal_publish.py --cycles 200 --subscriber
    python benchmarks/thermal_publish.py --cycles 200 --method kalman
    python benchmarks/thermal_publish.py --cycles 200 --profile    # cProfile of publish(), top 15
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import subprocess
import sys
import textwrap
import time
import uuid


def _subscriber(endpoint: str, prefix: str) -> subprocess.Popen:
    code = textwrap.dedent(
        f"""
        import os, sys, zenoh
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", '["{endpoint}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        s = zenoh.open(conf)
        n = [0]
        sub = s.declare_subscriber("{prefix}/**", lambda sample: n.__setitem__(0, n[0] + 1))
        print("ready", flush=True)
        sys.stdin.read()
        print(n[0], flush=True)
        os._exit(0)  # without waiting for zenoh's threads
        """
    )
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def run(
    truth: bool, cycles: int, with_subscriber: bool, method: str = "rise", profile: bool = False
) -> tuple[list[float], int, int]:
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import open_session
    from kilnd.config import load_config, parse_config
    from kilnd.config.zenoh import ZenohSettings
    from kilnd.runtime.backends import load_backend
    from kilnd.tasks.thermal import ThermalTask

    data = load_config(None).model_dump()
    data["zenoh"]["publish_sim_truth"] = truth
    data["thermal"]["method"] = method
    cfg = parse_config(data)
    prefix = f"kilnbench/{uuid.uuid4().hex[:8]}"
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohSettings(mode="peer", prefix=prefix, listen=[endpoint], multicast_scouting=False))
    sub = None
    if with_subscriber:
        sub = _subscriber(endpoint, prefix)
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        time.sleep(1.0)  # the subscription reaches the publisher's session
    pub = SignalPublisher(session, prefix)
    backend = load_backend(cfg)
    part = cfg.thermal_part()
    task = ThermalTask(part, backend.hardware("thermal", part.inputs, []), pub)
    task.start(0.0)
    sent0 = sum(pub.sent(h) for h in range(len(pub)))
    times = []
    wall = time.time()
    prof = cProfile.Profile() if profile else None
    for k in range(cycles):
        t = float(k)
        task.read(t, 1.0)
        task.compute(t, 1.0)
        if prof is not None:
            prof.enable()
        t0 = time.perf_counter()
        task.publish(t, wall + t)
        times.append(time.perf_counter() - t0)
        if prof is not None:
            prof.disable()
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
    sent = sum(pub.sent(h) for h in range(len(pub))) - sent0
    received = -1
    if sub is not None:
        time.sleep(0.5)
        out, _ = sub.communicate("", timeout=10)
        received = int(out.strip().splitlines()[-1])
    pub.close()
    session.close()
    return times, sent // cycles, received


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=200)
    ap.add_argument("--subscriber", action="store_true", help="a subscriber to every key in another process")
    ap.add_argument("--method", choices=("rise", "kalman"), default="rise", help="thermal.method")
    ap.add_argument(
        "--profile", action="store_true", help="print a cProfile of publish() (slower: its figures are not the timings)"
    )
    args = ap.parse_args()
    for truth in (True, False):
        times, per_cycle, received = run(truth, args.cycles, args.subscriber, args.method, args.profile)
        body = times[5:]
        got = f", subscriber received {received}" if received >= 0 else ""
        print(
            f"publish_sim_truth={str(truth).lower():5s}: {per_cycle} puts per cycle, publish() median "
            f"{statistics.median(body) * 1e3:.3f} ms, min {min(body) * 1e3:.3f} ms{got}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
