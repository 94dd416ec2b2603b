"""`kilnd opcua` against a real `kilnd run`: an asyncua client over Basic256Sha256 SignAndEncrypt
with username/password logins browses, reads and writes through the gateway, a separate process
subscribed to the daemon over Zenoh.

One daemon and one gateway serve the module's `env` tests (each takes seconds to start); they
run in file order, and the last of them stops the daemon.
"""

from __future__ import annotations

import asyncio
import math
import shutil
import subprocess
import sys
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

import pytest
from asyncua import Client, ua
from asyncua.crypto import cert_gen
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from conftest import _free_port, wait_until
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID
from daemon_process import Proc, daemon_config, kilnd_args, run_kilnd

from kilnd.apps.opcua import mapping
from kilnd.apps.opcua.bridge import CommandOutcome
from kilnd.apps.opcua.writes import status_of

pytestmark = pytest.mark.integration  # the gateway and a daemon as processes, OPC UA over TCP

OPERATOR, OPERATOR_PW = "alice", "operator-password"
VIEWER, VIEWER_PW = "victor", "viewer-password"
CLIENT_URI = "urn:kilnd-test:dcs"
RAMP = 0.5  # lab-kiln speed_ramp_rpm_per_s
SLICES = 10  # lab kiln
STALE_S = 4.0


