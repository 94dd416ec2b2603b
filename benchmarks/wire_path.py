"""Benchmark (not a test): cycle times of the drive and thermal tasks over the emulated wire
path — `kilnd sim-hardware` (Modbus TCP T7, DAQmx gRPC NI 9203, serial MFC) and `kilnd run`,
both on config/bench.toml, as separate processes. Prints the daemon's own loop statistics
(`status/loop/{task}`), aggregated over the run after a warm-up.

    python benchmarks/wire_path.py --duration 30 [--latency-ms 6.5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import zenoh

from sim_hardware.bench import free_port, isolated_bench_config

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--latency-ms", type=float, default=0.0, help="added to every T7 transaction")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="kilnd-wire-"))
    prefix, zport = f"kilnbench/{uuid.uuid4().hex[:8]}", free_port()
    cfg = isolated_bench_config(tmp, prefix, zport)
    kilnd = [sys.executable, "-m", "kilnd.cli"]
    sim = subprocess.Popen(
        kilnd + ["sim-hardware", str(cfg)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        cwd=ROOT,
    )
    for line in sim.stdout:
        if line.strip() == "ready":
            break
    if args.latency_ms:
        sim.stdin.write(f"latency t7 {args.latency_ms / 1000}\n")
        sim.stdin.flush()
    daemon = subprocess.Popen(
        kilnd + ["run", str(cfg), "--duration", str(args.duration + args.warmup + 5)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    reports: dict[str, list[dict]] = {"drive": [], "thermal": []}
    t_start = time.monotonic()

    def on_status(sample) -> None:
        if time.monotonic() - t_start > args.warmup:
            r = json.loads(sample.payload.to_bytes())
            reports[r["task"]].append(r)

    sub = session.declare_subscriber(f"{prefix}/status/loop/*", on_status)
    time.sleep(args.warmup + args.duration)
    sub.undeclare()
    session.close()
    daemon.terminate()
    daemon.wait(15)
    sim.terminate()
    sim.wait(10)
    print(f"wire path, {args.duration:g} s after {args.warmup:g} s warm-up, T7 latency +{args.latency_ms:g} ms")
    for task, rs in reports.items():
        if len(rs) < 2:
            print(f"[{task}] no statistics received")
            continue
        cycles = rs[-1]["cycles"] - rs[0]["cycles"]
        overruns = rs[-1]["overruns"] - rs[0]["overruns"]

        def agg(phase: str) -> str:
            xs = [r[f"{phase}_us"] for r in rs if r[f"{phase}_us"]["mean"] is not None]
            mean = sum(x["mean"] for x in xs) / len(xs)
            return f"mean {mean / 1000:7.2f} ms, max {max(x['max'] for x in xs) / 1000:7.2f} ms"

        print(f"[{task}] period {rs[0]['period_s'] * 1000:g} ms, {cycles} cycles, {overruns} overruns")
        for phase in ("latency", "read", "write", "busy"):
            print(f"  {phase:8s} {agg(phase)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
