"""TLS, mutual authentication and access control against a real `kilnd run` process.

The certificates come from scripts/make-certs.sh (run here into a temporary directory, as an
admin would run it), the daemon loads the shipped config/zenoh/kilnd-tls.json5 through
`[zenoh] config_file` (only the certificate directory is changed), and clients load the shipped
config/zenoh/client-tls.json5. So this tests what the README tells a plant to deploy:

- an operator certificate (CN kilnd-operator) commands the drive;
- a certificate of the same CA with another CN (kilnd-viewer) reads signals but its commands
  never reach the daemon;
- a certificate from another CA (even with CN kilnd-operator), no certificate, or plain TCP
  cannot open a session at all.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from conftest import _free_port, wait_until
from daemon_process import ROOT, Collector, daemon_config

pytestmark = pytest.mark.integration  # daemons and clients over TLS

CONFIG_DIR = ROOT / "config" / "zenoh"
MAKE_CERTS = ROOT / "scripts" / "make-certs.sh"
EXAMPLE_TLS_DIR = "/etc/kilnd/tls"
EXAMPLE_ENDPOINT = "tls/kiln-pc.plant.example:7447"
START_TIMEOUT = 45.0  # the daemon under a loaded CI machine
REFUSED_WINDOW = 4.0  # how long a refused client is watched (a good one connects in well under 1 s)


def _make_certs(out: Path, *clients: str) -> None:
    if shutil.which("openssl") is None:
        pytest.fail("openssl is needed to make the test certificates (apt-get install openssl)")
    res = subprocess.run(
        ["bash", str(MAKE_CERTS), "-o", str(out), "-n", "127.0.0.1", "-n", "localhost", *clients],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    for name in ("ca", "kilnd", *clients):
        assert (out / f"{name}.pem").is_file() and (out / f"{name}.key").is_file(), res.stdout


def _replace(text: str, old: str, new: str) -> str:
    assert old in text, f"{old!r} is no longer in the example config; update this test"
    return text.replace(old, new)


def _daemon_json5(tmp: Path, tls_dir: Path) -> Path:
    text = _replace((CONFIG_DIR / "kilnd-tls.json5").read_text(), EXAMPLE_TLS_DIR, str(tls_dir))
    path = tmp / "kilnd-tls.json5"
    path.write_text(text)
    return path


def _client_json5(d: SimpleNamespace, cert: str | None, cert_dir: Path | None = None) -> Path:
    """The shipped client config with this test's CA, daemon endpoint and client certificate
    (`cert` = a CN made by make-certs.sh in `cert_dir`; None = present no certificate)."""
    text = (CONFIG_DIR / "client-tls.json5").read_text()
    text = _replace(text, EXAMPLE_ENDPOINT, d.endpoint)
    text = _replace(text, f"{EXAMPLE_TLS_DIR}/ca.pem", str(d.tls / "ca.pem"))
    if cert is None:
        text = _replace(text, f'"{EXAMPLE_TLS_DIR}/kilnd-operator.pem"', "null")
        text = _replace(text, f'"{EXAMPLE_TLS_DIR}/kilnd-operator.key"', "null")
        text = _replace(text, "enable_mtls: true", "enable_mtls: false")
    else:
        text = _replace(text, f"{EXAMPLE_TLS_DIR}/kilnd-operator", str((cert_dir or d.tls) / cert))
    path = d.tmp / f"client-{cert or 'nocert'}-{uuid.uuid4().hex[:6]}.json5"
    path.write_text(text)
    return path


def _conf(path: Path, mode: str | None = None) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(path))
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    return conf


def _count(got: Collector, key: str) -> int:
    with got.lock:
        return len(got.samples.get(key, ()))


def _log(d: SimpleNamespace) -> str:
    return d.log.read_text(errors="replace")


def _open(d: SimpleNamespace, path: Path) -> zenoh.Session:
    """Open a client-mode session from `path`, retrying while the daemon is still starting."""
    deadline = time.monotonic() + START_TIMEOUT
    while True:
        try:
            return zenoh.open(_conf(path))
        except zenoh.ZError as exc:
            if d.proc.poll() is not None:
                pytest.fail(f"the daemon exited ({d.proc.returncode}):\n{_log(d)}")
            if time.monotonic() > deadline:
                pytest.fail(f"could not reach the daemon over TLS: {exc}\n{_log(d)}")
            time.sleep(0.3)


def _command(session: zenoh.Session, key: str, payload: dict, timeout: float = 10.0) -> dict:
    """Send a command; retry while the command queryable is not yet known to this session
    (zenoh then returns no reply at once), so the daemon sees exactly one command."""
    deadline = time.monotonic() + timeout
    while True:
        replies = [
            r.ok for r in session.get(key, payload=json.dumps(payload).encode(), timeout=5.0) if r.ok is not None
        ]
        if replies:
            assert len(replies) == 1, replies
            return json.loads(replies[0].payload.to_bytes())
        assert time.monotonic() < deadline, f"no reply to {key} within {timeout} s"
        time.sleep(0.2)


@pytest.fixture(scope="module")
def tls_daemon(tmp_path_factory):
    """`kilnd run` on the lab kiln behind the example TLS + ACL config, on a free TLS port."""
    tmp = tmp_path_factory.mktemp("security")
    tls, rogue = tmp / "tls", tmp / "rogue"
    _make_certs(tls, "kilnd-operator", "kilnd-viewer")
    # Another CA, minting a certificate with the operator's CN: what an attacker can do.
    _make_certs(rogue, "kilnd-operator")
    prefix = f"kiln/sectest{uuid.uuid4().hex[:10]}"  # the example ACL covers kiln/**
    port = _free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = daemon_config(tmp, prefix, endpoint, zenoh_config=_daemon_json5(tmp, tls))
    log = tmp / "daemon.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "kilnd.cli", "run", str(cfg), "--duration", "90"],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    d = SimpleNamespace(proc=proc, prefix=prefix, port=port, endpoint=endpoint, tmp=tmp, tls=tls, rogue=rogue, log=log)
    try:
        # Up and publishing, seen through an operator certificate: only then can the refusals
        # below mean anything.
        session = _open(d, _client_json5(d, "kilnd-operator"))
        got = Collector()
        try:
            session.declare_subscriber(f"{prefix}/**", got)
            assert wait_until(lambda: f"{prefix}/drive/speed_ref" in got.keys(), START_TIMEOUT), _log(d)
        finally:
            session.close()
        yield d
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


def test_operator_certificate_commands_the_drive(tls_daemon):
    d = tls_daemon
    session = _open(d, _client_json5(d, "kilnd-operator"))
    got = Collector()
    ref_key = f"{d.prefix}/drive/speed_ref"
    try:
        session.declare_subscriber(f"{d.prefix}/**", got)
        assert wait_until(lambda: ref_key in got.keys(), 10.0)
        start = got.last(ref_key)["value"]
        target = round(start + 0.3, 3)
        reply = _command(session, f"{d.prefix}/cmd/drive/speed", {"id": "op-1", "speed_rpm": target})
        assert reply["id"] == "op-1" and reply["accepted"] is True, reply
        # Ramp-limited, so first it moves toward the target, then reaches it.
        assert wait_until(lambda: got.last(ref_key)["value"] > start + 0.05, 10.0)
        assert wait_until(lambda: abs(got.last(ref_key)["value"] - target) < 1e-6, 10.0)
        status = f"{d.prefix}/status/commands"
        assert wait_until(
            lambda: (got.last(status).get("last") or {}).get("id") == "op-1" if status in got.keys() else False, 5.0
        )
    finally:
        session.close()
    assert d.proc.poll() is None
    assert wait_until(lambda: "id=op-1" in _log(d), 5.0)  # the daemon logged it as accepted
    assert any("id=op-1" in ln and "accepted" in ln for ln in _log(d).splitlines())


def test_other_common_name_reads_but_cannot_command(tls_daemon):
    d = tls_daemon
    viewer = _open(d, _client_json5(d, "kilnd-viewer"))
    operator = _open(d, _client_json5(d, "kilnd-operator"))
    seen, got = Collector(), Collector()
    ref_key = f"{d.prefix}/drive/speed_ref"
    status = f"{d.prefix}/status/commands"
    cmd = f"{d.prefix}/cmd/drive/speed"
    try:
        viewer.declare_subscriber(f"{d.prefix}/**", seen)
        operator.declare_subscriber(f"{d.prefix}/**", got)
        # Reading is allowed: signals arrive, and the daemon's liveliness token is visible.
        assert wait_until(lambda: _count(seen, ref_key) >= 5, 10.0)
        alive = [r.ok for r in viewer.liveliness().get(f"{d.prefix}/status/alive", timeout=5.0) if r.ok]
        assert [str(s.key_expr) for s in alive] == [f"{d.prefix}/status/alive"]

        assert wait_until(lambda: status in got.keys(), 5.0)  # published at least every second
        before = got.last(status)["applied"]
        v0 = got.last(ref_key)["value"]
        # A valid command (kilnd itself would accept it) from the viewer: for a while, and
        # however often it is sent, no reply at all, since the ACL drops it in the daemon.
        t_sent = time.monotonic()
        replies = []
        while time.monotonic() - t_sent < 2.0:
            replies += [r for r in viewer.get(cmd, payload=b'{"id": "intruder-1", "speed_rpm": 1.0}', timeout=2.0)]
            time.sleep(0.2)
        assert replies == []
        # The operator's next command is the very next one applied: the viewer's never was.
        reply = _command(operator, cmd, {"id": "op-after", "speed_rpm": v0})
        assert reply["accepted"] is True, reply
        assert wait_until(lambda: (got.last(status)["last"] or {}).get("id") == "op-after", 5.0)
        assert got.last(status)["applied"] == before + 1
        with got.lock:
            refs = [s["value"] for t, s in got.samples[ref_key] if t >= t_sent]
        assert refs and min(refs) > v0 - 1e-6  # never ramped down toward the viewer's 1.0
    finally:
        viewer.close()
        operator.close()
    assert d.proc.poll() is None
    assert "intruder-1" not in _log(d)  # the command intake never saw it


def _assert_refused(d: SimpleNamespace, refused: dict[str, zenoh.Config]) -> None:
    """Each of `refused` (peer-mode configs, which keep retrying in the background instead of
    failing) gets no session and no data, while a good client opened at the same time does."""
    good = _conf(_client_json5(d, "kilnd-viewer"), mode="peer")
    sessions = {name: zenoh.open(conf) for name, conf in {**refused, "control": good}.items()}
    got = {name: Collector() for name in sessions}
    t0 = time.monotonic()
    try:
        for name, s in sessions.items():
            s.declare_subscriber(f"{d.prefix}/**", got[name])
        assert wait_until(lambda: f"{d.prefix}/drive/speed_ref" in got["control"].keys(), 20.0)
        time.sleep(max(0.0, REFUSED_WINDOW - (time.monotonic() - t0)))
        for name in refused:
            assert list(sessions[name].info.peers_zid()) == [], f"{name} reached the daemon"
            assert got[name].keys() == set(), f"{name} received data"
    finally:
        for s in sessions.values():
            s.close()
    assert d.proc.poll() is None


def test_certificate_from_another_ca_or_none_cannot_connect(tls_daemon):
    d = tls_daemon
    rogue = _client_json5(d, "kilnd-operator", cert_dir=d.rogue)  # the operator's CN, wrong CA
    nocert = _client_json5(d, None)
    # In client mode (the example's), zenoh.open itself fails: the handshake is refused.
    for path in (rogue, nocert):
        with pytest.raises(zenoh.ZError, match="(?i)unable to connect"):
            zenoh.open(_conf(path))
    _assert_refused(d, {"rogue CA": _conf(rogue, mode="peer"), "no cert": _conf(nocert, mode="peer")})


def test_plain_tcp_cannot_reach_the_daemon(tls_daemon):
    d = tls_daemon
    tcp = f"tcp/127.0.0.1:{d.port}"  # the daemon's only port, spoken to without TLS
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([tcp]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with pytest.raises(zenoh.ZError, match="(?i)unable to connect"):
        zenoh.open(conf)
    peer = zenoh.Config()
    peer.insert_json5("mode", '"peer"')
    peer.insert_json5("connect/endpoints", json.dumps([tcp]))
    peer.insert_json5("scouting/multicast/enabled", "false")
    _assert_refused(d, {"plain tcp": peer})


def test_tail_and_record_connect_with_a_client_certificate(tls_daemon):
    d = tls_daemon
    viewer = _client_json5(d, "kilnd-viewer")
    # A good certificate, but trusting another CA: the client refuses the daemon's certificate.
    wrong_ca = _client_json5(d, "kilnd-viewer")
    wrong_ca.write_text(_replace(wrong_ca.read_text(), str(d.tls / "ca.pem"), str(d.rogue / "ca.pem")))
    cli = [sys.executable, "-m", "kilnd.cli"]
    run = dict(cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv = d.tmp / "tls-record.csv"
    tail = subprocess.Popen(
        [
            *cli,
            "tail",
            f"{d.prefix}/drive/speed_ref",
            "--zenoh-config",
            str(viewer),
            "--count",
            "3",
            "--duration",
            "30",
        ],
        **run,
    )
    record = subprocess.Popen(
        [
            *cli,
            "record",
            str(csv),
            f"{d.prefix}/**",
            "--zenoh-config",
            str(viewer),
            "--duration",
            "5",
            "--warmup",
            "1",
            "--force",
        ],
        **run,
    )
    # A refused handshake is a clear error and exit 2, not a traceback nor a silent wait.
    bad = subprocess.run(
        [*cli, "tail", "--zenoh-config", str(wrong_ca), "--once"], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    out, err = tail.communicate(timeout=60)
    assert tail.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 3 and all(ln.startswith(f"{d.prefix}/drive/speed_ref ") for ln in lines), out
    _, err = record.communicate(timeout=60)
    assert record.returncode == 0, err
    header, *rows = csv.read_text().splitlines()
    assert "drive/speed_ref" in header and len(rows) >= 10, err
    assert bad.returncode == 2 and "cannot open the zenoh session" in bad.stderr, bad.stderr
    assert "Traceback" not in bad.stderr
