"""A plant: a real PostgreSQL, `kilnd router`, three `kilnd run` daemons on the simulated backend
(prefixes kiln/1, kiln/2, kiln/3; real time, drive at 100 Hz, thermal at 2 Hz publishing at
1 Hz), `kilnd historian` and a query client, all separate processes, with the database
restarted while the kilns run. Once on loopback, and once with each kiln in its own network
namespace as a separate host (skipped, with the reason, where `ip netns` is not permitted).

Asserted: every thermal sample each daemon published is in the database (the count follows
from the daemon's own loop statistics: cycles / publish_every), every drive sample too, the
history queries return exactly the stored samples, and the database restart lost nothing.
"""

from __future__ import annotations

import json
import threading
import time

import psycopg
import pytest
from conftest import _free_port, wait_until
from netns import Hosts, netns_unavailable
from pg_cluster import PgCluster, pg_unavailable
from plant_procs import Proc, Status, history, session, start_historian, start_router

from kilnd.config import DEFAULT_CONFIG

pytestmark = [pytest.mark.integration, pytest.mark.slow]

KILNS = (1, 2, 3)
THERMAL_EVERY = 2  # thermal 2 Hz, published at 1 Hz
DRIVE_EVERY = 2  # drive 100 Hz, published at 50 Hz
THERMAL_ROOTS = ("thermal/", "pyrometer/", "burner/", "sim/thermal/", "sim/pyrometer/", "sim/burner/")
HISTORIAN = "plant/historian/status/historian"
ROUTER = "plant/router/status/router"


def kiln_config(tmp_path, k: int, router: str):
    """The shipped lab kiln as kiln/k on a plant network: a peer that connects to the router
    (the documented settings, docs/plant.md), at the test's low rates."""
    path = tmp_path / f"kiln-{k}.toml"
    path.write_text(
        f"extends = {json.dumps(str(DEFAULT_CONFIG))}\n\n"
        "[zenoh]\n"
        f'prefix = "kiln/{k}"\n'
        'mode = "peer"\n'
        "listen = []\n"
        f'connect = ["{router}"]\n'
        "multicast_scouting = false\n"
        'json5 = { "scouting/gossip/enabled" = false }\n\n'
        "[drive]\n"
        "speed_crossover_hz = 2.0\n"  # the bench's loop at 100 Hz: margin through the tracking loop
        "encoder_bandwidth_hz = 4.0\n\n"
        "[loop]\n"
        "drive = { rate_hz = 100.0, publish_hz = 50.0 }\n"
        "thermal = { rate_hz = 2.0, publish_hz = 1.0 }\n"
    )
    return path


