"""The scanner client's security: what it presents (its application certificate and key, the
server certificate it pins, the user's password: read and checked before the connection, so a
mistake in them is one clear line, not a failed handshake to guess at), the secured connect,
and why a connect failed in the terms of the device's settings.

Files are PEM or DER whatever their names (asyncua would go by the extension); the key must be
unencrypted (a password for it would need another file, the same as the key). The client's
ApplicationUri is the certificate's SubjectAltName URI: servers refuse a client whose
description and certificate disagree.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from asyncua import Client, ua
from asyncua.crypto import security_policies, uacrypto
from asyncua.crypto.uacrypto import CertProperties
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from kilnd.config.opcua_policies import POLICY_NAMES
from kilnd.config.scanner import ScannerOpcua

__all__ = ["CredentialError", "Credentials", "describe_connect_failure", "load_credentials", "secure_connect"]


_SIGN_AND_ENCRYPT = ua.MessageSecurityMode.SignAndEncrypt
_POLICY_CLASSES = {n: getattr(security_policies, f"SecurityPolicy{opc}") for n, opc in POLICY_NAMES.items()}
_LOGIN_REJECTED = {
    ua.StatusCodes.BadUserAccessDenied,
    ua.StatusCodes.BadIdentityTokenInvalid,
    ua.StatusCodes.BadIdentityTokenRejected,
}
_SECURITY_REJECTED = {
    ua.StatusCodes.BadSecurityChecksFailed,
    ua.StatusCodes.BadSecurityPolicyRejected,
    ua.StatusCodes.BadSecurityModeRejected,
    ua.StatusCodes.BadCertificateUntrusted,
    ua.StatusCodes.BadCertificateInvalid,
    ua.StatusCodes.BadCertificateUriInvalid,
    ua.StatusCodes.BadCertificateTimeInvalid,
    ua.StatusCodes.BadCertificateRevoked,
    ua.StatusCodes.BadCertificateUseNotAllowed,
    ua.StatusCodes.BadNoValidCertificates,
}


class CredentialError(Exception):
    """A certificate, key or password file that cannot be used; the message says which and why."""


@dataclass(frozen=True)
class Credentials:
    policy: type[security_policies.SecurityPolicy] | None  # None: the None policy
    certificate: CertProperties | None
    private_key: CertProperties | None
    server_der: bytes | None  # the pinned server certificate, DER
    application_uri: str | None
    username: str | None
    password: str | None


def _pem(data: bytes) -> bool:
    return data.lstrip().startswith(b"-----BEGIN")


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CredentialError(f"{what} {path}: {exc.strerror or exc}") from None


def _certificate(path: Path, what: str) -> tuple[x509.Certificate, CertProperties]:
    data = _read(path, what)
    try:
        cert = x509.load_pem_x509_certificate(data) if _pem(data) else x509.load_der_x509_certificate(data)
    except ValueError:
        raise CredentialError(f"{what} {path}: not a certificate (PEM or DER)") from None
    return cert, CertProperties(data, extension="pem" if _pem(data) else "der")


def _public(obj) -> bytes:
    return obj.public_key().public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)


def load_credentials(s: ScannerOpcua) -> Credentials:
    """Read and check the device's security files (in the client's thread, never the loop's)."""
    policy = cert = key = server = None
    uri = None
    if s.security_policy != "none":
        assert s.certificate is not None and s.private_key is not None  # validated
        policy = _POLICY_CLASSES[s.security_policy]
        own, cert = _certificate(s.certificate, "certificate")
        data = _read(s.private_key, "private_key")
        try:
            load = serialization.load_pem_private_key if _pem(data) else serialization.load_der_private_key
            pk = load(data, password=None)
        except (ValueError, TypeError):
            raise CredentialError(f"private_key {s.private_key}: not an unencrypted private key (PEM or DER)") from None
        if _public(pk) != _public(own):
            raise CredentialError(f"private_key {s.private_key} is not the key of {s.certificate}")
        key = CertProperties(data, extension="pem" if _pem(data) else "der")
        if own.not_valid_after_utc < datetime.now(UTC):
            raise CredentialError(f"certificate {s.certificate} expired on {own.not_valid_after_utc:%Y-%m-%d}")
        try:
            san = own.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
            uris = san.get_values_for_type(x509.UniformResourceIdentifier)
        except x509.ExtensionNotFound:
            uris = []
        if not uris:
            raise CredentialError(
                f"certificate {s.certificate} has no ApplicationUri (a SubjectAltName URI); OPC UA servers refuse it"
            )
        uri = uris[0]
        if s.server_certificate is not None:
            server = _certificate(s.server_certificate, "server_certificate")[0].public_bytes(
                serialization.Encoding.DER
            )
    password = None
    if s.password_file is not None:
        lines = _read(s.password_file, "password_file").decode("utf-8", "replace").splitlines()
        password = lines[0] if lines else ""
        if not password:
            raise CredentialError(f"password_file {s.password_file}: empty (its first line is the password)")
    return Credentials(policy, cert, key, server, uri, s.username, password)


