"""The gateway's application certificate, the client trust list and the security policies.

Layout of the PKI directory (``<state dir>/pki`` by default), as OPC UA tools expect it::

    own/cert.der            the gateway's application instance certificate (DER)
    own/private/key.pem     its private key (PEM, mode 0600)
    trusted/                client certificates (DER or PEM) allowed to connect
    rejected/               certificates of clients that were refused, for an administrator
                            to inspect and move to trusted/ (no restart needed)
    crl/                    certificate revocation lists (optional)

The certificate is self-signed, valid five years, with the ApplicationUri as its
SubjectAltName URI (``urn:<hostname>:kilnd:opcua`` unless given) and the host names and
addresses clients use as DNS/IP SubjectAltNames; the server's ApplicationUri is read back from
the certificate, so the two always agree.
"""

from __future__ import annotations

import hashlib
import ipaddress
import logging
import os
import re
import socket
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import cert_gen
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from kilnd.config.opcua_policies import DEFAULT_POLICIES, POLICY_NAMES

__all__ = [
    "POLICIES",
    "DEFAULT_POLICIES",
    "SecurityError",
    "Pki",
    "make_certificate",
    "load_own_certificate",
    "thumbprint",
    "ClientTrust",
    "default_application_uri",
]

log = logging.getLogger(__name__)

# Only SignAndEncrypt (kilnd.config.opcua_policies, shared with the shell scanner's client).
POLICIES = {name: getattr(ua.SecurityPolicyType, f"{opc}_SignAndEncrypt") for name, opc in POLICY_NAMES.items()}
CERT_DAYS = 5 * 365 + 1


class SecurityError(Exception):
    """The certificate or key cannot be used; the message says why and what to do."""


@dataclass(frozen=True)
class Pki:
    root: Path
    cert: Path
    key: Path

    @classmethod
    def at(cls, root: Path, cert: Path | None = None, key: Path | None = None) -> Pki:
        return cls(root, cert or root / "own" / "cert.der", key or root / "own" / "private" / "key.pem")

    @property
    def trusted(self) -> Path:
        return self.root / "trusted"

    @property
    def rejected(self) -> Path:
        return self.root / "rejected"

    @property
    def crl(self) -> Path:
        return self.root / "crl"

    def make_dirs(self) -> None:
        for d in (self.trusted, self.rejected, self.crl, self.cert.parent):
            d.mkdir(parents=True, exist_ok=True)
        self.key.parent.mkdir(parents=True, exist_ok=True, mode=0o700)


def default_application_uri() -> str:
    return f"urn:{socket.gethostname()}:kilnd:opcua"


def thumbprint(cert: x509.Certificate) -> str:
    """The SHA-1 thumbprint OPC UA tools show, as hex."""
    return hashlib.sha1(cert.public_bytes(serialization.Encoding.DER)).hexdigest()


def application_certificate(
    name: str, application_uri: str, hostnames: list[str] | tuple[str, ...], days: int
) -> tuple[x509.Certificate, bytes]:
    """A self-signed RSA 2048 application certificate for a client and a server (the
    ApplicationUri as SubjectAltName URI, the host names as DNS/IP names: what asyncua and a
    plant's server check) and its private key as PEM."""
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
        extended=[ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
        days=days,
    )
    return cert, cert_gen.dump_private_key_as_pem(key)


