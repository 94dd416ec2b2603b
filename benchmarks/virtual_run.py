"""Benchmark (not a test): `kilnd run --virtual` on the simulated kiln, as fast as the CPU allows.

Builds the daemon as `kilnd run --virtual --no-bus` does (or with a real Zenoh session on
loopback, `--bus`), runs DURATION simulated seconds and prints the loop's wall time, CPU time,
the drive cycles run, microseconds per drive cycle and the real-time factor (simulated seconds
per wall second). `--profile` runs it under cProfile and prints the top functions by their own
time; `--repeat N` runs N times in one process and prints each run and the best.

    python benchmarks/virtual_run.py --duration 60
    python benchmarks/virtual_run.py --duration 120 --profile 25
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
import uuid


def run_once(
    config: str | None, duration: float, bus: bool, profile: cProfile.Profile | None
) -> tuple[float, float, int]:
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.config import load_config
    from kilnd.loop.clock import VirtualClock
    from kilnd.runtime.daemon import Daemon

    cfg = load_config(config)
    session = None
    if bus:
        from kilnd.bus.publisher import SignalPublisher
        from kilnd.bus.session import open_session
        from kilnd.config.zenoh import ZenohSettings

        prefix = f"kilnbench/{uuid.uuid4().hex[:8]}"
        zs = ZenohSettings(mode="peer", prefix=prefix, listen=["tcp/127.0.0.1:0"], multicast_scouting=False)
        session = open_session(zs)
        publisher = SignalPublisher(session, prefix)
    else:
        publisher = MemoryPublisher()
    daemon = Daemon(cfg, publisher, clock=VirtualClock(wall_offset=time.time()))
    c0, w0 = time.process_time(), time.perf_counter()
    if profile is not None:
        profile.enable()
    daemon.run(duration)
    if profile is not None:
        profile.disable()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if session is not None:
        publisher.close()
        session.close()
    return wall, cpu, daemon.runners[0].stats.cycles


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", nargs="?", default=None, help="TOML config (default: the shipped lab kiln)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--repeat", type=int, default=1, help="runs in this process; the best is reported too")
    ap.add_argument("--bus", action="store_true", help="publish into a real Zenoh session (loopback, no subscriber)")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile: print the top N by own time")
    args = ap.parse_args()
    best = None
    for k in range(args.repeat):
        prof = cProfile.Profile() if args.profile else None
        wall, cpu, cycles = run_once(args.config, args.duration, args.bus, prof)
        us = wall / max(cycles, 1) * 1e6
        print(
            f"run {k + 1}: {args.duration:g} s simulated in {wall:.3f} s wall ({cpu:.3f} s CPU), "
            f"{cycles} drive cycles, {us:.2f} us/cycle, {args.duration / wall:.1f}x real time",
            flush=True,
        )
        best = wall if best is None else min(best, wall)
        if prof is not None:
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(args.profile)
            print(s.getvalue())
    if args.repeat > 1 and best is not None:
        print(f"best: {best:.3f} s wall, {args.duration / best:.1f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
