"""The shell scanner's OPC UA client with security: the config's settings and their mistakes
(unit), and the real asyncua client against the scanner emulator on loopback with Basic256Sha256
SignAndEncrypt and a user (integration): it reads revolutions; a rejected login, a client the
server does not trust, a policy the server does not offer and a pinned certificate the server
does not have each make the profile BAD with that reason in the device's health, while reads
keep returning at once and the driver retries with its backoff."""

from __future__ import annotations

import time
import tomllib
import typing
from pathlib import Path

import pytest
from conftest import wait_until

from drivers.hardware import DeviceHardware
from drivers.registry import driver_class
from kilnd.config import ConfigError, load_config, parse_config
from kilnd.config.examples import example_path
from kilnd.config.opcua_policies import POLICY_NAMES, PolicyName
from kilnd.config.scanner import ScannerOpcua, describe, scanner_points
from kilnd.io.image import IOImage
from kilnd.signals.quality import Quality
from sim_hardware.bench import Bench, free_port, isolated_bench_config
from sim_hardware.emulators.opcua_certs import make_application_certificate
from sim_hardware.emulators.scanner_opcua import EmulatorSecurity, ScannerOpcuaEmulator
from sim_hardware.scanner_source import StandInScanner

GOOD, BAD = int(Quality.GOOD), int(Quality.BAD)
PASSWORD = "kiln-scanner-pw"


def _errors(device: dict, backend: str = "sim") -> list[str]:
    data = tomllib.loads(example_path("lab-kiln").read_text())
    data["devices"]["scanner"] = {"model": "scanner-opcua", "endpoint": "opc.tcp://h:4840", **device}
    data["backend"] = {"kind": backend}
    with pytest.raises(ConfigError) as e:
        parse_config(data)
    return e.value.errors


# -- config (unit) ---------------------------------------------------------------------------
def test_the_policy_names_are_one_table():
    assert typing.get_args(PolicyName) == tuple(POLICY_NAMES)


@pytest.mark.parametrize(
    "device, want",
    [
        (
            {"security_policy": "basic256sha256"},
            "devices.scanner: security_policy 'basic256sha256' needs 'certificate' and 'private_key': the client's "
            "application certificate and its private key (PEM or DER files)",
        ),
        (
            {"security_policy": "aes256sha256rsapss", "certificate": "c.der"},
            "devices.scanner: security_policy 'aes256sha256rsapss' needs 'private_key': the client's application "
            "certificate and its private key (PEM or DER files)",
        ),
        ({"certificate": "c.der", "private_key": "c.key"}, "'certificate' is for a secured connection"),
        ({"security_policy": "basic128rsa15"}, "devices.scanner.security_policy"),
        ({"username": "kiln"}, "'username' needs 'password_file'"),
        ({"password_file": "pw"}, "'password_file' needs 'username'"),
        ({"username": "kiln", "password": "x"}, "'password' is never in the config"),
    ],
)
def test_security_mistakes_are_one_clear_line(device, want):
    errors = _errors(device)
    assert len(errors) == 2 and want in errors[0], errors  # the line and the "checked once fixed" note


def test_files_that_do_not_exist_are_named_on_the_hardware_backend(tmp_path):
    cert = tmp_path / "client.der"
    cert.write_bytes(b"x")
    device = {
        "transport": "opcua",
        "security_policy": "basic256sha256",
        "certificate": str(cert),
        "private_key": str(tmp_path / "client.key"),
        "username": "kiln",
        "password_file": str(tmp_path),
    }
    errors = _errors(device, backend="hardware")
    assert f"devices.scanner.private_key: {tmp_path / 'client.key'}: no such file" in errors
    assert f"devices.scanner.password_file: {tmp_path}: not a file" in errors
    assert not any("certificate" in e and "client.der" in e for e in errors)


