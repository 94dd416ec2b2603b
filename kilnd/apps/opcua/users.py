"""Gateway users: a text file of salted password hashes with a role each, and asyncua's hook.

The file, one user per line (``#`` starts a comment)::

    # name:role:scrypt$<log2 N>$<r>$<p>$<salt, base64>$<hash, base64>
    alice:operator:scrypt$14$8$1$Yk3...$9fQ...
    dcs:viewer:scrypt$14$8$1$Q0x...$u7A...

Names are 1-64 characters of ``A-Z a-z 0-9 . _ @ -``. Roles: ``operator`` (reads everything;
may write the drive speed setpoint and mode and acknowledge alarms) and ``viewer`` (reads,
browses and subscribes; every write is refused with BadUserAccessDenied). Hashes are scrypt
(RFC 7914, N = 2^14, r = 8, p = 1, 16-byte salt, 32-byte key): ``kilnd opcua --add-user NAME``
writes them; deleting a line removes a user. The gateway re-reads the file when it changes, so
a new user or password needs no restart.

:class:`GatewayUserManager` is what asyncua calls at ActivateSession. It also refuses a session
whose secure channel's client certificate is not in the trust list: asyncua validates the
certificate a client names in CreateSession, but does not check that it is the one the channel
was opened with, so the channel's own certificate is checked here.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import logging
import os
import re
import secrets
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from asyncua.crypto.permission_rules import User, UserRole

__all__ = [
    "ROLES",
    "UsersError",
    "UserRecord",
    "GatewayUser",
    "hash_password",
    "verify_password",
    "parse_users",
    "read_users",
    "add_user",
    "UserDirectory",
    "GatewayUserManager",
    "read_new_password",
]

log = logging.getLogger(__name__)

ROLES = ("operator", "viewer")
WRITERS = frozenset({"operator"})
MIN_PASSWORD = 8
_NAME = re.compile(r"^[A-Za-z0-9._@-]{1,64}$")
_LOG2_N, _R, _P, _SALT, _DKLEN = 14, 8, 1, 16, 32


class UsersError(Exception):
    """A users file or a user name/password that cannot be used; the message says why."""


@dataclass(frozen=True)
class UserRecord:
    name: str
    role: str
    hash: str


@dataclass
class GatewayUser(User):
    """asyncua's User (role User: reads, writes and calls pass asyncua's own ruleset; never Admin,
    which would bypass the nodes' access levels) with the gateway's role."""

    kilnd_role: str = "viewer"

    @property
    def may_write(self) -> bool:
        return self.kilnd_role in WRITERS


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode("ascii")


def hash_password(password: str, salt: bytes | None = None) -> str:
    salt = secrets.token_bytes(_SALT) if salt is None else salt
    key = hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=1 << _LOG2_N, r=_R, p=_P, maxmem=128 * 1024 * 1024, dklen=_DKLEN
    )
    return f"scrypt${_LOG2_N}${_R}${_P}${_b64(salt)}${_b64(key)}"


def _parse_hash(text: str) -> tuple[int, int, int, bytes, bytes]:
    parts = text.split("$")
    if len(parts) != 6 or parts[0] != "scrypt":
        raise ValueError("not a scrypt$<log2 N>$<r>$<p>$<salt>$<hash> entry")
    log2n, r, p = (int(x) for x in parts[1:4])
    if not (1 <= log2n <= 20 and 1 <= r <= 32 and 1 <= p <= 16):
        raise ValueError("scrypt parameters out of range")
    return log2n, r, p, base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)


def verify_password(password: str, stored: str) -> bool:
    try:
        log2n, r, p, salt, want = _parse_hash(stored)
    except ValueError:
        return False
    got = hashlib.scrypt(
        password.encode("utf-8"), salt=salt, n=1 << log2n, r=r, p=p, maxmem=256 * 1024 * 1024, dklen=len(want)
    )
    return hmac.compare_digest(got, want)


def parse_users(text: str, source: str = "<users>") -> dict[str, UserRecord]:
    users: dict[str, UserRecord] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) != 3:
            raise UsersError(f"{source}:{n}: expected name:role:hash")
        name, role, stored = parts
        if not _NAME.match(name):
            raise UsersError(f"{source}:{n}: user name {name!r} must be 1-64 of A-Z a-z 0-9 . _ @ -")
        if role not in ROLES:
            raise UsersError(f"{source}:{n}: role {role!r} must be one of {', '.join(ROLES)}")
        try:
            _parse_hash(stored)
        except ValueError as exc:
            raise UsersError(f"{source}:{n}: password hash: {exc}") from None
        if name in users:
            raise UsersError(f"{source}:{n}: user {name!r} appears twice")
        users[name] = UserRecord(name, role, stored)
    return users


def read_users(path: Path) -> dict[str, UserRecord]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsersError(f"{path}: no such users file (create it with: kilnd opcua --add-user NAME)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsersError(f"{path}: cannot read: {exc}") from None
    return parse_users(text, str(path))


def add_user(path: Path, name: str, role: str, password: str) -> bool:
    """Add ``name`` (or replace its role and password) in the users file; True if it was new.
    The file is replaced atomically and kept private (mode 0600)."""
    if not _NAME.match(name):
        raise UsersError(f"user name {name!r} must be 1-64 of A-Z a-z 0-9 . _ @ -")
    if role not in ROLES:
        raise UsersError(f"role {role!r} must be one of {', '.join(ROLES)}")
    if len(password) < MIN_PASSWORD:
        raise UsersError(f"the password must have at least {MIN_PASSWORD} characters")
    lines: list[str] = []
    if path.exists():
        text = path.read_text(encoding="utf-8")
        parse_users(text, str(path))  # refuse to rewrite a broken file
        lines = text.splitlines()
    else:
        lines = ["# kilnd opcua users: name:role:scrypt hash (roles: operator, viewer)"]
    entry = f"{name}:{role}:{hash_password(password)}"
    new = True
    for i, line in enumerate(lines):
        if line.strip().split(":", 1)[0] == name and not line.strip().startswith("#"):
            lines[i] = entry
            new = False
    if new:
        lines.append(entry)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".users-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write("\n".join(lines) + "\n")
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return new


def read_new_password(stdin: TextIO = sys.stdin, prompt: Callable[[str], str] | None = None) -> str:
    """Twice from the terminal, or one line from a pipe (``echo "$PW" | kilnd opcua --add-user x``)."""
    if stdin.isatty():
        import getpass

        ask = prompt or getpass.getpass
        first = ask("password: ")
        if ask("again: ") != first:
            raise UsersError("the passwords differ")
        return first
    line = stdin.readline()
    if not line:
        raise UsersError("no password on standard input")
    return line.rstrip("\r\n")


class UserDirectory:
    """The users file, re-read when its modification time or size changes."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._stamp: tuple[int, int] | None = None
        self.users: dict[str, UserRecord] = {}
        if path is not None:
            self.users = read_users(path)
            self._stamp = self._stat()

    def _stat(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.path)  # type: ignore[arg-type]
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size

    def current(self) -> dict[str, UserRecord]:
        if self.path is None:
            return {}
        stamp = self._stat()
        if stamp != self._stamp:
            try:
                self.users = read_users(self.path)
                log.info("users file %s re-read: %d users", self.path, len(self.users))
            except UsersError as exc:  # keep serving with the last good list
                log.error("users file changed but is not usable (keeping the previous list): %s", exc)
            self._stamp = stamp
        return self.users