def _kilnd(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return run_kilnd("opcua", *args, stdin=stdin, timeout=120)


def _client_cert(folder: Path, name: str) -> tuple[Path, Path]:
    """A DCS's self-signed application certificate, as its own tooling would make it."""
    folder.mkdir(parents=True, exist_ok=True)
    key = cert_gen.generate_private_key()
    cert = cert_gen.generate_self_signed_app_certificate(
        key,
        name,
        {},
        [x509.UniformResourceIdentifier(CLIENT_URI), x509.DNSName("localhost")],
        extended=[ExtendedKeyUsageOID.CLIENT_AUTH],
        days=30,
    )
    (folder / "key.pem").write_bytes(cert_gen.dump_private_key_as_pem(key))
    (folder / "cert.der").write_bytes(cert.public_bytes(serialization.Encoding.DER))
    return folder / "cert.der", folder / "key.pem"


class Env:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.prefix = f"kilntest/{uuid.uuid4().hex[:12]}"
        self.zenoh = f"tcp/127.0.0.1:{_free_port()}"
        self.url = f"opc.tcp://127.0.0.1:{_free_port()}/kilnd"
        self.state = root / "state"
        self.server_cert = self.state / "pki" / "own" / "cert.der"
        self.cert, self.key = _client_cert(root / "dcs", "test DCS")
        self.daemon: Proc | None = None
        self.gateway: Proc | None = None
        self.ns: int | None = None

    def nid(self, key: str) -> ua.NodeId:
        return ua.NodeId(f"{self.prefix}/{key}", self.ns)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = Env(tmp_path_factory.mktemp("opcua"))
    cfg = daemon_config(e.root, e.prefix, e.zenoh)
    text = cfg.read_text()
    assert "settle_s = 1800.0" in text
    text = text.replace("settle_s = 1800.0", "settle_s = 3.0", 1)  # T1 hat good soon
    if "[drive.safe_state]" not in text:
        # A loaded CI machine's stalls must not put the drive in its safe state (creep) under
        # the speed tests: that is the daemon's behaviour, tested elsewhere, not the gateway's.
        text += "\n[drive.safe_state]\nmax_overrun_s = 1000.0\n"
    cfg.write_text(text)
    # The set-up commands a plant engineer runs: users, then the certificate; trust the DCS.
    for name, role, pw in ((OPERATOR, "operator", OPERATOR_PW), (VIEWER, "viewer", VIEWER_PW)):
        r = _kilnd("--state-dir", str(e.state), "--add-user", name, "--role", role, stdin=pw + "\n")
        assert r.returncode == 0, r.stderr
    r = _kilnd("--state-dir", str(e.state), "--make-cert")
    assert r.returncode == 0 and e.server_cert.exists(), r.stderr
    shutil.copy(e.cert, e.state / "pki" / "trusted" / "test-dcs.der")
    e.daemon = Proc(kilnd_args("run", str(cfg), "--duration", "600"))
    e.gateway = Proc(
        [
            sys.executable,
            "-m",
            "kilnd.cli",
            "opcua",
            str(cfg),
            "--endpoint",
            e.url,
            "--state-dir",
            str(e.state),
            "--stale",
            str(STALE_S),
        ]
    )
    try:
        assert wait_until(lambda: "serving" in e.gateway.text() or e.gateway.p.poll() is not None, 60.0)
        assert e.gateway.p.poll() is None, e.gateway.text()
        yield e
    finally:
        rc = e.gateway.stop()
        e.daemon.stop()
        print(e.gateway.text()[-4000:])
    assert rc == 0, f"the gateway did not stop cleanly on SIGTERM (rc {rc})"
    assert "Traceback" not in e.gateway.text()  # every refusal above is a status code, not a crash


async def _connect(
    e: Env, user: str | None, password: str | None, cert: Path | None = None, key: Path | None = None
) -> Client:
    c = Client(e.url, timeout=20)
    c.application_uri = CLIENT_URI
    # The DCS side of the trust exchange: it encrypts to the gateway certificate it was given.
    await c.set_security(
        SecurityPolicyBasic256Sha256,
        str(cert or e.cert),
        str(key or e.key),
        server_certificate=str(e.server_cert),
        mode=ua.MessageSecurityMode.SignAndEncrypt,
    )
    if user is not None:
        c.set_user(user)
        c.set_password(password)
    await c.connect()
    e.ns = await c.get_namespace_index(mapping.NAMESPACE_URI)
    return c


async def _read(c: Client, nid: ua.NodeId) -> ua.DataValue:
    return await c.get_node(nid).read_data_value(raise_on_bad_status=False)


async def _poll(predicate, timeout: float, period: float = 0.2) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        if await predicate():
            return True
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(period)


async def _child(node, path: list[str], timeout: float = 30.0):
    """``node.get_child(path)`` once the gateway has created it (nodes appear with the first
    sample of their signal)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return await node.get_child(path)
        except ua.UaError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def _write(c: Client, nid: ua.NodeId, variant: ua.Variant) -> int:
    """The StatusCode of one Write, as the server answered it."""
    params = ua.WriteParameters()
    wv = ua.WriteValue()
    wv.NodeId = nid
    wv.AttributeId = ua.AttributeIds.Value
    wv.Value = ua.DataValue(variant)
    params.NodesToWrite = [wv]
    return (await c.uaclient.write(params))[0].value


def _run(coro):
    return asyncio.run(coro)


# --------------------------------------------------------------------------------------------
def test_endpoints_are_encrypted_and_anonymous_is_refused(env):
    async def main():
        probe = Client(env.url, timeout=20)
        endpoints = await probe.connect_and_get_server_endpoints()
        assert endpoints
        assert {ep.SecurityMode for ep in endpoints} == {ua.MessageSecurityMode.SignAndEncrypt}
        assert any(ep.SecurityPolicyUri.endswith("#Basic256Sha256") for ep in endpoints)
        tokens = {t.TokenType for ep in endpoints for t in ep.UserIdentityTokens}
        assert tokens == {ua.UserTokenType.UserName}
        # The endpoint's certificate is the one --make-cert wrote, with the ApplicationUri SAN.
        assert all(ep.ServerCertificate == env.server_cert.read_bytes() for ep in endpoints)
        server_cert = x509.load_der_x509_certificate(env.server_cert.read_bytes())
        san = server_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert endpoints[0].Server.ApplicationUri in san.get_values_for_type(x509.UniformResourceIdentifier)

        with pytest.raises(ua.uaerrors.BadIdentityTokenRejected):  # anonymous: not offered, and refused
            c = Client(env.url, timeout=20)
            c.application_uri = CLIENT_URI
            await c.set_security(
                SecurityPolicyBasic256Sha256,
                str(env.cert),
                str(env.key),
                server_certificate=str(env.server_cert),
                mode=ua.MessageSecurityMode.SignAndEncrypt,
            )
            await c.connect()
            await c.disconnect()
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await _connect(env, OPERATOR, "not the password")

    _run(main())


def test_untrusted_client_is_rejected_then_trusted_by_moving_its_certificate(env):
    cert, key = _client_cert(env.root / "other", "other DCS")
    rejected = env.state / "pki" / "rejected"

    async def main():
        with pytest.raises(ua.uaerrors.BadCertificateUntrusted):
            await _connect(env, OPERATOR, OPERATOR_PW, cert, key)
        filed = list(rejected.glob("other DCS*.der"))
        assert len(filed) == 1 and filed[0].read_bytes() == cert.read_bytes()
        filed[0].rename(env.state / "pki" / "trusted" / filed[0].name)  # the administrator's move
        c = await _connect(env, VIEWER, VIEWER_PW, cert, key)  # no gateway restart
        await c.disconnect()

    _run(main())


def test_browse_and_read_every_slice(env):
    async def main():
        c = await _connect(env, VIEWER, VIEWER_PW)
        try:
            kiln = await _child(c.nodes.objects, [f"{env.ns}:Kiln({env.prefix})"])
            thermal = await _child(kiln, [f"{env.ns}:Thermal"])

            async def all_slices():
                names = {(await n.read_browse_name()).Name for n in await thermal.get_children()}
                return {f"Slice{i:02d}" for i in range(1, SLICES + 1)} <= names

            assert await _poll(all_slices, 30.0)
            now = datetime.now(UTC)
            for i in range(1, SLICES + 1):
                node = await _child(thermal, [f"{env.ns}:Slice{i:02d}", f"{env.ns}:T1_hat"])
                assert node.nodeid == env.nid(f"thermal/slice/{i}/t1_hat")

                async def good():
                    return (await node.read_data_value(raise_on_bad_status=False)).StatusCode.is_good()

                assert await _poll(good, 30.0), f"slice {i}: {await node.read_data_value(raise_on_bad_status=False)}"
                dv = await node.read_data_value()
                assert dv.Value.VariantType == ua.VariantType.Double
                assert 300.0 < dv.Value.Value < 2000.0, (i, dv.Value.Value)  # a hot lab kiln's tube
                assert abs((dv.SourceTimestamp - now).total_seconds()) < 120.0
                eu = await (await node.get_child(["0:EngineeringUnits"])).read_value()
                assert (eu.UnitId, eu.DisplayName.Text) == (4408652, "°C")  # UNECE CEL
            drive = await kiln.get_child([f"{env.ns}:Drive"])
            names = {(await n.read_browse_name()).Name for n in await drive.get_children()}
            assert {"Speed", "SpeedRef", "SpeedSetpoint", "Mode", "Torque_hat"} <= names
            assert (await _read(c, env.nid("status/alive"))).Value.Value is True
            pyro = await kiln.get_child([f"{env.ns}:Pyrometers", f"{env.ns}:Pyrometer01", f"{env.ns}:Temperature"])
            assert (await pyro.read_data_value(raise_on_bad_status=False)).Value.VariantType == ua.VariantType.Double
        finally:
            await c.disconnect()

    _run(main())


def test_operator_writes_speed_setpoint_and_the_drive_follows(env):
    target = 3.4  # a 3 s ramp at 0.5 rpm/s from 1.9: plenty of intermediate values

    class Changes:  # what a DCS subscribed to Drive/SpeedRef is told
        def __init__(self) -> None:
            self.values: list[float] = []

        def datachange_notification(self, node, val, data) -> None:
            self.values.append(val)

    async def main():
        c = await _connect(env, OPERATOR, OPERATOR_PW)
        try:
            ref, sp = env.nid("drive/speed_ref"), env.nid("cmd/drive/speed")

            async def at(node, value):
                dv = await _read(c, node)
                return dv.StatusCode.is_good() and abs(dv.Value.Value - value) < 1e-6

            assert await _poll(lambda: at(ref, 1.9), 30.0)  # the lab kiln's configured reference
            changes = Changes()
            sub = await c.create_subscription(100, changes)
            await sub.subscribe_data_change(c.get_node(ref))
            assert await _write(c, sp, ua.Variant(target, ua.VariantType.Double)) == ua.StatusCodes.Good
            t0 = time.monotonic()
            assert await _poll(lambda: at(ref, target), 30.0)
            assert time.monotonic() - t0 > 0.5 * (target - 1.9) / RAMP  # ramped, not stepped
            assert await _poll(lambda: _async_true(changes.values and abs(changes.values[-1] - target) < 1e-6), 10.0)
            seen = changes.values
            assert any(1.95 < v < target - 0.05 for v in seen), seen  # the ramp, as notified
            assert all(b >= a - 1e-9 for a, b in zip(seen, seen[1:])), seen
            assert (await _read(c, sp)).Value.Value == pytest.approx(target)
            result = (await _read(c, env.nid("cmd/drive/speed#LastResult"))).Value.Value
            assert result.startswith("accepted"), result
            await sub.delete()
        finally:
            await c.disconnect()

    _run(main())


async def _async_true(x) -> bool:
    return bool(x)


def test_forbidden_writes_are_refused(env):
    async def main():
        op = await _connect(env, OPERATOR, OPERATOR_PW)
        viewer = await _connect(env, VIEWER, VIEWER_PW)
        try:
            sp, ref = env.nid("cmd/drive/speed"), env.nid("drive/speed_ref")
            before = (await _read(op, ref)).Value.Value
            # Out of range: the daemon refuses it, and says why in LastResult.
            assert await _write(op, sp, ua.Variant(7.0, ua.VariantType.Double)) == ua.StatusCodes.BadOutOfRange
            result = (await _read(op, env.nid("cmd/drive/speed#LastResult"))).Value.Value
            assert "out of bounds" in result, result
            # Not the node's type.
            assert await _write(op, sp, ua.Variant("fast", ua.VariantType.String)) == ua.StatusCodes.BadTypeMismatch
            # A measured value is read-only, for every role.
            t1 = env.nid("thermal/slice/3/t1_hat")
            assert await _write(op, t1, ua.Variant(1500.0, ua.VariantType.Double)) == ua.StatusCodes.BadNotWritable
            # A viewer may not write even the writable nodes.
            assert (
                await _write(viewer, sp, ua.Variant(1.0, ua.VariantType.Double)) == ua.StatusCodes.BadUserAccessDenied
            )
            assert (
                await _write(viewer, env.nid("cmd/alarm/ack"), ua.Variant(True, ua.VariantType.Boolean))
                == ua.StatusCodes.BadUserAccessDenied
            )
            await asyncio.sleep(1.5)
            assert (await _read(op, ref)).Value.Value == pytest.approx(before)  # nothing moved
            assert 300.0 < (await _read(op, t1)).Value.Value < 2000.0
        finally:
            await op.disconnect()
            await viewer.disconnect()

    _run(main())


def test_mode_and_alarm_acknowledge(env):
    async def main():
        c = await _connect(env, OPERATOR, OPERATOR_PW)
        try:
            mode = env.nid("cmd/drive/mode")
            status = await _write(c, mode, ua.Variant("manual", ua.VariantType.String))
            assert status == ua.StatusCodes.Good

            async def reads(value):
                dv = await _read(c, mode)
                return dv.StatusCode.is_good() and dv.Value.Value == value

            assert await _poll(lambda: reads("manual"), 10.0)
            assert await _write(c, mode, ua.Variant("warp", ua.VariantType.String)) == ua.StatusCodes.BadInvalidArgument
            assert await _write(c, mode, ua.Variant("auto", ua.VariantType.String)) == ua.StatusCodes.Good
            assert await _poll(lambda: reads("auto"), 10.0)  # the daemon's status/drive says so

            async def back_to_program():  # auto follows the configured 1.9 rpm again
                return abs((await _read(c, env.nid("drive/speed_ref"))).Value.Value - 1.9) < 1e-6

            assert await _poll(back_to_program, 20.0)
            ack = await _write(c, env.nid("cmd/alarm/ack"), ua.Variant(True, ua.VariantType.Boolean))
            if ack != ua.StatusCodes.BadNotSupported:  # cmd/alarm/ack may not exist yet either
                assert ack == ua.StatusCodes.Good
                text = (await _read(c, env.nid("cmd/alarm/ack#LastResult"))).Value.Value
                assert text.startswith("accepted"), text
                # One alarm's own Acknowledge, once the daemon has published that alarm.
                one = env.nid("alarms/bzt_high#Acknowledge")

                async def listed():
                    return (await _read(c, env.nid("alarms/bzt_high#state"))).StatusCode.is_good()

                assert await _poll(listed, 20.0)
                assert await _write(c, one, ua.Variant(True, ua.VariantType.Boolean)) == ua.StatusCodes.Good
                assert await _write(c, one, ua.Variant(1.0, ua.VariantType.Double)) == ua.StatusCodes.BadTypeMismatch
        finally:
            await c.disconnect()

    _run(main())


def test_opt_in_anonymous_viewers_and_no_security(env):
    """Turned on explicitly, anonymous logins read (as viewers) over the None policy too."""
    url = f"opc.tcp://127.0.0.1:{_free_port()}/kilnd"
    gw = Proc(
        [
            sys.executable,
            "-m",
            "kilnd.cli",
            "opcua",
            "--prefix",
            env.prefix,
            "--connect",
            env.zenoh,
            "--endpoint",
            url,
            "--state-dir",
            str(env.state),
            "--allow-anonymous",
            "--allow-no-security",
        ]
    )

    async def main():
        probe = Client(url, timeout=20)
        endpoints = await probe.connect_and_get_server_endpoints()
        assert ua.MessageSecurityMode.None_ in {ep.SecurityMode for ep in endpoints}
        assert ua.UserTokenType.Anonymous in {t.TokenType for ep in endpoints for t in ep.UserIdentityTokens}
        c = Client(url, timeout=20)  # no certificate, no user
        await c.connect()
        try:
            ns = await c.get_namespace_index(mapping.NAMESPACE_URI)
            t1 = ua.NodeId(f"{env.prefix}/thermal/slice/1/t1_hat", ns)

            async def has_value():
                return (await _read(c, t1)).StatusCode.is_good()

            assert await _poll(has_value, 30.0)
            sp = ua.NodeId(f"{env.prefix}/cmd/drive/speed", ns)
            assert await _write(c, sp, ua.Variant(2.0, ua.VariantType.Double)) == ua.StatusCodes.BadUserAccessDenied
        finally:
            await c.disconnect()

    try:
        assert wait_until(lambda: "serving" in gw.text() or gw.p.poll() is not None, 60.0)
        assert gw.p.poll() is None, gw.text()
        _run(main())
    finally:
        assert gw.stop() == 0, gw.text()
    assert "Traceback" not in gw.text()


def test_daemon_gone_commands_fail_and_values_go_stale(env):
    env.daemon.stop()

    async def main():
        c = await _connect(env, OPERATOR, OPERATOR_PW)
        try:

            async def gone():
                dv = await _read(c, env.nid("status/alive"))
                return dv.Value.Value is False

            assert await _poll(gone, 30.0)
            t1 = env.nid("thermal/slice/3/t1_hat")

            async def stale():
                return (await _read(c, t1)).StatusCode.value == ua.StatusCodes.UncertainLastUsableValue

            assert await _poll(stale, 30.0)
            assert math.isfinite((await _read(c, t1)).Value.Value)  # the last value is kept
            status = await _write(c, env.nid("cmd/drive/speed"), ua.Variant(2.0, ua.VariantType.Double))
            assert status in (ua.StatusCodes.BadCommunicationError, ua.StatusCodes.BadTimeout)
        finally:
            await c.disconnect()

    _run(main())


# --------------------------------------------------------------------------------------------
def test_gateway_refuses_to_start_without_users(tmp_path):
    r = _kilnd(
        "--state-dir",
        str(tmp_path / "state"),
        "--endpoint",
        f"opc.tcp://127.0.0.1:{_free_port()}/kilnd",
        "--connect",
        f"tcp/127.0.0.1:{_free_port()}",
    )
    assert r.returncode == 2, r.stderr
    assert "no users" in r.stderr and "--add-user" in r.stderr and "Traceback" not in r.stderr
    r = _kilnd("--state-dir", str(tmp_path / "state"), "--add-user", "bob", stdin="short\n")
    assert r.returncode == 2 and "at least 8" in r.stderr


def test_naming_and_status_rules():
    assert mapping.browse_path("thermal/slice/3/t1_hat") == [
        ("thermal", "Thermal"),
        ("thermal/slice/3", "Slice03"),
        ("thermal/slice/3/t1_hat", "T1_hat"),
    ]
    assert [n for _, n in mapping.browse_path("pyrometer/2/temperature")] == [
        "Pyrometers",
        "Pyrometer02",
        "Temperature",
    ]
    assert [n for _, n in mapping.browse_path("drive/kiln_torque_hat")] == ["Drive", "KilnTorque_hat"]
    assert [n for _, n in mapping.browse_path("sim/thermal/slice/10/q")] == ["Simulation", "Thermal", "Slice10", "Q"]
    assert mapping.split_key("kiln/lab/drive/speed", None) == ("kiln/lab", "drive/speed")
    assert mapping.split_key("kiln/lab/sim/drive/speed", None) == ("kiln/lab", "sim/drive/speed")
    assert mapping.split_key("other/drive/speed", "kiln/lab") is None
    assert mapping.quality_status("good") == ua.StatusCodes.Good
    assert mapping.quality_status("uncertain") == ua.StatusCodes.UncertainSensorNotAccurate
    assert mapping.quality_status("bad") == ua.StatusCodes.BadSensorFailure
    assert mapping.quality_status("excellent") == ua.StatusCodes.Bad
    assert mapping.eu_information("rpm").UnitId == 5059638  # UNECE M46, as OPC 10000-8 derives it
    assert mapping.eu_information("SLPM").UnitId == -1
    rejected = CommandOutcome(answered=True, accepted=False, reason="speed_rpm: 7.0 out of bounds 0 .. 5.0 rpm")
    assert status_of(rejected, 2.0)[0] == ua.StatusCodes.BadOutOfRange
    assert (
        status_of(CommandOutcome(answered=True, accepted=False, reason="rate-limited"), 2.0)[0]
        == ua.StatusCodes.BadTooManyOperations
    )
    assert status_of(CommandOutcome(answered=False, timed_out=True), 2.0)[0] == ua.StatusCodes.BadTimeout
    assert status_of(CommandOutcome(answered=False), 2.0)[0] == ua.StatusCodes.BadCommunicationError
