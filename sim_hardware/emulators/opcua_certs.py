"""Throwaway OPC UA application certificates for the bench and the tests: self-signed RSA 2048,
the ApplicationUri as SubjectAltName URI, the host names as DNS/IP names (what asyncua and a
plant's server check). A real client's certificate is made the same way (docs/scanner.md).
"""

from __future__ import annotations

import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import serialization

from kilnd.apps.opcua.security import application_certificate as make_app_certificate

__all__ = ["application_certificate", "make_application_certificate"]


def application_certificate(
    name: str, application_uri: str, hostnames: tuple[str, ...] = ("localhost", "127.0.0.1"), days: int = 30
) -> tuple[x509.Certificate, bytes]:
    """A certificate (for a client and a server) and its private key as PEM: the gateway's
    generator (kilnd.apps.opcua.security), with the bench's defaults."""
    return make_app_certificate(name, application_uri, hostnames, days)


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
