"""Soak run (a script, not a test): the daemon against the protocol emulators for an hour, watching
for memory growth, overruns and lost samples.

    python benchmarks/soak.py [--duration 3600] [--config config/bench.toml] [--warmup 120]
                              [--interval 60] [--keep]

It starts `kilnd sim-hardware` (Modbus TCP T7, DAQmx gRPC NI 9203, serial MFC) and `kilnd run` as
separate processes on an isolated copy of the bench config (own key prefix, Zenoh and device
ports, pty links), subscribes to every key of the daemon over Zenoh, and every --interval
seconds (and at the end) prints:

- the daemon's RSS (VmRSS of /proc/PID/status, sampled every 5 s) and, after the warm-up (the
  first --warmup seconds, when imports, caches and zenoh's buffers settle), its growth: the
  slope of a least-squares line in MB/h, the growth that line gives over the measured span, and
  the raw growth (last sample minus the first after the warm-up);
- overruns, missed slots and errors per task, from the daemon's own `status/loop/{task}`;
- samples received per signal against those the daemon published. Expected: a task publishes
  its signals every publish_every-th cycle (loop.<task>.publish_hz), so between two of its
  loop reports (cycles N1 at ts T1, N2 at T2) each of its signals is published
  published(N2) - published(N1) times, and the samples received with T1 < ts <= T2 are
  counted (a sample's ts is its cycle's, the report's ts is taken after that cycle's publish).
  A report is used 3 s after it arrived, so samples still in flight are not counted as lost.
  The first report heard is the baseline: missing the daemon's start-up does not count as loss;
- publish errors as the daemon reports them, if its loop status carries a `publish_errors`
  count (kilnd.bus.publisher counts failed puts per signal; zenoh's congestion control DROP
  drops silently, which only the subscriber's count sees).

At the end a summary table; exit status 0 if the aims are met (RSS growth after the warm-up
below 1 MB, by the fitted line and raw; no sample dropped; both processes alive throughout),
1 otherwise (also when interrupted). Ctrl-C, SIGTERM or SIGHUP stop it early, with the summary
of what was measured. The children are in their own sessions and get SIGTERM from the kernel if
this script dies (PR_SET_PDEATHSIG), so none outlives it.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import zenoh

from kilnd.config import load_config
from sim_hardware.bench import DEFAULT_BENCH, free_port, isolated_bench_config

ROOT = Path(__file__).resolve().parents[1]
RSS_EVERY_S = 5.0
SETTLE_S = 3.0  # a loop report is used this long after it arrived: its samples have arrived too
KEEP_TS_S = 30.0  # per signal, the timestamps of this much recent arrival are kept
AIM_GROWTH_MB = 1.0
NOT_SIGNALS = ("status/", "alarms/", "cmd/")  # objects, not per-cycle samples
# The cycle (1-based) a task's first publication falls on, modulo publish_every: the drive
# publishes when cycle % n == 0, the thermal task when (cycle - 1) % n == 0 (kilnd/tasks/).
PHASE = {"drive": 0, "thermal": 1}


def task_of(signal_name: str) -> str | None:
    if signal_name.startswith(NOT_SIGNALS):
        return None
    return "drive" if signal_name.startswith(("drive/", "sim/drive/")) else "thermal"


def published(task: str, cycles: int, every: int) -> int:
    """How many of cycles 1..cycles published (see PHASE)."""
    phase = PHASE[task]
    return (cycles - phase) // every + (1 if phase else 0) if cycles >= max(phase, 1) else 0


class Signal:
    __slots__ = ("total", "recent")

    def __init__(self) -> None:
        self.total = 0
        self.recent: collections.deque[float] = collections.deque()

    def add(self, ts: float) -> None:
        self.total += 1
        self.recent.append(ts)
        while self.recent and self.recent[0] < ts - KEEP_TS_S:
            self.recent.popleft()

    def upto(self, ts: float) -> int:
        """Samples received with a ts at or before ``ts`` (one publisher: they arrive in order)."""
        later = 0
        for x in reversed(self.recent):
            if x <= ts:
                break
            later += 1
        return self.total - later


class Monitor:
    """The zenoh callback side: counts samples per signal, keeps the loop reports."""

    def __init__(self, prefix: str, every: dict[str, int]) -> None:
        self.prefix = prefix + "/"
        self.every = every
        self.lock = threading.Lock()
        self.signals: dict[str, Signal] = {}
        self.pending: list[tuple[float, dict]] = []  # (arrival, loop report) not yet settled
        self.first: dict[str, dict] = {}  # per task: the baseline checkpoint
        self.last: dict[str, dict] = {}  # per task: the latest settled checkpoint
        self.reports: dict[str, dict] = {}  # per task: the latest loop report
        self.max_consecutive: dict[str, int] = collections.defaultdict(int)
        self.undecodable = 0

    def __call__(self, sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self.prefix):
            return
        name = key[len(self.prefix) :]
        try:
            payload = json.loads(sample.payload.to_bytes())
        except ValueError:
            with self.lock:
                self.undecodable += 1
            return
        with self.lock:
            if name.startswith("status/loop/"):
                self.pending.append((time.monotonic(), payload))
                task = payload.get("task")
                self.reports[task] = payload
                self.max_consecutive[task] = max(self.max_consecutive[task], payload.get("consecutive_overruns", 0))
            elif task_of(name) is not None and isinstance(payload, dict) and "ts" in payload:
                self.signals.setdefault(name, Signal()).add(float(payload["ts"]))

    def settle(self, force: bool = False) -> None:
        """Turn loop reports that have settled into checkpoints: per signal of the task, the
        samples received up to the report's ts."""
        now = time.monotonic()
        with self.lock:
            ready = [r for a, r in self.pending if force or now - a >= SETTLE_S]
            self.pending = [(a, r) for a, r in self.pending if not (force or now - a >= SETTLE_S)]
            for r in ready:
                task = r.get("task")
                if task not in self.every:
                    continue
                cp = {
                    "cycles": r["cycles"],
                    "ts": r["ts"],
                    "report": r,
                    "counts": {n: s.upto(r["ts"]) for n, s in self.signals.items() if task_of(n) == task},
                }
                self.first.setdefault(task, cp)
                self.last[task] = cp

    def samples(self, task: str) -> tuple[int, dict[str, int]]:
        """(expected per signal, {signal: received}) between the baseline and the latest checkpoint."""
        with self.lock:
            a, b = self.first.get(task), self.last.get(task)
            if a is None or b is None:
                return 0, {}
            e = self.every[task]
            expected = published(task, b["cycles"], e) - published(task, a["cycles"], e)
            return expected, {n: c - a["counts"].get(n, 0) for n, c in b["counts"].items()}


