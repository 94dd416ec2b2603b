"""Plant load (a script, not a test): N kilns' signals through `kilnd router` into `kilnd historian`
on a real PostgreSQL, in steps of more and more kilns, and the query latency of one signal's hour.

    python benchmarks/plant_load.py [--kilns 2,4,8,16,8x4] [--step-s 20] [--daemon-s 20]

Each kiln is a separate publisher process (a zenoh peer connected to the router, as a kiln PC
is) that publishes a kiln's shape of signals with kilnd's encoder: 13 drive signals at 50 Hz
(the drive's 8 and the simulation's 5), 80 thermal signals, 49 alarms and 6 status objects at
1 Hz: 785 samples/s; a step ``NxS`` is N kilns at S times that rate (``N`` = ``Nx1``), so a
few processes can stand for many kilns. Per step (for ``--step-s`` seconds) it
reports the samples/s published, how many reached the database (loss = published - stored,
counted per kiln by SQL once the historian is idle), the historian's lag (its status: the age of
the oldest sample not yet committed; max and mean over the step), and the CPU (percent of one
core, from /proc/PID/stat) and peak memory (VmHWM) of the historian, the router and the
database's processes. The largest step with zero loss and a lag that stays under 5 s is the
sustained rate.

Then one hour of one kiln is written into the past (a 1 Hz thermal signal: 3600 samples; a
50 Hz drive signal: 180 000) and queried through the router, five times each: one hour of the
1 Hz signal, one hour of the 50 Hz signal in 1 s buckets (step=1s), and its raw samples with
_limit=100000. With ``--daemon-s`` a real `kilnd run` (the simulated lab kiln, default config)
runs through the router first and its own rate is counted, for the sizing rule.

The database runs with PostgreSQL's defaults (fsync on), the historian with its own defaults.
Exit status 0 when at least the first step had zero loss.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the throwaway cluster and process helpers of the tests

DRIVE_SIGNALS = 13
THERMAL_SIGNALS = 80
ALARMS = 49
STATUS = 6
DRIVE_HZ = 50.0
PER_KILN = DRIVE_SIGNALS * DRIVE_HZ + THERMAL_SIGNALS + ALARMS + STATUS  # samples/s


# ---------------------------------------------------------------------------------------------
# a kiln: the publisher process (`plant_load.py --publish`)
# ---------------------------------------------------------------------------------------------
def publish(endpoint: str, prefix: str, seconds: float, scale: float, backfill_h: float) -> None:
    import zenoh

    from kilnd.bus.encoding import SignalEncoder, dumps

    conf = zenoh.Config()
    for k, v in {
        "mode": "peer",
        "connect/endpoints": [endpoint],
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }.items():
        conf.insert_json5(k, json.dumps(v))
    s = zenoh.open(conf)

    def pubs(names: list[str]) -> list:
        return [
            s.declare_publisher(
                f"{prefix}/{n}",
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )
            for n in names
        ]

    drive = pubs([f"drive/signal_{i}" for i in range(DRIVE_SIGNALS)])
    thermal = pubs([f"thermal/slice/{1 + i // 8}/t{i % 8}" for i in range(THERMAL_SIGNALS)])
    alarms = pubs([f"alarms/alarm_{i}" for i in range(ALARMS)])
    status = pubs([f"status/object_{i}" for i in range(STATUS)])
    enc = SignalEncoder("degC")
    deadline = time.monotonic() + 30.0  # until the historian's subscription has reached this session
    while not all(p.matching_status for p in (drive[0], thermal[0])) and time.monotonic() < deadline:
        time.sleep(0.05)
    sent = 0
    if backfill_h > 0:  # an hour in the past: thermal/slice/1/t0 at 1 Hz, drive/signal_0 at 50 Hz
        t_end = time.time() - 60.0
        t0 = t_end - backfill_h * 3600.0
        n_drive = int(backfill_h * 3600 * DRIVE_HZ)
        for i in range(n_drive):
            ts = t0 + i / DRIVE_HZ
            drive[0].put(enc.encode(1.9 + 1e-6 * i, "good", ts))
            if i % int(DRIVE_HZ) == 0:
                thermal[0].put(enc.encode(1200.0 + 1e-3 * i, "good", ts))
                sent += 1
            sent += 1
            if i % 50 == 0:
                time.sleep(0.005)  # ~10k/s and smooth: a burst far past what the historian takes is dropped
        print(json.dumps({"prefix": prefix, "sent": sent, "backfill": True}), flush=True)
        s.close()
        return
    period = 1.0 / (DRIVE_HZ * scale)
    start = time.monotonic()
    next_t = start
    k = 0
    thermal_every = int(round(DRIVE_HZ))
    while time.monotonic() - start < seconds:
        ts = time.time()
        for p in drive:
            p.put(enc.encode(1.9, "good", ts))
        sent += len(drive)
        if k % thermal_every == 0:
            for p in thermal:
                p.put(enc.encode(1200.0, "uncertain", ts, std=0.5))
            obj = dumps({"name": "x", "state": "normal", "active": False, "value": 1.0, "unit": "degC", "ts": ts})
            for p in alarms:
                p.put(obj)
            st = dumps({"task": "thermal", "cycles": k, "latency_us": {"min": 1.0, "mean": 2.0, "max": 3.0}, "ts": ts})
            for p in status:
                p.put(st)
            sent += len(thermal) + len(alarms) + len(status)
        k += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -1.0:  # far behind (an overloaded machine): publish late rather than burst
            next_t = time.monotonic()
    print(json.dumps({"prefix": prefix, "sent": sent, "seconds": time.monotonic() - start}), flush=True)
    s.close()


# ---------------------------------------------------------------------------------------------
# measuring
# ---------------------------------------------------------------------------------------------
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime
    except (OSError, IndexError, ValueError):
        return 0.0


def mem_mb(pid: int, field: str = "VmHWM") -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def postgres_pids() -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "comm").read_text().strip() == "postgres":
                    out.append(int(d.name))
            except OSError:
                continue
    return out


class Sampler:
    """The historian's status every second during a step: lag and rows."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.latest: dict | None = None
        self.lags: list[float] = []
        self.recording = False
        self.sub = session.declare_subscriber("plant/historian/status/historian", self._on)

    def _on(self, sample) -> None:
        st = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.latest = st
            if self.recording:
                self.lags.append(st["lag_s"])