_DUMMY_HASH = hash_password("not a password", salt=b"\0" * _SALT)


class GatewayUserManager:
    """asyncua's user manager: username/password against the users file, optional anonymous
    viewers, and the secure channel's client certificate against the trust list."""

    def __init__(
        self, directory: UserDirectory, allow_anonymous: bool, channel_trusted: Callable[[bytes], bool] | None
    ) -> None:
        self.directory = directory
        self.allow_anonymous = allow_anonymous
        self.channel_trusted = channel_trusted

    def get_user(
        self, iserver: Any, username: str | None = None, password: str | None = None, certificate: Any = None
    ) -> User | None:
        if certificate and self.channel_trusted is not None:  # b"" on a None-policy channel
            if not self.channel_trusted(certificate):
                log.warning("login refused: the secure channel's client certificate is not trusted")
                return None
        if username is None:
            if self.allow_anonymous:
                log.info("anonymous login (viewer)")
                return GatewayUser(role=UserRole.User, name="anonymous", kilnd_role="viewer")
            log.warning("anonymous login refused")
            return None
        record = self.directory.current().get(username)
        # The same scrypt work whether or not the user exists: no timing oracle for names.
        ok = verify_password(password or "", record.hash if record else _DUMMY_HASH)
        if record is None or not ok:
            log.warning("login refused for user %r: unknown user or wrong password", username)
            return None
        log.info("login: %s (%s)", record.name, record.role)
        return GatewayUser(role=UserRole.User, name=record.name, kilnd_role=record.role)