# ---------------------------------------------------------------------------------------------
# processes
# ---------------------------------------------------------------------------------------------
def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the soak script dies, however it dies."""
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Child:
    def __init__(self, name: str, args: list[str], log: Path) -> None:
        self.name, self.log = name, log
        # Its own session: a Ctrl-C at the terminal reaches this script, which stops the children
        # in order (the daemon first, so it writes its safe output to a live emulator).
        # preexec_fn is safe here: the children are started before any thread (zenoh's) exists.
        self.p = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", *args],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=log.open("w"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def tail(self, n: int = 8) -> str:
        try:
            return "".join(self.log.read_text(errors="replace").splitlines(keepends=True)[-n:])
        except OSError:
            return ""

    def stop(self, timeout: float = 20.0) -> int | None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                print(f"soak: {self.name} did not stop on SIGTERM within {timeout:g} s; killed", flush=True)
                self.p.kill()
                self.p.wait(10)
        return self.p.returncode


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def wait_for(predicate, timeout: float, poll: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------
def rss_figures(rss: list[tuple[float, float]], warmup: float) -> dict:
    """RSS now, peak, and after the warm-up: slope MB/h, fitted and raw growth."""
    out = {
        "now": rss[-1][1] if rss else None,
        "peak": max((m for _, m in rss), default=None),
        "slope": None,
        "fit": None,
        "raw": None,
        "span_s": 0.0,
    }
    post = [(t, m) for t, m in rss if t >= warmup]
    if len(post) >= 2:
        t = np.array([p[0] for p in post])
        m = np.array([p[1] for p in post])
        slope = float(np.polyfit(t, m, 1)[0])  # MB/s
        out.update(
            slope=slope * 3600.0,
            fit=slope * (t[-1] - t[0]),
            raw=float(m[-1] - m[0]),
            span_s=float(t[-1] - t[0]),
            base=float(m[0]),
        )
    return out


def print_progress(elapsed: float, rss: list, mon: Monitor, warmup: float) -> None:
    f = rss_figures(rss, warmup)
    line = f"[{elapsed / 60:6.1f} min] RSS {f['now']:.1f} MB" if f["now"] is not None else f"[{elapsed / 60:6.1f} min]"
    if f["slope"] is not None:
        line += f", since warm-up {f['raw']:+.2f} MB (fit {f['slope']:+.2f} MB/h)"
    else:
        line += f" (warm-up: growth measured from {warmup:g} s)"
    print(line, flush=True)
    for task in sorted(mon.every):
        r = mon.reports.get(task)
        if r is None:
            print(f"    {task:8s} no loop report yet", flush=True)
            continue
        expected, got = mon.samples(task)
        lost = sum(max(0, expected - n) for n in got.values())
        print(
            f"    {task:8s} cycles {r['cycles']:>9}  overruns {r['overruns']:>6}  missed slots "
            f"{r['missed_slots']:>6}  errors {r['errors']}  | {len(got)} signals x {expected} expected, "
            f"{lost} dropped",
            flush=True,
        )


def summary(args, elapsed: float, rss: list, mon: Monitor, problems: list[str]) -> bool:
    f = rss_figures(rss, args.warmup)
    print("\n=== soak summary ===", flush=True)
    print(f"duration {elapsed:.0f} s ({elapsed / 60:.1f} min), warm-up {args.warmup:g} s, config {args.config}")
    ok = not problems
    rows = []
    if f["slope"] is None:
        rows.append(("daemon RSS", f"{f['now']} MB now; too short to measure growth after the warm-up", "FAIL"))
        ok = False
    else:
        grew = max(f["fit"], f["raw"])
        good = grew < AIM_GROWTH_MB
        ok &= good
        rows.append(
            (
                "daemon RSS",
                f"{f['base']:.1f} -> {f['now']:.1f} MB (peak {f['peak']:.1f}) over "
                f"{f['span_s'] / 60:.1f} min after warm-up",
                "",
            )
        )
        rows.append(
            (
                "RSS growth",
                f"slope {f['slope']:+.3f} MB/h; fit {f['fit']:+.3f} MB, raw {f['raw']:+.3f} MB "
                f"(aim < {AIM_GROWTH_MB:g} MB)",
                "ok" if good else "FAIL",
            )
        )
    for task in sorted(mon.every):
        r, a = mon.reports.get(task), mon.first.get(task)
        if r is None:
            rows.append((f"{task} loop", "no loop report received", "FAIL"))
            ok = False
            continue
        rows.append(
            (
                f"{task} loop",
                f"{r['cycles']} cycles at {1 / r['period_s']:g} Hz, {r['overruns']} overruns "
                f"({100 * r['overruns'] / max(r['cycles'], 1):.2f} %), {r['missed_slots']} missed slots, "
                f"max {mon.max_consecutive[task]} consecutive, {r['errors']} errors",
                "",
            )
        )
        pe = r.get("publish_errors")
        rows.append(
            (
                f"{task} publish errors",
                "not reported by the daemon (status/loop has no publish_errors)"
                if pe is None
                else f"{pe} (loop-reported)",
                "" if pe is None else ("ok" if pe == 0 else "FAIL"),
            )
        )
        ok &= pe in (None, 0)
        expected, got = mon.samples(task)
        lost = {n: expected - c for n, c in got.items() if c != expected}
        dropped = sum(max(0, d) for d in lost.values())
        extra = sum(max(0, -d) for d in lost.values())
        span = (mon.last[task]["ts"] - a["ts"]) if a else 0.0
        good = bool(got) and expected > 0 and dropped == 0
        ok &= good
        rows.append(
            (
                f"{task} samples",
                f"{len(got)} signals x {expected} expected over {span / 60:.1f} min "
                f"(published on 1 in {mon.every[task]} cycles); {len(got) - len(lost)} complete, "
                f"{dropped} dropped" + (f", {extra} extra" if extra else ""),
                "ok" if good else "FAIL",
            )
        )
        for n, _ in sorted(lost.items(), key=lambda kv: -abs(kv[1]))[:10]:
            rows.append(("", f"  {n}: {got[n]} of {expected}", ""))
    for p in problems:
        rows.append(("process", p, "FAIL"))
    w = max(len(r[0]) for r in rows)
    for name, text, verdict in rows:
        print(f"{name:<{w}}  {verdict:<4}  {text}")
    print(
        f"aims (RSS growth < {AIM_GROWTH_MB:g} MB after the warm-up, no sample dropped, processes alive): "
        f"{'met' if ok else 'NOT met'}",
        flush=True,
    )
    return ok


# ---------------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------------
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds of daemon run (default 3600)")
    ap.add_argument("--config", default=str(DEFAULT_BENCH), help="bench config (default config/bench.toml)")
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds excluded from the RSS growth (120)")
    ap.add_argument("--interval", type=float, default=60.0, help="seconds between progress reports (60)")
    ap.add_argument("--keep", action="store_true", help="keep the work directory (config, process logs)")
    args = ap.parse_args()

    stop = threading.Event()
    interrupted = []

    def on_signal(signum, frame) -> None:
        interrupted.append(signal.Signals(signum).name)
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, on_signal)

    work = Path(tempfile.mkdtemp(prefix="kilnd-soak-"))
    prefix, zport = f"kilnsoak/{uuid.uuid4().hex[:8]}", free_port()
    cfg_path = isolated_bench_config(work, prefix, zport, base=Path(args.config))
    cfg = load_config(cfg_path)
    every = {"drive": cfg.loop.drive.publish_every, "thermal": cfg.loop.thermal.publish_every}
    mon = Monitor(prefix, every)
    children: list[Child] = []
    session = sub = None
    rss: list[tuple[float, float]] = []
    problems: list[str] = []
    t0 = time.monotonic()
    elapsed = 0.0
    try:
        sim = Child("sim-hardware", ["sim-hardware", str(cfg_path)], work / "sim-hardware.log")
        children.append(sim)
        if not wait_for(lambda: "ready" in sim.log.read_text() or not sim.alive() or stop.is_set(), 60):
            raise RuntimeError("the emulators did not print 'ready' within 60 s:\n" + sim.tail())
        if stop.is_set():
            raise RuntimeError("interrupted while the emulators started")
        if not sim.alive():
            raise RuntimeError("the emulators exited:\n" + sim.tail())
        # A bound on its own as well, should this script be stopped in a way nothing can catch.
        daemon = Child("daemon", ["run", str(cfg_path), "--duration", str(args.duration + 600)], work / "daemon.log")
        children.insert(0, daemon)
        t0 = time.monotonic()
        if not wait_for(lambda: port_open(zport) or not daemon.alive() or stop.is_set(), 60):
            raise RuntimeError("the daemon did not listen on its zenoh port within 60 s:\n" + daemon.tail())
        if stop.is_set() or not daemon.alive():
            raise RuntimeError(
                "interrupted while the daemon started"
                if stop.is_set()
                else "the daemon exited at start:\n" + daemon.tail()
            )
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = zenoh.open(conf)
        sub = session.declare_subscriber(f"{prefix}/**", mon)
        print(
            f"soak: daemon pid {daemon.pid}, emulators pid {sim.pid}, prefix {prefix}, work dir {work}; "
            f"{args.duration:g} s, report every {args.interval:g} s",
            flush=True,
        )
        next_rss, next_report = 0.0, args.interval
        while not stop.is_set():
            elapsed = time.monotonic() - t0
            if elapsed >= args.duration:
                break
            for c in children:
                if not c.alive():
                    problems.append(f"{c.name} exited with {c.p.returncode} after {elapsed:.0f} s:\n{c.tail()}")
            if problems:
                break
            if elapsed >= next_rss:
                m = rss_mb(daemon.pid)
                if m is not None:
                    rss.append((elapsed, m))
                next_rss += RSS_EVERY_S
            mon.settle()
            if elapsed >= next_report:
                print_progress(elapsed, rss, mon, args.warmup)
                next_report += args.interval
            stop.wait(min(1.0, max(0.05, min(next_rss, next_report) - elapsed)))
        m = rss_mb(daemon.pid)
        if m is not None:
            rss.append((time.monotonic() - t0, m))
        # The last loop reports' samples are in flight: let them arrive, then use every report.
        time.sleep(SETTLE_S)
        mon.settle(force=True)
        elapsed = time.monotonic() - t0
        print_progress(elapsed, rss, mon, args.warmup)
        if interrupted:
            problems.append(f"interrupted ({interrupted[0]}) after {elapsed:.0f} of {args.duration:g} s")
    except RuntimeError as exc:
        problems.append(str(exc))
    finally:
        if sub is not None:
            sub.undeclare()
        if session is not None:
            session.close()
        for c in children:  # the daemon first: its safe output goes to a live emulator
            rc = c.stop()
            if c.name == "daemon" and rc not in (0, None) and not any(p.startswith("daemon") for p in problems):
                problems.append(f"daemon exit status {rc} on SIGTERM:\n{c.tail()}")
    ok = summary(args, elapsed, rss, mon, problems)
    if args.keep or not ok:
        print(f"logs and config kept in {work}")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