def wait_idle(sampler: Sampler, timeout: float = 300.0) -> dict:
    """Until the historian has committed everything it received (and nothing arrives)."""
    deadline = time.monotonic() + timeout
    last_rows, still = -1, 0
    while time.monotonic() < deadline:
        time.sleep(0.5)
        with sampler.lock:
            st = sampler.latest
        if st is None:
            continue
        idle = st["queue"] == 0 and st["memory_rows"] == 0 and st["spool"]["batches"] == 0 and st["lag_s"] == 0.0
        still = still + 1 if idle and st["rows"] == last_rows else 0
        last_rows = st["rows"]
        if still >= 4:
            return st
    raise SystemExit("the historian did not become idle")


def stored(url: str, prefixes: list[str]) -> dict[str, int]:
    import psycopg

    with psycopg.connect(url) as conn:
        out = {}
        for p in prefixes:
            (n,) = conn.execute(
                "SELECT count(*) FROM kilnd.samples s JOIN kilnd.signals g ON g.id = s.signal_id WHERE g.key LIKE %s",
                (p + "/%",),
            ).fetchone()
            out[p] = n
        return out


def table_size(url: str) -> tuple[int, int]:
    """(bytes of kilnd.samples' partitions with their indexes, rows)."""
    import psycopg

    with psycopg.connect(url) as conn:
        (size,) = conn.execute(
            "SELECT coalesce(sum(pg_total_relation_size(i.inhrelid)), 0) FROM pg_inherits i "
            "WHERE i.inhparent = 'kilnd.samples'::regclass"
        ).fetchone()
        (rows,) = conn.execute("SELECT count(*) FROM kilnd.samples").fetchone()
    return int(size), int(rows)


