"""`kilnd historian` against a real PostgreSQL (initdb into a temporary directory) and real Zenoh
sessions: the schema, every sample stored and read back by query, partitions and retention,
the database going away (spool, catch-up, exactly once), a restart, the spool's bound, a
database that hangs. Each test runs the historian as a separate process, as a user does.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from datetime import timedelta

import psycopg
import pytest
from conftest import wait_until
from pg_cluster import PgCluster, pg_unavailable
from plant_procs import Proc, Status, history, session, start_historian

from kilnd.bus.encoding import dumps
from kilnd.signals.profiles import profile_payload
from kilnd.tools.pg_schema import create_partition, day_of, partition_days

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STATUS = "plant/historian/status/historian"


@pytest.fixture
def pg():
    why = pg_unavailable()
    if why:
        pytest.fail(why)
    cluster = PgCluster()
    yield cluster
    cluster.close()


@pytest.fixture
def initialised(pg):
    r = Proc(["historian", "--db", pg.url, "--init"])
    assert r.p.wait(30) == 0, r.output()
    return pg


@pytest.fixture
def bus(zenoh_endpoint):
    """(router session listening on the endpoint, a client session of it, the endpoint)."""
    router = session("router", listen=[zenoh_endpoint])
    client = session("client", connect=[zenoh_endpoint])
    yield router, client, zenoh_endpoint
    client.close()
    router.close()


def sql(pg, query: str, *params):
    with psycopg.connect(pg.url, autocommit=True) as conn:
        return conn.execute(query, params).fetchall()


def stored(pg) -> int:
    return sql(pg, "SELECT count(*) FROM kilnd.samples")[0][0]


def signal(value: float, ts: float, quality: str = "good", **extra) -> bytes:
    return dumps({"value": value, "unit": "degC", "quality": quality, "ts": ts, **extra})


def wait_subscribed(router, key: str = "kiln/**", timeout: float = 15.0) -> None:
    """Until the historian's subscription has reached the router (its first samples would be lost)."""
    pub = router.declare_publisher("kiln/probe/x")
    assert wait_until(lambda: pub.matching_status, timeout), "no subscriber reached the router"
    pub.undeclare()


# ---------------------------------------------------------------------------------------------
def test_the_schema_is_made_by_init_and_the_historian_refuses_a_database_without_it(pg, bus, tmp_path):
    _, _, ep = bus
    refused = Proc(["historian", "--db", pg.url, "--connect", ep, "--spool", str(tmp_path / "s")])
    assert refused.p.wait(30) == 2
    assert "no kilnd schema" in refused.output() and "--init" in refused.output()
    assert "Traceback" not in refused.output()

    made = Proc(["historian", "--db", pg.url, "--init"])
    assert made.p.wait(30) == 0 and "created to version 1" in made.output(), made.output()
    again = Proc(["historian", "--db", pg.url, "--init"])
    assert again.p.wait(30) == 0 and "nothing to do" in again.output()
    assert sql(pg, "SELECT version FROM kilnd.schema_version") == [(1,)]
    tables = {r[0] for r in sql(pg, "SELECT tablename FROM pg_tables WHERE schemaname = 'kilnd'")}
    assert {"schema_version", "signals", "samples", "batches"} <= tables

    bad = Proc(["historian", "--db", "mysql://x@y/z", "--init"])
    assert bad.p.wait(30) == 2 and "postgresql://" in bad.output()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    down = Proc(["historian", "--db", f"postgresql://postgres@127.0.0.1:{port}/postgres", "--init"])
    assert down.p.wait(30) == 2 and "cannot set up the schema" in down.output() and "Traceback" not in down.output()


