"""Throwaway OPC UA application certificates for the bench and the tests: self-signed RSA 2048,
the ApplicationUri as SubjectAltName URI, the host names as DNS/IP names (what asyncua and a
plant's server check). A real client's certificate is made the same way (docs/scanner.md).
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

from asyncua.crypto import cert_gen
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

__all__ = ["application_certificate", "make_application_certificate"]


def application_certificate(
    name: str, application_uri: str, hostnames: tuple[str, ...] = ("localhost", "127.0.0.1"), days: int = 30
) -> tuple[x509.Certificate, bytes]:
    """A certificate (for a client and a server) and its private key as PEM."""
    sans: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    for h in hostnames:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    key = cert_gen.generate_private_key()
    cert = cert_gen.generate_self_signed_app_certificate(
        key,
        name,
        {"organizationName": "kilnd"},
        sans,
        extended=[ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH],
        days=days,
    )
    return cert, cert_gen.dump_private_key_as_pem(key)


def make_application_certificate(
    directory: Path,
    name: str,
    application_uri: str,
    hostnames: tuple[str, ...] = ("localhost", "127.0.0.1"),
    days: int = 30,
    pem: bool = False,
) -> tuple[Path, Path]:
    """``directory/name.der`` (or ``.pem``) and ``directory/name.key`` (PEM, mode 0600); both
    replaced if they exist."""
    directory.mkdir(parents=True, exist_ok=True)
    cert, key = application_certificate(name, application_uri, hostnames, days)
    cert_path = directory / f"{name}.{'pem' if pem else 'der'}"
    key_path = directory / f"{name}.key"
    key_path.unlink(missing_ok=True)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM if pem else serialization.Encoding.DER))
    return cert_path, key_path