def run_step(args, ep, url, sampler, procs, n: int, scale: float, step_no: int) -> dict:
    prefixes = [f"kiln/s{step_no}k{k}" for k in range(1, n + 1)]
    pids = {"historian": procs["historian"].p.pid, "router": procs["router"].p.pid}
    pg = postgres_pids()
    cpu0 = {k: cpu_s(p) for k, p in pids.items()}
    pg0 = sum(cpu_s(p) for p in pg)
    t0 = time.monotonic()
    with sampler.lock:
        sampler.lags, sampler.recording = [], True
    pubs = [
        subprocess.Popen(
            [sys.executable, __file__, "--publish", ep, p, str(args.step_s), str(scale)],
            stdout=subprocess.PIPE,
            text=True,
        )
        for p in prefixes
    ]
    sent = {}
    for p in pubs:
        out, _ = p.communicate(timeout=args.step_s + 60)
        info = json.loads(out.strip().splitlines()[-1])
        sent[info["prefix"]] = info["sent"]
    wall = time.monotonic() - t0
    with sampler.lock:
        sampler.recording = False
        lags = list(sampler.lags)
    st = wait_idle(sampler)
    drain = time.monotonic() - t0 - wall
    cpu = {k: 100.0 * (cpu_s(p) - cpu0[k]) / (wall + drain) for k, p in pids.items()}
    pg_cpu = 100.0 * (sum(cpu_s(p) for p in postgres_pids()) - pg0) / (wall + drain)
    got = stored(url, prefixes)
    total_sent = sum(sent.values())
    total_got = sum(got.values())
    return {
        "kilns": n,
        "scale": scale,
        "published_per_s": total_sent / args.step_s,
        "published": total_sent,
        "stored": total_got,
        "lost": total_sent - total_got,
        "lag_max_s": max(lags) if lags else None,
        "lag_mean_s": statistics.fmean(lags) if lags else None,
        "drain_s": drain,
        "historian_cpu_pct": cpu["historian"],
        "router_cpu_pct": cpu["router"],
        "postgres_cpu_pct": pg_cpu,
        "historian_rss_peak_mb": mem_mb(pids["historian"]),
        "router_rss_peak_mb": mem_mb(pids["router"]),
        "dropped": st["dropped"],
    }


def daemon_rate(ep: str, seconds: float, tmp: Path) -> float:
    """A real `kilnd run` (lab kiln, defaults) through the router: the samples/s it publishes."""
    from plant_procs import Proc, session

    from kilnd.config import DEFAULT_CONFIG

    cfg = tmp / "kiln.toml"
    text = DEFAULT_CONFIG.read_text()
    text = text.replace('prefix = "kiln/lab"', 'prefix = "kiln/rate"').replace(
        'listen = ["tcp/127.0.0.1:7447"]',
        f'listen = []\nconnect = ["{ep}"]\njson5 = {{ "scouting/gossip/enabled" = false }}',
    )
    cfg.write_text(text)
    count = {"n": 0, "on": False}
    s = session("client", connect=[ep])

    def on(sample) -> None:
        if count["on"]:
            count["n"] += 1

    sub = s.declare_subscriber("kiln/rate/**", on)
    d = Proc(["run", str(cfg), "--duration", str(seconds + 30)])
    time.sleep(10.0)  # start-up, imports, first cycles
    count["on"] = True
    t0 = time.monotonic()
    time.sleep(seconds)
    count["on"] = False
    rate = count["n"] / (time.monotonic() - t0)
    d.stop()
    sub.undeclare()
    s.close()
    return rate


