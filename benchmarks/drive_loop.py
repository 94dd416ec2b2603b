"""Benchmark (not a test): the daemon on the simulated kiln in real time, drive task at 1 kHz,
against cyclictest in the same window.

Runs the daemon with a real Zenoh session (its own prefix, loopback, no subscriber) and records
every drive cycle; at the same time cyclictest (Debian package rt-tests) wakes at the same 1 kHz
under the same scheduling policy. Prints, for the drive task: wake latency mean, p50, p99,
p99.9 and max; the late share (cycles that ended past the next deadline: overruns) and the share
of wake-ups later than 900 us (what cyclictest's "late" is measured as); compute and busy time
(read incl. the simulated plant's step + compute + write + publish); the spin's CPU cost; the
garbage collections (how many, how many in the drive's thread, the longest); the thermal task's
busy time; and the same latency figures for cyclictest.

The daemon's real-time options: --fifo (drive thread and cyclictest at SCHED_FIFO 80),
--thermal-fifo PRIO (the thermal task's thread too), --mlockall (loop.mlockall; cyclictest -m),
--gc slack|automatic (loop.gc), --spin-us N (loop.drive.spin_us), --gil-us N
(loop.gil_switch_interval_s).

    python benchmarks/drive_loop.py --duration 20
    python benchmarks/drive_loop.py --duration 20 --fifo --thermal-fifo 70 --mlockall --spin-us 30
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import uuid

import numpy as np

from kilnd.bus.publisher import SignalPublisher
from kilnd.bus.session import open_session
from kilnd.config import load_config, parse_config
from kilnd.config.zenoh import ZenohSettings
from kilnd.runtime.daemon import Daemon

LATE_US = 900.0  # a wake-up this late leaves a 1 kHz cycle ~100 us: cyclictest's "late"


def latency_line(us: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    late = 100.0 * float(np.mean(us > LATE_US))
    return (
        f"mean {us.mean():7.1f}  p50 {p50:7.1f}  p99 {p99:7.1f}  p99.9 {p999:8.1f}  max {us.max():9.1f} us"
        f"  > {LATE_US:.0f} us: {late:.3f} %"
    )


def start_cyclictest(duration: float, interval_us: int, fifo: bool, mlock: bool) -> subprocess.Popen | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        print("cyclictest: not installed (apt-get install rt-tests); skipped")
        return None
    loops = int(duration * 1e6 / interval_us)
    policy = ["-p", "80"] if fifo else ["--policy=other"]
    return subprocess.Popen(
        [exe, "-q", "-i", str(interval_us), "-l", str(loops), "-h", "20000", *policy, *(["-m"] if mlock else [])],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def cyclictest_latencies(out: str) -> np.ndarray | None:
    """The histogram as samples (1 us bins; the overflows at 20 ms)."""
    hist = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", out, re.M)]
    overflows = re.search(r"# Histogram Overflows: (\d+)", out)
    if not hist:
        return None
    us = np.repeat([a for a, _ in hist], [b for _, b in hist]).astype(float)
    over = int(overflows.group(1)) if overflows else 0
    mx = re.search(r"# Max Latencies: (\d+)", out)
    if over:
        us = np.concatenate([us, np.full(over, float(mx.group(1)) if mx else 20000.0)])
    if mx and us.size:
        us[np.argmax(us)] = max(us.max(), float(mx.group(1)))  # the histogram's top bin: its true max
    return us


def attribute_late(daemon: Daemon, late_us: float = 300.0) -> None:
    """Where the drive's late wake-ups (> late_us) fall: within a thermal cycle (its wake to the
    end of its busy time, plus one drive period), within a garbage collection, or elsewhere (the
    machine: cyclictest sees those too)."""
    d, th = daemon.runners[0].stats, daemon.runners[1].stats
    ds, ts = d.samples[: d.n_samples], th.samples[: th.n_samples]
    if ds.shape[1] < 4:
        return  # a daemon that records no wake times (before kilnd's loop statistics had them)
    late = ds[ds[:, 0] * 1e6 > late_us]
    if not late.size:
        print(f"\nlate wake-ups (> {late_us:g} us): none")
        return
    wake = late[:, 3] - late[:, 0]  # the deadline the cycle was late for
    period = daemon.drive.period
    thermal = np.zeros(len(wake), dtype=bool)
    for t0, busy in zip(ts[:, 3], ts[:, 2]):
        thermal |= (wake >= t0 - period) & (wake <= t0 + busy + period)
    collecting = np.zeros(len(wake), dtype=bool)
    mon = getattr(daemon, "gc_monitor", None)
    for t0, took, _ in mon.events if mon is not None else ():
        collecting |= (wake >= t0 - period) & (wake <= t0 + took + period)
    n = len(wake)
    print(
        f"\nlate wake-ups (> {late_us:g} us): {n} ({100.0 * n / max(d.n_samples, 1):.3f} %): during a thermal cycle "
        f"{int(thermal.sum())}, during a garbage collection {int(collecting.sum())}, neither "
        f"{int((~thermal & ~collecting).sum())}; thermal cycles cover "
        f"{100.0 * float(np.sum(ts[:, 2] + 2 * period)) / max(float(ds[-1, 3] - ds[0, 3]), 1e-9):.2f} % of the time"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", nargs="?", default=None)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--fifo", action="store_true", help="drive task and cyclictest at SCHED_FIFO 80 (CAP_SYS_NICE)")
    ap.add_argument(
        "--thermal-fifo", type=int, default=None, metavar="PRIO", help="the thermal task at SCHED_FIFO PRIO too"
    )
    ap.add_argument("--mlockall", action="store_true", help="loop.mlockall (cyclictest -m)")
    ap.add_argument("--gc", choices=("slack", "automatic"), default=None, help="loop.gc (default: the config's)")
    ap.add_argument("--spin-us", type=float, default=None, help="loop.drive.spin_us")
    ap.add_argument("--gil-us", type=float, default=None, help="loop.gil_switch_interval_s in us")
    ap.add_argument("--no-cyclictest", action="store_true")
    args = ap.parse_args()

    data = load_config(args.config).model_dump()
    loop = data["loop"]
    if args.fifo:
        loop["drive"]["fifo_priority"] = 80
    if args.thermal_fifo is not None:
        loop["thermal"]["fifo_priority"] = args.thermal_fifo
    if args.mlockall:
        loop["mlockall"] = True
    if args.gc is not None:
        loop["gc"] = args.gc
    if args.spin_us is not None:
        loop["drive"]["spin_us"] = args.spin_us
    if args.gil_us is not None:
        loop["gil_switch_interval_s"] = args.gil_us * 1e-6
    cfg = parse_config(data)
    prefix = f"kilnbench/{uuid.uuid4().hex[:8]}"
    zs = ZenohSettings(mode="peer", prefix=prefix, listen=["tcp/127.0.0.1:0"], multicast_scouting=False)
    session = open_session(zs)
    publisher = SignalPublisher(session, prefix)
    rate = cfg.loop.drive.rate_hz
    daemon = Daemon(cfg, publisher, record=int(args.duration * rate) + 100)
    interval_us = int(round(1e6 / rate))
    cyc = None if args.no_cyclictest else start_cyclictest(args.duration, interval_us, args.fifo, args.mlockall)
    lp = cfg.loop
    print(
        f"running {args.duration:g} s: drive {rate:g} Hz (publish {lp.drive.publish_hz} Hz), thermal "
        f"{lp.thermal.rate_hz:g} Hz, {len(cfg.thermal.slices)} slices; "
        f"{'SCHED_FIFO 80' if args.fifo else 'SCHED_OTHER'}, "
        f"mlockall {getattr(lp, 'mlockall', False)}, gc {getattr(lp, 'gc', 'automatic')}, "
        f"spin {getattr(lp.drive, 'spin_us', 0.0):g} us, GIL switch "
        f"{lp.gil_switch_interval_s * 1e6:g} us; python {sys.version.split()[0]}, {os.cpu_count()} cpus",
        flush=True,
    )
    cpu0, wall0 = time.process_time(), time.monotonic()
    daemon.run(args.duration)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    publisher.close()
    session.close()
    for runner in daemon.runners:
        st, grid = runner.stats, runner.grid
        s = st.samples[: st.n_samples] * 1e6
        lat, comp, busy = s[:, 0], s[:, 1], s[:, 2]
        print(f"\n[{st.task}] {st.cycles} cycles, period {st.period * 1e3:g} ms, thread settings {runner.rt}")
        print(f"  wake latency   {latency_line(lat)}")
        print(f"  compute        p50 {np.percentile(comp, 50):7.1f}  p99 {np.percentile(comp, 99):7.1f} us")
        b50, b99 = np.percentile(busy, [50, 99])
        print(f"  busy (r+c+w+p) p50 {b50:7.1f}  p99 {b99:7.1f}  max {busy.max():9.1f} us")
        late = 100.0 * grid.overruns / max(st.cycles, 1)
        print(
            f"  late (overruns) {grid.overruns} ({late:.3f} %), missed slots {grid.missed_slots}, "
            f"cycle errors {st.errors}"
        )
    attribute_late(daemon)
    mon = getattr(daemon, "gc_monitor", None)
    if mon is not None:
        t = mon.totals
        print(
            f"\ngarbage collections: {sum(t.counts)} (gen 0/1/2: {t.counts}), by thread {mon.by_task}, "
            f"longest {t.longest * 1e6:.0f} us, total {t.total * 1e3:.1f} ms"
        )
    spin = getattr(daemon.runners[0], "spin_s", 0.0)
    if spin:
        print(f"spin {spin * 1e6:g} us per drive cycle: ~{spin * rate * 100:.1f} % of a CPU by its budget")
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"process CPU {cpu / wall * 100:.0f} % of one core over {wall:.1f} s; peak RSS {rss_mb:.1f} MB")
    if cyc is not None:
        out, _ = cyc.communicate(timeout=args.duration + 30)
        us = cyclictest_latencies(out)
        if us is None:
            print("cyclictest: no histogram in its output:\n" + out[-500:])
        else:
            print(f"cyclictest     {latency_line(us)}  ({us.size} wake-ups)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