class _NoEndpoint(Exception):
    """The server has no endpoint with the configured policy; ``offered`` says what it has."""

    def __init__(self, offered: list[str]) -> None:
        super().__init__(", ".join(offered) or "nothing")
        self.offered = offered


class _PinMismatch(Exception):
    def __init__(self, thumbprint: str) -> None:
        super().__init__(thumbprint)
        self.thumbprint = thumbprint


def _offered(endpoints: list[ua.EndpointDescription]) -> list[str]:
    names = {pol.URI: name for name, pol in _POLICY_CLASSES.items()}
    names[security_policies.SecurityPolicyNone.URI] = "none"
    out = []
    for ep in endpoints:
        name = names.get(ep.SecurityPolicyUri, ep.SecurityPolicyUri.rpartition("#")[2])
        mode = ep.SecurityMode.name if ep.SecurityMode != ua.MessageSecurityMode.None_ else ""
        out.append(f"{name} {mode}".strip())
    return list(dict.fromkeys(out))


async def secure_connect(client: Client, c: Credentials) -> None:
    """Connect with the device's policy and login. A secured connect asks the server for its
    endpoints first (over the None policy, which GetEndpoints always allows): the endpoint's
    certificate is the one to encrypt for, and a pinned certificate that differs is told
    plainly (encrypting for the wrong one leaves the server unable to answer at all)."""
    if c.policy is not None:
        assert c.certificate is not None and c.private_key is not None and c.application_uri is not None
        endpoints = await client.connect_and_get_server_endpoints()
        try:
            ep = Client.find_endpoint(endpoints, _SIGN_AND_ENCRYPT, c.policy.URI)
        except ua.UaError:
            raise _NoEndpoint(_offered(endpoints)) from None
        offered = uacrypto.der_from_x509(uacrypto.x509_from_der(ep.ServerCertificate))
        if c.server_der is not None and offered != c.server_der:
            raise _PinMismatch(hashlib.sha1(offered).hexdigest())
        client.application_uri = c.application_uri
        await client.set_security(
            c.policy, c.certificate, c.private_key, server_certificate=offered, mode=_SIGN_AND_ENCRYPT
        )
    if c.username is not None and c.password is not None:
        client.set_user(c.username)
        client.set_password(c.password)
    try:
        await client.connect()
    except ua.UaError as exc:
        if c.policy is not None or "No matching endpoints" not in str(exc):
            raise
        client.disconnect_socket()
        raise _NoEndpoint(_offered(await client.connect_and_get_server_endpoints())) from None


def describe_connect_failure(exc: BaseException, s: ScannerOpcua, other: Callable[[BaseException], str]) -> str:
    """Why a connect failed, in the terms of the device's settings: the security handshake and
    the login are told apart from a server that is not there."""
    if isinstance(exc, CredentialError):
        return str(exc)
    policy = "None" if s.security_policy == "none" else f"{s.security_policy} SignAndEncrypt"
    if isinstance(exc, ua.UaStatusCodeError):
        code = exc.code
        name = ua.StatusCode(code).name
        if code in _LOGIN_REJECTED:
            who = f"user '{s.username}'" if s.username else "an anonymous login"
            return f"login rejected: the server refused {who} ({name})"
        if code in _SECURITY_REJECTED:
            return (
                f"security handshake failed ({name}): the server refused the {policy} channel or this client's "
                "certificate (is it in the server's trust list?)"
            )
    if isinstance(exc, _NoEndpoint):
        return f"the server offers no {policy} endpoint, only {exc}: set security_policy to one of them"
    if isinstance(exc, _PinMismatch):
        return (
            f"the server's certificate (SHA-1 thumbprint {exc.thumbprint}) is not the pinned "
            f"server_certificate {s.server_certificate}"
        )
    return other(exc)
