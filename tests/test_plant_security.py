"""The plant's security model against real processes: `kilnd router` with the shipped
config/zenoh/router-tls.json5, a `kilnd run` daemon with config/zenoh/kiln-plant-tls.json5 (its
own certificate, CN kiln-1), `kilnd historian` on a real PostgreSQL with its certificate, and
client sessions with the certificates of make-certs.sh. Only the certificate paths and
endpoints of the shipped files are changed.

Asserted, as docs/plant.md says: a kiln publishes under its own prefix only (kiln-2's forgery
under kiln/1 reaches nobody, nor does its queryable on kiln/1's commands); anyone authenticated
watches and queries history; only operators command (a viewer's command never reaches the
daemon); a plain TCP client cannot join.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh
from conftest import _free_port, wait_until
from pg_cluster import PgCluster, pg_unavailable
from plant_procs import Proc, history
from test_security import CONFIG_DIR, EXAMPLE_TLS_DIR, _make_certs, _replace

from kilnd.config import DEFAULT_CONFIG

pytestmark = [pytest.mark.integration, pytest.mark.slow]

CLIENTS = ("kiln-1", "kiln-2", "kilnd-historian", "kilnd-viewer", "kilnd-operator")


def make_certs(tls: Path) -> None:
    _make_certs(tls, *CLIENTS)  # the daemon's kilnd.pem and the clients
    import subprocess

    from test_security import MAKE_CERTS

    r = subprocess.run(
        ["bash", str(MAKE_CERTS), "-o", str(tls), "-s", "kilnd-router", "-n", "127.0.0.1", "-n", "localhost"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and (tls / "kilnd-router.pem").is_file(), r.stdout + r.stderr


def kiln_json5(tmp: Path, tls: Path, cn: str, port: int) -> Path:
    text = (CONFIG_DIR / "kiln-plant-tls.json5").read_text()
    text = _replace(text, "tls/router.plant.example:7447", f"tls/127.0.0.1:{port}")
    text = _replace(text, f"{EXAMPLE_TLS_DIR}/kiln.", f"{tls}/{cn}.")
    text = _replace(text, EXAMPLE_TLS_DIR, str(tls))
    path = tmp / f"{cn}.json5"
    path.write_text(text)
    return path


def client_json5(tmp: Path, tls: Path, cn: str, port: int) -> Path:
    text = (CONFIG_DIR / "client-tls.json5").read_text()
    text = _replace(text, "tls/kiln-pc.plant.example:7447", f"tls/127.0.0.1:{port}")
    text = _replace(text, f"{EXAMPLE_TLS_DIR}/kilnd-operator", f"{tls}/{cn}")
    text = _replace(text, EXAMPLE_TLS_DIR, str(tls))
    path = tmp / f"client-{cn}.json5"
    path.write_text(text)
    return path


def daemon_toml(tmp: Path, zenoh_config: Path) -> Path:
    text = DEFAULT_CONFIG.read_text()
    text = _replace(
        text,
        'mode = "peer"\nprefix = "kiln/lab"',
        f'prefix = "kiln/1"\nconfig_file = {json.dumps(str(zenoh_config))}',
    )
    text = _replace(text, 'listen = ["tcp/127.0.0.1:7447"]\nmulticast_scouting = false\n', "")
    text = _replace(
        text, "drive = { rate_hz = 1000.0, publish_hz = 50.0 }", "drive = { rate_hz = 200.0, publish_hz = 50.0 }"
    )
    path = tmp / "kiln-1.toml"
    path.write_text(text)
    return path


class Got:
    def __init__(self) -> None:
        self.samples: list[tuple[str, dict]] = []

    def __call__(self, sample) -> None:
        try:
            self.samples.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))
        except ValueError:
            self.samples.append((str(sample.key_expr), {}))

    def keys(self) -> set[str]:
        return {k for k, _ in list(self.samples)}


def test_the_routers_access_control_is_the_plants_security_model(tmp_path):
    if pg_unavailable():
        pytest.fail(pg_unavailable())
    tls = tmp_path / "tls"
    make_certs(tls)
    port = _free_port()
    router_cfg = tmp_path / "router-tls.json5"
    router_cfg.write_text(_replace((CONFIG_DIR / "router-tls.json5").read_text(), EXAMPLE_TLS_DIR, str(tls)))
    pg = PgCluster()
    procs: list[Proc] = []
    sessions: list[zenoh.Session] = []

    def open_as(cn: str, kind: str = "client") -> zenoh.Session:
        path = client_json5(tmp_path, tls, cn, port) if kind == "client" else kiln_json5(tmp_path, tls, cn, port)
        s = zenoh.open(zenoh.Config.from_file(str(path)))
        sessions.append(s)
        return s

    try:
        assert Proc(["historian", "--db", pg.url, "--init"]).p.wait(30) == 0
        router = Proc(["router", "--zenoh-config", str(router_cfg), "--listen", f"tls/127.0.0.1:{port}"])
        procs.append(router)
        router.wait_for(r"kilnd router: zid")
        daemon = Proc(
            ["run", str(daemon_toml(tmp_path, kiln_json5(tmp_path, tls, "kiln-1", port))), "--duration", "120"]
        )
        procs.append(daemon)
        hist = Proc(
            [
                "historian",
                "--db",
                pg.url,
                "--zenoh-config",
                str(client_json5(tmp_path, tls, "kilnd-historian", port)),
                "--spool",
                str(tmp_path / "spool"),
            ]
        )
        procs.append(hist)
        hist.wait_for(r"kilnd historian: storing")

        viewer = open_as("kilnd-viewer")
        got = Got()
        viewer.declare_subscriber("kiln/**", got)
        status = Got()
        viewer.declare_subscriber("plant/**", status)
        t1 = "kiln/1/thermal/slice/1/t2"
        assert wait_until(lambda: t1 in got.keys(), 60.0), daemon.output()[-2000:] + router.output()
        alive = [str(r.ok.key_expr) for r in viewer.liveliness().get("kiln/**", timeout=5) if r.ok]
        assert "kiln/1/status/alive" in alive
        assert wait_until(lambda: "plant/historian/status/historian" in status.keys(), 10.0)  # its own status passes

        # kiln-2 publishes under its own prefix; its forgery under kiln/1 and its queryable on
        # kiln/1's commands reach nobody
        kiln2 = open_as("kiln-2", "kiln")
        impostor = kiln2.declare_queryable("kiln/1/cmd/**", lambda q: q.reply(q.key_expr, b'{"accepted": true}'))
        time.sleep(1.0)
        for _ in range(5):
            kiln2.put(
                "kiln/2/thermal/slice/1/t2",
                json.dumps({"value": 1.0, "unit": "degC", "quality": "good", "ts": time.time()}),
            )
            kiln2.put(t1, json.dumps({"value": 12345.0, "unit": "degC", "quality": "good", "ts": time.time()}))
            time.sleep(0.2)
        assert wait_until(lambda: "kiln/2/thermal/slice/1/t2" in got.keys(), 10.0)
        time.sleep(1.0)
        assert not [p for k, p in got.samples if k == t1 and p.get("value") == 12345.0]

        # anyone authenticated queries history (the historian stored kiln/1, not kiln-2's forgery)
        assert wait_until(lambda: len(history(viewer, f"{t1}?_time=[now(-5m)..]")[0]) >= 3, 30.0)
        ok, err = history(viewer, f"{t1}?_time=[now(-5m)..]")
        assert not err and all(p["value"] != 12345.0 for _, p in ok)
        assert history(viewer, "kiln/1/**?_time=[now(-5m)..]", timeout=3.0) == ([], [])  # not a signal root

        # only operators command: the viewer's command gets no reply and never reaches the daemon
        cmd = "kiln/1/cmd/drive/speed"
        replies = list(viewer.get(cmd, payload=b'{"id": "viewer-1", "speed_rpm": 1.5}', timeout=3.0))
        assert [r for r in replies if r.ok is not None] == []
        operator = open_as("kilnd-operator")
        deadline = time.monotonic() + 20
        answers: list[dict] = []
        while not answers and time.monotonic() < deadline:
            answers = [
                json.loads(r.ok.payload.to_bytes())
                for r in operator.get(cmd, payload=b'{"id": "op-1", "speed_rpm": 1.6}', timeout=5.0)
                if r.ok is not None
            ]
        assert answers == [{"id": "op-1", "accepted": True, "reason": "queued; applied at the next cycle"}]
        assert wait_until(lambda: "id=op-1" in daemon.output(), 10.0)
        assert "viewer-1" not in daemon.output()
        del impostor

        # a plain TCP client cannot even join
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        plain.insert_json5("scouting/multicast/enabled", "false")
        with pytest.raises(zenoh.ZError):
            zenoh.open(plain)

        stats = [p for k, p in status.samples if k == "plant/router/status/router"]
        assert stats and any(r.get("auth") == "kiln-1" for r in stats[-1]["remotes"])
    finally:
        for s in sessions:
            s.close()
        for p in procs[::-1]:
            p.stop()
        pg.close()