def test_relative_paths_are_relative_to_the_config_file_and_check_config_says_how_it_connects(tmp_path):
    (tmp_path / "pki").mkdir()
    path = tmp_path / "kiln.toml"
    path.write_text(f"""extends = "{example_path("lab-kiln")}"
[devices.scanner]
model = "scanner-opcua"
endpoint = "opc.tcp://10.0.0.5:4840"
security_policy = "basic256sha256"
certificate = "pki/client.der"
private_key = "pki/client.key"
username = "kiln"
password_file = "/etc/kilnd/scanner.pw"
""")
    dev = load_config(path).devices["scanner"]
    assert isinstance(dev, ScannerOpcua)
    assert dev.certificate == tmp_path / "pki" / "client.der" and dev.password_file == Path("/etc/kilnd/scanner.pw")
    line = describe("scanner", dev)
    assert "security basic256sha256 SignAndEncrypt, the server's certificate as offered, user kiln" in line
    plain = ScannerOpcua.model_validate({"model": "scanner-opcua", "endpoint": "opc.tcp://h:1"})
    assert "security none (unsigned, unencrypted), anonymous" in describe("scanner", plain)


# -- the real client against a secured emulator (integration) --------------------------------
@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("pki")
    server, server_key = make_application_certificate(d, "server", "urn:kilnd:test:scanner-server")
    client, client_key = make_application_certificate(d, "client", "urn:kilnd:test:scanner-client", pem=True)
    other, _ = make_application_certificate(d, "other", "urn:kilnd:test:other")
    (d / "password").write_text(PASSWORD + "\n")
    (d / "wrong").write_text("not-the-password\n")
    return {
        "dir": d,
        "server": server,
        "server_key": server_key,
        "client": client,
        "client_key": client_key,
        "other": other,
    }


class Rig:
    def __init__(self, emu: ScannerOpcuaEmulator, **settings) -> None:
        self.emu = emu
        self.dev = ScannerOpcua.model_validate(
            {"model": "scanner-opcua", "transport": "opcua", "endpoint": emu.endpoint, "timeout_s": 0.5, **settings}
        )
        pts = scanner_points({"scanner": self.dev})
        self.hw = DeviceHardware(
            "thermal", pts, [], lambda n, i, o: driver_class("opcua")(n, self.dev, i, o), lambda n: (0.2, 0.4)
        )
        self.image = IOImage(pts, [])
        self.read_s: list[float] = []

    def read(self) -> int:
        t0 = time.monotonic()
        self.hw.read(t0, 0.05, self.image)
        self.read_s.append(time.monotonic() - t0)
        return int(self.image.quality[0])

    def health(self) -> str:
        return self.hw.health()["scanner"]


@pytest.fixture(scope="module")
def secured_scanner(pki):
    """A scanner server that offers only Basic256Sha256 SignAndEncrypt, trusts the client's
    certificate and has one user (one for the module: its address space takes a second)."""
    sec = EmulatorSecurity(
        "basic256sha256",
        pki["server"],
        pki["server_key"],
        trusted=(_der(pki["client"]),),
        users={"kiln": PASSWORD},
    )
    emu = ScannerOpcuaEmulator(StandInScanner(n_points=200, lap_s=0.2), port=free_port(), path="scanner", security=sec)
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def secured(secured_scanner, pki):
    rigs: list[Rig] = []

    def rig(**settings) -> Rig:
        r = Rig(secured_scanner, **settings)
        rigs.append(r)
        r.hw.open()
        return r

    yield rig, pki
    for r in rigs:
        r.hw.close()


def _der(pem_path: Path) -> bytes:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    return x509.load_pem_x509_certificate(pem_path.read_bytes()).public_bytes(serialization.Encoding.DER)


def _client(pki, password: str = "password", **more) -> dict:
    return {
        "security_policy": "basic256sha256",
        "certificate": str(pki["client"]),
        "private_key": str(pki["client_key"]),
        "username": "kiln",
        "password_file": str(pki["dir"] / password),
        **more,
    }


