"""Benchmark (not a test): the daemon on the simulated kiln in real time, drive task at 1 kHz.

Prints, for the drive task: wake latency p50/p99/max, compute time per cycle (the algorithms:
speed estimator, cascade PI, torque observer) and whole busy time per cycle (read + compute +
write + publish, where read includes stepping the simulated plant), overruns and missed slots;
the same for the thermal task; the process's peak RSS; and, run at the same time for comparison,
cyclictest's p50/p99/max at the same 1 kHz interval (Debian package rt-tests), under the same
scheduling policy as the daemon (SCHED_OTHER unless --fifo).

    python benchmarks/drive_loop.py --duration 60
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import uuid

import numpy as np

from kilnd.bus.publisher import SignalPublisher
from kilnd.bus.session import open_session
from kilnd.config import load_config, parse_config
from kilnd.config.zenoh import ZenohSettings
from kilnd.runtime.daemon import Daemon


def percentiles_us(x: np.ndarray) -> str:
    p50, p99 = np.percentile(x, [50, 99]) * 1e6
    return f"p50 {p50:8.1f}  p99 {p99:8.1f}  max {x.max() * 1e6:9.1f} us"


def start_cyclictest(duration: float, interval_us: int, fifo: bool) -> subprocess.Popen | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        print("cyclictest: not installed (apt-get install rt-tests); skipped")
        return None
    loops = int(duration * 1e6 / interval_us)
    policy = ["-p", "80"] if fifo else ["--policy=other"]
    return subprocess.Popen(
        [exe, "-q", "-i", str(interval_us), "-l", str(loops), "-h", "20000", *policy],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def cyclictest_summary(out: str) -> str:
    hist = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", out, re.M)]
    total = sum(c for _, c in hist)
    mx = re.search(r"# Max Latencies: (\d+)", out)
    overflows = re.search(r"# Histogram Overflows: (\d+)", out)
    if not total or mx is None:
        return "cyclictest: no histogram in output:\n" + out[-500:]
    cum, p50, p99 = 0, None, None
    for us, c in hist:
        cum += c
        if p50 is None and cum >= 0.5 * total:
            p50 = us
        if p99 is None and cum >= 0.99 * total:
            p99 = us
    over = int(overflows.group(1)) if overflows else 0
    if p99 is None:  # more than 1 % beyond the 20 ms histogram
        p99 = "> 20000"
    return f"p50 {p50:>8}  p99 {p99:>8}  max {int(mx.group(1)):9d} us  ({total + over} samples)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", nargs="?", default=None)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument(
        "--fifo", action="store_true", help="run the drive task and cyclictest at SCHED_FIFO 80 (needs CAP_SYS_NICE)"
    )
    args = ap.parse_args()

    cfg = load_config(args.config)
    if args.fifo:
        data = cfg.model_dump()
        data["loop"]["drive"]["fifo_priority"] = 80
        cfg = parse_config(data)
    # A real Zenoh session, alone on this machine: its own prefix, no scouting, loopback only.
    prefix = f"kilnbench/{uuid.uuid4().hex[:8]}"
    zs = ZenohSettings(mode="peer", prefix=prefix, listen=["tcp/127.0.0.1:0"], multicast_scouting=False)
    session = open_session(zs)
    publisher = SignalPublisher(session, prefix)
    rate = cfg.loop.drive.rate_hz
    daemon = Daemon(cfg, publisher, record=int(args.duration * rate) + 100)
    cyc = start_cyclictest(args.duration, int(round(1e6 / rate)), args.fifo)
    print(
        f"running {args.duration:g} s: drive {rate:g} Hz (publish {cfg.loop.drive.publish_hz} Hz), "
        f"thermal {cfg.loop.thermal.rate_hz:g} Hz, {len(cfg.thermal.slices)} slices, "
        f"python {sys.version.split()[0]}, {os.cpu_count()} cpus",
        flush=True,
    )
    daemon.run(args.duration)
    publisher.close()
    session.close()
    for runner in daemon.runners:
        st, grid = runner.stats, runner.grid
        s = st.samples[: st.n_samples]
        print(f"\n[{st.task}] {st.cycles} cycles, period {st.period * 1e3:g} ms")
        print(f"  wake latency   {percentiles_us(s[:, 0])}")
        print(f"  compute        {percentiles_us(s[:, 1])}")
        print(f"  busy (r+c+w+p) {percentiles_us(s[:, 2])}")
        print(
            f"  overruns {grid.overruns}, missed slots {grid.missed_slots}, cycle errors {st.errors}, "
            f"thread settings {runner.rt}"
        )
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"\npeak RSS {rss_mb:.1f} MB (the daemon process incl. the Zenoh runtime)")
    if cyc is not None:
        out, _ = cyc.communicate(timeout=args.duration + 30)
        print(f"cyclictest     {cyclictest_summary(out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