class Reports:
    """Each kiln's latest loop statistics and every key seen, from the query client's session."""

    def __init__(self, s) -> None:
        self.lock = threading.Lock()
        self.loop: dict[tuple[str, str], dict] = {}
        self.keys: set[str] = set()
        self.subs = [s.declare_subscriber("kiln/**", self._on)]

    def _on(self, sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            self.keys.add(key)
        if "/status/loop/" in key:
            obj = json.loads(sample.payload.to_bytes())
            prefix, task = key.split("/status/loop/")
            with self.lock:
                self.loop[(prefix, task)] = obj

    def cycles(self, prefix: str, task: str = "thermal") -> int:
        with self.lock:
            return self.loop.get((prefix, task), {}).get("cycles", 0)


@pytest.fixture(params=["loopback", "netns"])
def hosts(request):
    """None (every kiln on this host's loopback), or the namespaces the kilns run in."""
    if request.param == "loopback":
        yield None
        return
    why = netns_unavailable()
    if why:
        pytest.skip(f"kilns as separate hosts: {why}")
    h = Hosts(len(KILNS))
    yield h
    h.close()


def test_a_plant_stores_every_sample_and_a_database_restart_loses_nothing(hosts, tmp_path):
    why = pg_unavailable()
    if why:
        pytest.fail(why)
    pg = PgCluster()
    port = _free_port()
    local = f"tcp/127.0.0.1:{port}"
    listen = [local] + ([f"tcp/{hosts.outside(k)}:{port}" for k in KILNS] if hosts else [])
    procs: list[Proc] = []
    daemons: dict[int, Proc] = {}
    client = None
    try:
        init = Proc(["historian", "--db", pg.url, "--init"])
        assert init.p.wait(30) == 0, init.output()
        router = start_router(listen[0], *[a for ep in listen[1:] for a in ("--listen", ep)])
        procs.append(router)
        historian = start_historian(pg.url, local, tmp_path / "spool")
        procs.append(historian)
        client = session("client", connect=[local])
        status = Status(client)
        reports = Reports(client)
        status.wait(HISTORIAN, lambda s: s["db"] == "ok")
        for k in KILNS:
            ep = f"tcp/{hosts.outside(k)}:{port}" if hosts else local
            daemons[k] = Proc(
                ["run", str(kiln_config(tmp_path, k, ep)), "--duration", "240"],
                prefix=hosts.prefix(k) if hosts else None,
            )
        assert wait_until(lambda: all(reports.cycles(f"kiln/{k}") >= 10 for k in KILNS), 90.0), {
            k: d.output()[-2000:] for k, d in daemons.items()
        }
        seen = status.wait(ROUTER, lambda s: s["kilns"] == [f"kiln/{k}" for k in KILNS])
        assert seen["sessions"]["peer"] == len(KILNS) and seen["sessions"]["client"] >= 2

        # The database goes away while the kilns publish, and comes back.
        pg.stop("immediate")
        down = status.wait(HISTORIAN, lambda s: s["db"].startswith("down") and s["spool"]["batches"] >= 2, 60.0)
        time.sleep(2.0)
        pg.start()
        status.wait(HISTORIAN, lambda s: s["db"] == "ok" and s["spool"]["batches"] == 0, 90.0)
        before = {k: reports.cycles(f"kiln/{k}") for k in KILNS}
        assert wait_until(lambda: all(reports.cycles(f"kiln/{k}") >= before[k] + 8 for k in KILNS), 60.0)
        for d in daemons.values():
            assert d.stop(30) == 0, d.output()[-3000:]
        time.sleep(1.0)  # the last statistics on their way
        final = status.wait(
            HISTORIAN,
            lambda s: s["queue"] == 0 and s["memory_rows"] == 0 and s["spool"]["batches"] == 0 and s["lag_s"] == 0.0,
            60.0,
        )
        assert final["dropped"] == {"queue": 0, "spool": 0} and final["rejected"] == 0
        assert down["received"] < final["received"]

        with psycopg.connect(pg.url) as conn:
            for k in KILNS:
                prefix = f"kiln/{k}"
                thermal, drive = reports.loop[(prefix, "thermal")], reports.loop[(prefix, "drive")]
                assert thermal["errors"] == 0 and drive["errors"] == 0
                counts = dict(
                    conn.execute(
                        "SELECT key, count(*) FROM kilnd.history WHERE key LIKE %s AND ts <= to_timestamp(%s) "
                        "GROUP BY key",
                        (prefix + "/%", thermal["ts"]),
                    ).fetchall()
                )
                thermal_keys = {
                    key
                    for key in reports.keys
                    if key.startswith(prefix + "/") and key[len(prefix) + 1 :].startswith(THERMAL_ROOTS)
                }
                assert len(thermal_keys) >= 60
                expected = -(-thermal["cycles"] // THERMAL_EVERY)  # published on cycles 1, 3, 5, ...
                assert {key: counts.get(key, 0) for key in thermal_keys} == dict.fromkeys(thermal_keys, expected), (
                    prefix,
                    thermal["cycles"],
                )
                (speed,) = conn.execute(
                    "SELECT count(*) FROM kilnd.history WHERE key = %s AND ts <= to_timestamp(%s)",
                    (f"{prefix}/drive/speed", drive["ts"]),
                ).fetchone()
                assert speed == drive["cycles"] // DRIVE_EVERY  # published on cycles 2, 4, 6, ...

                # History by query: exactly what is stored, in time order.
                key = f"{prefix}/thermal/slice/3/t1_hat"
                stored = conn.execute(
                    "SELECT extract(epoch FROM ts)::float8, value, quality FROM kilnd.history WHERE key = %s "
                    "ORDER BY ts",
                    (key,),
                ).fetchall()
                got, err = history(client, f"{key}?_time=[now(-1h)..]")
                assert not err and len(got) == len(stored) >= expected
                assert [(p["ts"], p["value"], p["quality"]) for _, p in got] == [
                    (pytest.approx(t, abs=1e-6), v, q) for t, v, q in stored
                ]
            (total,) = conn.execute(
                "SELECT count(*) FROM kilnd.history WHERE key LIKE 'kiln/_/thermal/slice/1/t2'"
            ).fetchone()
        got, err = history(client, "kiln/*/thermal/slice/1/t2?_time=[now(-1h)..]")
        assert not err and len(got) == total and {k for k, _ in got} == {f"kiln/{k}/thermal/slice/1/t2" for k in KILNS}
        for p in procs[::-1]:
            assert p.stop() == 0, p.output()[-3000:]
    finally:
        if client is not None:
            client.close()
        for d in daemons.values():
            d.kill()
        for p in procs:
            p.kill()
        pg.close()