@pytest.mark.slow
def test_the_driver_reads_a_secured_scanner_and_a_fixed_password_is_picked_up_on_retry(secured, tmp_path):
    rig, pki = secured
    pw = tmp_path / "pw"
    pw.write_text("wrong\n")
    r = rig(**{**_client(pki), "password_file": str(pw)})
    assert "login rejected: the server refused user 'kiln' (BadUserAccessDenied)" in r.health()
    for _ in range(20):  # the loop goes on: BAD at once, the driver retries in the background
        assert r.read() == BAD
        time.sleep(0.02)
    assert max(r.read_s) < 0.05
    assert r.hw.slots["scanner"].failures >= 1 and "reconnect failed" in r.health()
    pw.write_text(PASSWORD + "\n")  # the password is read at each connect
    assert wait_until(lambda: r.read() == GOOD, 5.0, poll=0.02), r.health()
    assert r.health() == "ok" and r.image.value[0] >= 1


def test_a_client_certificate_the_server_does_not_trust_is_a_failed_handshake(secured):
    rig, pki = secured
    other = _client(pki, certificate=str(pki["other"]), private_key=str(pki["other"].with_suffix(".key")))
    r = rig(**other)
    assert r.read() == BAD
    assert "security handshake failed (BadSecurityChecksFailed)" in r.health()
    assert "trust list" in r.health()


def test_a_none_client_against_a_signandencrypt_only_server_is_told_what_it_offers(secured):
    rig, _ = secured
    r = rig()
    assert r.read() == BAD
    assert (
        "the server offers no None endpoint, only basic256sha256 SignAndEncrypt: set security_policy to one of them"
        in r.health()
    )


def test_a_policy_the_server_does_not_offer_and_a_wrong_pin_are_clear(secured):
    rig, pki = secured
    r = rig(**_client(pki, security_policy="aes256sha256rsapss"))
    assert "no aes256sha256rsapss SignAndEncrypt endpoint, only basic256sha256 SignAndEncrypt" in r.health()
    r = rig(**_client(pki, server_certificate=str(pki["other"])))
    assert "is not the pinned server_certificate" in r.health() and r.read() == BAD
    r = rig(**_client(pki, server_certificate=str(pki["server"])))
    assert wait_until(lambda: r.read() == GOOD, 5.0, poll=0.02), r.health()


@pytest.mark.integration
@pytest.mark.slow
def test_the_bench_serves_the_scanner_with_the_devices_security(tmp_path, key_prefix, pki):
    base = isolated_bench_config(tmp_path, key_prefix, free_port(), base=example_path("scanner-bench"))
    (tmp_path / "secrets").mkdir()
    (tmp_path / "secrets" / "pw").write_text(PASSWORD + "\n")
    path = tmp_path / "secured.toml"
    path.write_text(f"""extends = "{base}"
[devices.scanner]
security_policy = "basic256sha256"
certificate = "{pki["client"]}"
private_key = "{pki["client_key"]}"
username = "kiln"
password_file = "secrets/pw"
""")
    cfg = load_config(path)
    bench = Bench(cfg)
    bench.scanner.set_lap(0.3)
    bench.start("scanner")
    try:
        dev = cfg.devices["scanner"]
        assert isinstance(dev, ScannerOpcua)
        pts = [p for p in scanner_points(cfg.devices) if p.device == "scanner"]
        hw = DeviceHardware(
            "thermal", pts, [], lambda n, i, o: driver_class("opcua")(n, dev, i, o), lambda n: (0.2, 1.0)
        )
        image = IOImage(pts, [])
        hw.open()
        try:
            assert hw.health()["scanner"] == "ok"
            assert wait_until(lambda: hw.read(time.monotonic(), 0.1, image) or image.quality[0] == GOOD, 10.0, 0.05)
        finally:
            hw.close()
        # a client that does not secure its connection finds no endpoint
        plain = dev.model_copy(
            update={"security_policy": "none", "certificate": None, "private_key": None, "username": None}
        )
        drv = driver_class("opcua")("scanner", plain, pts, [])
        with pytest.raises(Exception, match="offers no None endpoint"):
            drv.open()
    finally:
        bench.stop()