def make_certificate(pki: Pki, application_uri: str, hostnames: list[str]) -> x509.Certificate:
    """Create the self-signed application certificate and its key; never overwrites either."""
    for p in (pki.cert, pki.key):
        if p.exists():
            raise SecurityError(f"{p} exists already; remove both the certificate and the key to make new ones")
    pki.make_dirs()
    cert, key = application_certificate("kilnd OPC UA gateway", application_uri, hostnames, CERT_DAYS)
    fd = os.open(pki.key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    pki.cert.write_bytes(cert.public_bytes(serialization.Encoding.DER))
    return cert


def _application_uri(cert: x509.Certificate) -> str | None:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return None
    uris = san.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else None


def _read_cert(path: Path) -> x509.Certificate:
    data = path.read_bytes()
    if data.lstrip().startswith(b"-----BEGIN"):
        return x509.load_pem_x509_certificate(data)
    return x509.load_der_x509_certificate(data)


def load_own_certificate(pki: Pki) -> tuple[x509.Certificate, str]:
    """The gateway's certificate and its ApplicationUri, checked against the key."""
    missing = [p for p in (pki.cert, pki.key) if not p.exists()]
    if missing:
        raise SecurityError(f"{missing[0]}: missing (create the certificate and key with: kilnd opcua --make-cert)")
    try:
        cert = _read_cert(pki.cert)
    except (OSError, ValueError) as exc:
        raise SecurityError(f"{pki.cert}: not a readable certificate: {exc}") from None
    try:
        data = pki.key.read_bytes()
        key = (
            serialization.load_pem_private_key(data, password=None)
            if data.lstrip().startswith(b"-----BEGIN")
            else serialization.load_der_private_key(data, password=None)
        )
    except (OSError, ValueError, TypeError) as exc:
        raise SecurityError(f"{pki.key}: not a readable unencrypted private key: {exc}") from None
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(serialization.Encoding.DER, pub) != cert.public_key().public_bytes(
        serialization.Encoding.DER, pub
    ):
        raise SecurityError(f"{pki.key} is not the key of {pki.cert}")
    uri = _application_uri(cert)
    if not uri:
        raise SecurityError(f"{pki.cert} has no ApplicationUri (a SubjectAltName URI); OPC UA clients refuse it")
    now = datetime.now(UTC)
    if cert.not_valid_after_utc < now:
        log.error(
            "the gateway's certificate %s expired on %s: clients will refuse it; move it and "
            "its key away and run kilnd opcua --make-cert",
            pki.cert,
            cert.not_valid_after_utc,
        )
    elif (cert.not_valid_after_utc - now).days < 30:
        log.warning("the gateway's certificate %s expires on %s", pki.cert, cert.not_valid_after_utc)
    return cert, uri


_UNSAFE = re.compile(r"[^A-Za-z0-9._ -]+")


class ClientTrust:
    """The client trust list: validates a client's certificate at CreateSession (time range,
    ApplicationUri, key usage, trusted, not revoked), files untrusted ones under rejected/, and
    answers whether a secure channel's certificate is trusted (for the user manager)."""

    def __init__(self, pki: Pki) -> None:
        self.pki = pki
        self._fresh()

    def _fresh(self) -> None:
        self.store = TrustStore([self.pki.trusted], [self.pki.crl])
        self._validator = CertificateValidator(
            CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT, self.store
        )

    async def load(self) -> None:
        """(Re)read trusted/ and crl/; an administrator may move certificates in at any time."""
        try:
            await self.store.load()
        except ValueError:  # no trusted certificate at all: an empty store trusts nobody
            self._fresh()
            await self.store.load_crl()
        except OSError as exc:
            log.error("cannot read the trust list %s: %s", self.pki.trusted, exc)
            self._fresh()

    async def validate(self, cert: x509.Certificate, app: ua.ApplicationDescription) -> None:
        """asyncua's certificate_validator hook; raises ServiceError to refuse."""
        await self.load()
        try:
            await self._validator.validate(cert, app)
        except ServiceError as exc:
            name = ua.StatusCode(exc.code).name
            if exc.code == ua.StatusCodes.BadCertificateUntrusted:
                where = self._file_rejected(cert)
                log.warning(
                    "client %r refused: its certificate (thumbprint %s) is not trusted; to trust it, move %s to %s/",
                    app.ApplicationUri,
                    thumbprint(cert),
                    where,
                    self.pki.trusted,
                )
            else:
                log.warning("client %r refused: certificate check failed with %s", app.ApplicationUri, name)
            raise

    def _file_rejected(self, cert: x509.Certificate) -> Path:
        cn = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
        label = _UNSAFE.sub("_", str(cn[0].value))[:60] if cn else "client"
        path = self.pki.rejected / f"{label} [{thumbprint(cert)}].der"
        try:
            self.pki.rejected.mkdir(parents=True, exist_ok=True)
            path.write_bytes(cert.public_bytes(serialization.Encoding.DER))
        except OSError as exc:
            log.error("cannot file the rejected certificate under %s: %s", self.pki.rejected, exc)
        return path

    def channel_trusted(self, der: bytes) -> bool:
        try:
            cert = x509.load_der_x509_certificate(bytes(der))
        except ValueError:
            return False
        return self.store.is_trusted(cert) and not self.store.is_revoked(cert)