def query_latency(client, selector: str, repeat: int = 5) -> tuple[float, int]:
    import zenoh

    times, n = [], 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        replies = list(client.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=60))
        times.append(time.perf_counter() - t0)
        n = sum(1 for r in replies if r.ok is not None)
        errs = [r.err.payload.to_bytes() for r in replies if r.ok is None]
        if errs:
            raise SystemExit(f"{selector}: {errs[0]!r}")
    return statistics.median(times), n


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--publish":
        ep, prefix, seconds, scale = sys.argv[2], sys.argv[3], float(sys.argv[4]), float(sys.argv[5])
        publish(ep, prefix, seconds, scale, float(sys.argv[6]) if len(sys.argv) > 6 else 0.0)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--kilns", default="2,4,8,16,8x4", help="steps, comma-separated: N kilns, or NxS at S times a kiln's rate"
    )
    ap.add_argument("--step-s", type=float, default=20.0)
    ap.add_argument("--daemon-s", type=float, default=20.0, help="count a real daemon's rate this long (0: skip)")
    args = ap.parse_args()

    from conftest import _free_port
    from pg_cluster import PgCluster
    from plant_procs import Proc, session, start_historian, start_router

    pg = PgCluster(durable=True)
    workdir = tempfile.TemporaryDirectory(prefix="kilnd-plant-load-")
    work = Path(workdir.name)
    ep = f"tcp/127.0.0.1:{_free_port()}"
    procs: dict[str, Proc] = {}
    client = None
    rows = []
    try:
        assert Proc(["historian", "--db", pg.url, "--init"]).p.wait(60) == 0
        procs["router"] = start_router(ep)
        procs["historian"] = start_historian(pg.url, ep, work / "spool")
        client = session("client", connect=[ep])
        sampler = Sampler(client)
        time.sleep(2.0)
        print(f"machine: {os.cpu_count()} CPUs, {os.uname().release}; a kiln = {PER_KILN:.0f} samples/s")
        if args.daemon_s > 0:
            r = daemon_rate(ep, args.daemon_s, work)
            print(f"a real `kilnd run` (lab kiln, defaults, simulated): {r:.0f} samples/s through the router")
            wait_idle(sampler)
        for i, spec in enumerate(args.kilns.split(",")):
            n_text, _, scale_text = spec.partition("x")
            row = run_step(args, ep, pg.url, sampler, procs, int(n_text), float(scale_text or 1), i)
            rows.append(row)
            print(
                f"{row['kilns']:3d} kilns x{row['scale']:<3g} {row['published_per_s']:8.0f} samples/s  "
                f"lost {row['lost']:6d}  "
                f"lag max {row['lag_max_s'] or 0:5.2f} s mean {row['lag_mean_s'] or 0:5.2f} s  "
                f"drain {row['drain_s']:5.1f} s  "
                f"CPU historian {row['historian_cpu_pct']:5.1f} %  router {row['router_cpu_pct']:5.1f} %  "
                f"postgres {row['postgres_cpu_pct']:5.1f} %  RSS peak historian {row['historian_rss_peak_mb']:.0f} MB  "
                f"router {row['router_rss_peak_mb']:.0f} MB; historian dropped {row['dropped']}",
                flush=True,
            )
        ok = [r for r in rows if r["lost"] == 0 and (r["lag_max_s"] or 0) < 5.0]
        if ok:
            best = max(ok, key=lambda r: r["published_per_s"])
            print(
                f"sustained with zero loss: {best['published_per_s']:.0f} samples/s ({best['kilns']} kilns x "
                f"{PER_KILN * best['scale']:.0f}/s), lag max {best['lag_max_s']:.2f} s"
            )
        size, n_rows = table_size(pg.url)
        per_row = size / max(n_rows, 1)
        print(f"database: {n_rows} rows in kilnd.samples, {size / 1e6:.0f} MB with indexes: {per_row:.0f} B a row")
        # one hour of one signal
        fill = subprocess.run(
            [sys.executable, __file__, "--publish", ep, "kiln/hour", "0", "1", "1"], capture_output=True, text=True
        )
        wait_idle(sampler)
        sent = json.loads(fill.stdout.strip().splitlines()[-1])["sent"]
        n_stored = stored(pg.url, ["kiln/hour"])["kiln/hour"]
        print(f"backfilled one hour of kiln/hour: {sent} samples sent, {n_stored} stored")
        for selector in (
            "kiln/hour/thermal/slice/1/t0?_time=[now(-2h)..]",
            "kiln/hour/drive/signal_0?_time=[now(-2h)..];step=1s",
            "kiln/hour/drive/signal_0?_time=[now(-2h)..];_limit=100000",
        ):
            t, n = query_latency(client, selector)
            print(f"query {selector}: {n} replies, median {t * 1000:.0f} ms ({n / t:.0f} replies/s)")
        return 0 if rows and rows[0]["lost"] == 0 else 1
    finally:
        if client is not None:
            client.close()
        for p in procs.values():
            p.stop()
        pg.close()
        workdir.cleanup()


if __name__ == "__main__":
    sys.exit(main())