def test_every_sample_is_stored_and_history_queries_return_them_in_order(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    h = start_historian(pg.url, ep, tmp_path / "spool", "--max-replies", "250")
    try:
        status = Status(client)
        wait_subscribed(router)
        t0 = time.time() - 30.0
        sent: dict[str, list[dict]] = {}

        def put(key: str, payload: bytes) -> None:
            router.put(key, payload)
            if payload.startswith(b"{"):
                sent.setdefault(key, []).append(json.loads(payload))

        for i in range(100):
            ts = t0 + 0.1 * i
            for k in (1, 2):
                put(f"kiln/{k}/thermal/slice/3/t1_hat", signal(1200.0 + i + k, ts, "uncertain", std=0.5 + i))
                put(f"kiln/{k}/drive/speed", dumps({"value": 1.9, "unit": "rpm", "quality": "good", "ts": ts}))
        put("kiln/1/thermal/slice/3/r1_hat", signal(0.3, t0, excitation=2.5, q_source="burner"))
        put("kiln/1/shell/profile", dumps(profile_payload([0.0, 1.0], [230.0, float("nan")], "degC", 0, t0, 7)))
        put("kiln/1/status/loop/thermal", dumps({"task": "thermal", "cycles": 42, "ts": t0}))
        put("kiln/1/alarms/bzt_high", dumps({"name": "bzt_high", "state": "unack", "value": 1290.0, "ts": t0}))
        router.put("kiln/1/junk", b"not json")
        total = sum(len(v) for v in sent.values())
        st = status.wait(STATUS, lambda s: s["rows"] >= total and s["rejected"] >= 1)
        assert st["rows"] == total == stored(pg) == 404 and st["dropped"] == {"queue": 0, "spool": 0}
        assert st["db"] == "ok" and st["lag_s"] < 5.0

        # in SQL: a row per sample, one signal per key, the readable view, today's partition and
        # the (signal, ts) index on it
        per_key = dict(sql(pg, "SELECT key, count(*) FROM kilnd.history GROUP BY key"))
        assert per_key == {k: len(v) for k, v in sent.items()}
        v = sql(
            pg,
            "SELECT value, quality, unit, std FROM kilnd.history WHERE key = %s ORDER BY ts LIMIT 1",
            "kiln/2/thermal/slice/3/t1_hat",
        )
        assert v == [(1202.0, "uncertain", "degC", 0.5)]
        day = day_of(time.time())
        with psycopg.connect(pg.url) as conn:
            assert day in partition_days(conn)
        indexes = {
            r[0] for r in sql(pg, "SELECT indexdef FROM pg_indexes WHERE tablename = %s", f"samples_{day:%Y%m%d}")
        }
        assert any("(signal_id, ts)" in i for i in indexes) and any("brin (ts)" in i for i in indexes)

        # a concrete key: every sample, in time order, as published (ts to the microsecond)
        for key, payloads in sent.items():
            got, err = history(client, f"{key}?_time=[now(-1h)..]")
            assert not err and [k for k, _ in got] == [key] * len(payloads)
            for (_, g), p in zip(got, payloads):
                assert g.pop("ts") == pytest.approx(p.pop("ts"), abs=1e-6)
                assert g == p
        # a wildcard: both kilns, merged in time order
        got, err = history(client, "kiln/*/thermal/slice/3/t1_hat?_time=[now(-1h)..]")
        assert (
            not err and len(got) == 200 and {k for k, _ in got} == {f"kiln/{k}/thermal/slice/3/t1_hat" for k in (1, 2)}
        )
        times = [p["ts"] for _, p in got]
        assert times == sorted(times)
        # bounds: inclusive and exclusive, RFC 3339
        from kilnd.bus.time_range import format_instant

        a, b = format_instant(t0 + 1.0), format_instant(t0 + 2.0)
        inc, _ = history(client, f"kiln/1/drive/speed?_time=[{a}..{b}]")
        exc, _ = history(client, f"kiln/1/drive/speed?_time=]{a}..{b}[")
        assert len(inc) == 11 and len(exc) == 9
        dur, _ = history(client, f"kiln/1/drive/speed?_time=[{a};1s]")
        assert len(dur) == 11
        # bounded: _limit gives the first N; more than --max-replies without it is refused
        first, err = history(client, "kiln/1/drive/speed?_time=[..];_limit=5")
        assert not err and [p["ts"] for _, p in first] == pytest.approx([t0 + 0.1 * i for i in range(5)], abs=1e-6)
        none, err = history(client, "kiln/**?_time=[..]")
        assert none == [] and len(err) == 1 and "more than 250 samples" in err[0] and "_limit" in err[0]
        # buckets: one reply per signal and step, the counts add up
        buckets, err = history(client, "kiln/1/drive/speed?_time=[..];step=5s")
        assert not err and sum(p["n"] for _, p in buckets) == 100 and all(p["step"] == 5.0 for _, p in buckets)
        # not a history query (a command, say): no reply at all; a bad one: why
        assert history(client, "kiln/1/drive/speed", timeout=3.0) == ([], [])
        ok, err = history(client, "kiln/1/drive/speed?_time=[1700000000..]")
        assert ok == [] and len(err) == 1 and "not an instant" in err[0] and "RFC 3339" in err[0]
        ok, err = history(client, "kiln/9/none?_time=[..]")
        assert (ok, err) == ([], [])
        st = status.wait(STATUS, lambda s: s["queries"]["refused"] >= 2)
        assert st["queries"]["failed"] == 0
    finally:
        rc = h.stop()
    assert rc == 0, h.output()
    assert "stored 404 rows" in h.output()


def test_days_are_partitions_and_retention_drops_the_old_ones(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    now = time.time()
    old_day = day_of(now) - timedelta(days=40)
    with psycopg.connect(pg.url, autocommit=True) as conn:
        create_partition(conn, old_day)
    h = start_historian(pg.url, ep, tmp_path / "spool", "--retention-days", "30")
    try:
        status = Status(client)
        wait_subscribed(router)
        for days_ago in (0, 2, 100):
            router.put("kiln/1/thermal/slice/1/t2", signal(500.0, now - days_ago * 86400.0))
        st = status.wait(STATUS, lambda s: s["rows"] + s["expired"] >= 3)
        assert (st["rows"], st["expired"]) == (2, 1)
        with psycopg.connect(pg.url) as conn:
            days = partition_days(conn)
        assert old_day not in days  # dropped at connect: older than the retention
        assert {day_of(now), day_of(now - 2 * 86400.0)} <= days
        assert not any(d < day_of(now - 30 * 86400.0) for d in days)
    finally:
        assert h.stop() == 0, h.output()
    assert "retention 30 days: dropped samples_" in h.output()


class Feed:
    """Publishes numbered samples on a few keys at ~rate Hz from a thread, counting them."""

    def __init__(self, s, keys: list[str], rate: float = 200.0) -> None:
        self.s, self.keys, self.rate = s, keys, rate
        self.sent = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        pubs = [self.s.declare_publisher(k) for k in self.keys]
        n = 0
        while not self._stop.is_set():
            ts = time.time()
            for p in pubs:
                p.put(signal(float(n), ts))
                self.sent += 1
            n += 1
            time.sleep(len(pubs) / self.rate)

    def stop(self) -> int:
        self._stop.set()
        self._t.join(5)
        return self.sent


def test_a_database_restart_loses_nothing_and_stores_nothing_twice(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    h = start_historian(pg.url, ep, tmp_path / "spool")
    try:
        status = Status(client)
        wait_subscribed(router)
        feed = Feed(router, [f"kiln/1/thermal/slice/{i}/t2" for i in range(1, 5)])
        status.wait(STATUS, lambda s: s["rows"] > 200)
        pg.stop("immediate")
        down = status.wait(STATUS, lambda s: s["db"].startswith("down") and s["spool"]["batches"] > 2, timeout=60)
        assert down["lag_s"] > 0.5
        # history is unavailable while the database is: the query says so
        ok, err = history(client, "kiln/1/thermal/slice/1/t2?_time=[now(-1h)..]")
        assert ok == [] and len(err) == 1 and "history unavailable" in err[0]
        time.sleep(2.0)
        pg.start()
        status.wait(STATUS, lambda s: s["db"] == "ok" and s["spool"]["batches"] == 0, timeout=60)
        sent = feed.stop()
        st = status.wait(STATUS, lambda s: s["rows"] >= sent, timeout=60)
        assert st["rows"] == sent == stored(pg), (st, sent)
        assert st["dropped"] == {"queue": 0, "spool": 0}
        distinct = sql(pg, "SELECT count(DISTINCT (signal_id, ts)) FROM kilnd.samples")[0][0]
        assert distinct == sent  # nothing twice
        per_key = sql(pg, "SELECT key, count(*), min(value), max(value) FROM kilnd.history GROUP BY key")
        for _key, n, lo, hi in per_key:
            assert (lo, hi) == (0.0, n - 1.0)  # every number, none missing
    finally:
        assert h.stop() == 0, h.output()


def test_the_spool_survives_a_restart_and_is_written_when_the_database_is_back(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    pg.stop("fast")
    spool = tmp_path / "spool"
    h = start_historian(pg.url, ep, spool)
    status = Status(client)
    wait_subscribed(router)
    for i in range(300):
        router.put(f"kiln/2/drive/speed_ref/{i % 3}", signal(float(i), time.time()))
    status.wait(STATUS, lambda s: s["received"] == 300 and s["queue"] == 0)
    assert h.stop() == 0, h.output()
    assert "not reachable" in h.output() and list(spool.glob("*.batch"))
    pg.start()
    h2 = start_historian(pg.url, ep, spool)
    try:
        h2.wait_for(r"left in .* by an earlier run")
        assert wait_until(lambda: stored(pg) == 300, 30.0), stored(pg)
        assert wait_until(lambda: not list(spool.glob("*.batch")), 10.0)
    finally:
        assert h2.stop() == 0, h2.output()
    assert stored(pg) == 300


def test_the_spool_is_bounded_and_what_it_drops_is_counted(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    pg.stop("fast")
    h = start_historian(pg.url, ep, tmp_path / "spool", "--spool-max-mb", "0.02", "--batch-s", "0.1")
    try:
        status = Status(client)
        wait_subscribed(router)
        for i in range(3000):
            router.put("kiln/3/thermal/slice/1/t3", signal(float(i), time.time()))
            if i % 100 == 0:
                time.sleep(0.05)
        st = status.wait(STATUS, lambda s: s["received"] == 3000 and s["queue"] == 0 and s["dropped"]["spool"] > 0)
        assert st["dropped"]["spool"] > 0 and st["spool"]["bytes"] <= 0.02 * 1024 * 1024
        pg.start()
        st = status.wait(STATUS, lambda s: s["spool"]["batches"] == 0 and s["db"] == "ok", timeout=60)
        assert stored(pg) + st["dropped"]["spool"] == 3000
    finally:
        assert h.stop() == 0, h.output()


def test_a_database_that_hangs_never_holds_up_the_bus(bus, tmp_path):
    router, client, ep = bus
    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)  # accepts connections and never says a word
    url = f"postgresql://postgres@127.0.0.1:{silent.getsockname()[1]}/postgres"
    h = start_historian(url, ep, tmp_path / "spool", "--batch-s", "0.2")
    try:
        status = Status(client)
        wait_subscribed(router, timeout=30.0)
        for i in range(2000):  # over ~3 s: more batches than the historian keeps in memory
            router.put("kiln/4/drive/speed", signal(float(i), time.time()))
            if i % 100 == 99:
                time.sleep(0.15)
        st = status.wait(STATUS, lambda s: s["received"] == 2000 and s["queue"] == 0 and s["spool"]["batches"] > 0, 60)
        assert st["dropped"] == {"queue": 0, "spool": 0} and st["rows"] == 0
        spooled = sum(len(json.loads(p.read_bytes())["rows"]) for p in (tmp_path / "spool").glob("*.batch"))
        assert spooled + st["memory_rows"] == 2000
    finally:
        h.stop()
        silent.close()


def test_tail_since_shows_the_history_then_the_live_samples_once_each(initialised, bus, tmp_path):
    pg = initialised
    router, client, ep = bus
    h = start_historian(pg.url, ep, tmp_path / "spool")
    try:
        status = Status(client)
        wait_subscribed(router)
        key = "kiln/5/thermal/slice/2/t1_hat"
        now = time.time()
        for i in range(20):  # the last 20 minutes, one a minute, and one an hour ago
            router.put(key, signal(1000.0 + i, now - 60.0 * (20 - i) + 30.0))
        router.put(key, signal(900.0, now - 3600.0))
        status.wait(STATUS, lambda s: s["rows"] == 21)
        feed = Feed(router, [key], rate=5.0)  # live: values 0, 1, 2, ...
        tail = Proc(["tail", "kiln/5/**", "--since", "10m", "--lines", "--duration", "4", "-e", ep, "--mode", "client"])
        assert tail.p.wait(30) == 0, tail.output()
        feed.stop()
        lines = [ln for ln in tail.output().splitlines() if ln.startswith(key)]
        values = [float(ln.split()[1]) for ln in lines]
        history_part = values[:10]
        assert history_part == [1010.0 + i for i in range(10)]  # since 10 minutes ago, in order
        live = values[10:]  # (the first of them perhaps from the database already)
        assert live and live == sorted(set(live)) and all(v < 1000.0 for v in live)  # each once, in order
        bad = Proc(["tail", "--since", "yesterday", "-e", ep])
        assert bad.p.wait(30) == 2 and "--since 'yesterday'" in bad.output()
    finally:
        assert h.stop() == 0, h.output()


def test_the_historian_waits_for_a_router_that_is_not_up_yet(initialised, zenoh_endpoint, tmp_path):
    pg = initialised
    h = Proc(["historian", "--db", pg.url, "--connect", zenoh_endpoint, "--spool", str(tmp_path / "spool")])
    try:
        h.wait_for(r"Unable to connect.*retrying every 2 s")
        router = session("router", listen=[zenoh_endpoint])
        try:
            h.wait_for(r"kilnd historian: storing ")
            wait_subscribed(router)
            router.put("kiln/6/drive/speed", signal(1.0, time.time()))
            assert wait_until(lambda: stored(pg) == 1, 15.0)
        finally:
            assert h.stop() == 0, h.output()
            router.close()
    finally:
        h.kill()
