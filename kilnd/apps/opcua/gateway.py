"""``kilnd opcua``: the OPC UA gateway's command line and serving loop.

    kilnd opcua [CONFIG] [--endpoint opc.tcp://0.0.0.0:4840/kilnd] [--prefix P]
                [--connect EP ...] [--mode peer|client] [--scout] [--zenoh-config FILE]
                [--state-dir DIR] [--pki DIR] [--cert FILE] [--key FILE] [--users FILE]
                [--allow-anonymous] [--allow-no-security] [--security-policy NAME ...]
                [--command-timeout S] [--stale S] [--duration S] [--verbose]
    kilnd opcua --make-cert [--application-uri URI] [--hostname NAME ...]
    kilnd opcua --add-user NAME [--role operator|viewer]

Connection to the bus is that of ``kilnd tail`` (default ``tcp/127.0.0.1:7447``, where the lab
config's daemon listens). With a CONFIG (a daemon's TOML file), the prefix is the config's and
the gateway connects where that daemon listens (a wildcard address becomes loopback); the
config also gives the speed setpoint's EURange (0 .. drive.speed_max_rpm). Without one, it
subscribes to ``kiln/**`` (or ``--prefix``'s keys) and makes a Kiln object per prefix it sees.

State (certificates, trust list, users) lives in ``--state-dir``: ``$STATE_DIRECTORY/opcua``
under systemd, else ``~/.local/state/kilnd/opcua``. A missing certificate is created at the
first start (``--make-cert`` creates it ahead). Security is Basic256Sha256, Aes128Sha256RsaOaep
and Aes256Sha256RsaPss, all SignAndEncrypt, with username/password logins; the None policy and
anonymous (read-only) logins only when asked for.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import logging
import os
import signal
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

from kilnd.bus.settings import DEFAULT_CONNECT, ClientSettingsError, client_settings
from kilnd.tools.common import DEFAULT_KEYEXPR, EXIT_USAGE, ToolError, positive_float, run

__all__ = ["main", "build_parser"]

DEFAULT_ENDPOINT = "opc.tcp://0.0.0.0:4840/kilnd"
log = logging.getLogger("kilnd.apps.opcua")


class UsageError(ToolError):
    """A user's mistake: one line, exit 2."""


def default_state_dir() -> Path:
    state = os.environ.get("STATE_DIRECTORY")  # systemd's StateDirectory=
    if state:
        return Path(state.split(":")[0]) / "opcua"
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "kilnd" / "opcua"


def build_parser(prog: str = "kilnd opcua") -> argparse.ArgumentParser:
    from kilnd.apps.opcua.security import DEFAULT_POLICIES, POLICIES
    from kilnd.apps.opcua.users import ROLES

    p = argparse.ArgumentParser(
        prog=prog,
        description="OPC UA gateway of the kilnd bus for a DCS or a "
        "historian: every signal as a variable; speed setpoint, drive mode "
        "and alarm acknowledge writable by operators.",
    )
    p.add_argument(
        "config",
        nargs="?",
        metavar="CONFIG",
        help="the daemon's TOML config: its prefix, where it listens, its speed bound",
    )
    p.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        metavar="URL",
        help=f"OPC UA endpoint to serve (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument(
        "--prefix",
        metavar="P",
        help="the daemon's key prefix (default: the CONFIG's, or every prefix seen under kiln/**)",
    )
    bus = p.add_argument_group("bus (as kilnd tail)")
    bus.add_argument(
        "--connect",
        "-e",
        action="append",
        default=[],
        metavar="EP",
        help=f"zenoh endpoint to connect to (repeatable; default: where CONFIG's daemon "
        f"listens, else {DEFAULT_CONNECT})",
    )
    bus.add_argument("--mode", choices=("peer", "client"), default=None, help="zenoh mode (default peer)")
    bus.add_argument("--scout", action="store_true", help="also find peers by multicast scouting")
    bus.add_argument("--zenoh-config", "-c", metavar="FILE", help="zenoh JSON5 config (TLS, access control)")
    sec = p.add_argument_group("security")
    sec.add_argument(
        "--state-dir", type=Path, metavar="DIR", help=f"certificates and users (default {default_state_dir()})"
    )
    sec.add_argument("--pki", type=Path, metavar="DIR", help="PKI directory (default STATE_DIR/pki)")
    sec.add_argument("--cert", type=Path, metavar="FILE", help="server certificate (default PKI/own/cert.der)")
    sec.add_argument("--key", type=Path, metavar="FILE", help="its private key (default PKI/own/private/key.pem)")
    sec.add_argument("--users", type=Path, metavar="FILE", help="users file (default STATE_DIR/users)")
    sec.add_argument(
        "--allow-anonymous", action="store_true", help="accept anonymous logins, as read-only viewers (off by default)"
    )
    sec.add_argument(
        "--allow-no-security",
        action="store_true",
        help="also offer the None security policy, unsigned and unencrypted (off by default)",
    )
    sec.add_argument(
        "--security-policy",
        action="append",
        choices=sorted(POLICIES),
        metavar="NAME",
        help=f"offer only these policies, all SignAndEncrypt (repeatable; default {', '.join(DEFAULT_POLICIES)})",
    )
    p.add_argument(
        "--command-timeout",
        type=positive_float,
        default=2.0,
        metavar="S",
        help="how long a write waits for the daemon's reply (default 2; keep it under the clients' request timeout)",
    )
    p.add_argument(
        "--stale",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="a signal silent this long is shown UncertainLastUsableValue (default 10)",
    )
    p.add_argument("--duration", "-d", type=positive_float, metavar="S", help="stop after S seconds")
    p.add_argument("--verbose", "-v", action="store_true", help="log asyncua's own messages too")
    tools = p.add_argument_group("set-up (then exit)")
    tools.add_argument(
        "--make-cert",
        action="store_true",
        help="create the self-signed application certificate and key if there are none",
    )
    tools.add_argument(
        "--application-uri",
        metavar="URI",
        help="ApplicationUri of a new certificate (default urn:<hostname>:kilnd:opcua)",
    )
    tools.add_argument(
        "--hostname",
        action="append",
        default=[],
        metavar="NAME",
        help="host name or address of a new certificate (repeatable; default this host's "
        "names, localhost and the endpoint's host)",
    )
    tools.add_argument(
        "--add-user",
        metavar="NAME",
        help="add a user (or set its password and role); the password is read from the "
        "terminal twice, or as one line from a pipe",
    )
    tools.add_argument("--role", choices=ROLES, default="viewer", help="role of --add-user (default viewer)")
    return p


# --------------------------------------------------------------------------------------------
# resolving the options
# --------------------------------------------------------------------------------------------
@dataclass
class Plan:
    endpoint: str
    host: str
    prefix: str | None
    keyexpr: str
    settings: Any  # ZenohSettings
    pki: Any  # security.Pki
    users: Path
    allow_anonymous: bool
    policies: list[str]
    allow_no_security: bool
    command_timeout: float
    stale_s: float
    duration: float | None
    speed_max_rpm: float | None
    site: str | None


def _paths(args: argparse.Namespace) -> tuple[Any, Path]:
    from kilnd.apps.opcua.security import Pki

    state = args.state_dir or default_state_dir()
    return Pki.at(args.pki or state / "pki", args.cert, args.key), args.users or state / "users"


def _endpoint(url: str) -> tuple[str, str]:
    u = urlparse(url)
    try:
        port = u.port
    except ValueError:
        port = -1
    if u.scheme != "opc.tcp" or not u.hostname or port is None or not 0 < port < 65536:
        raise UsageError(f"--endpoint {url!r} must look like opc.tcp://HOST:PORT/PATH, e.g. {DEFAULT_ENDPOINT}")
    return url, u.hostname


def _loopback(ep: str) -> str:
    """A daemon listening on every address is reached on loopback from the same machine."""
    return ep.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def _plan(args: argparse.Namespace) -> Plan:
    from kilnd.apps.opcua.security import DEFAULT_POLICIES
    from kilnd.signals.names import check_key

    endpoint, host = _endpoint(args.endpoint)
    prefix = args.prefix.strip("/") if args.prefix else None
    speed_max = site = None
    config_connect: list[str] = []
    if args.config:
        from kilnd.config import load_config

        cfg = load_config(args.config)  # a ConfigError is reported whole by run()
        prefix = prefix or cfg.zenoh.prefix
        config_connect = [_loopback(ep) for ep in cfg.zenoh.listen] or list(cfg.zenoh.connect)
        speed_max = cfg.drive.speed_max_rpm
        site = getattr(cfg, "site", None)
    if prefix is not None:
        try:
            check_key(prefix, "--prefix")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    try:
        settings = client_settings(
            mode=args.mode,
            connect=args.connect or config_connect or None,
            scout=args.scout,
            config_file=args.zenoh_config,
        )
    except ClientSettingsError as exc:
        raise UsageError(str(exc)) from None
    pki, users = _paths(args)
    return Plan(
        endpoint=endpoint,
        host=host,
        prefix=prefix,
        keyexpr=f"{prefix}/**" if prefix else DEFAULT_KEYEXPR,
        settings=settings,
        pki=pki,
        users=users,
        allow_anonymous=args.allow_anonymous,
        policies=list(dict.fromkeys(args.security_policy or DEFAULT_POLICIES)),
        allow_no_security=args.allow_no_security,
        command_timeout=args.command_timeout,
        stale_s=args.stale,
        duration=args.duration,
        speed_max_rpm=speed_max,
        site=site,
    )


def _hostnames(args: argparse.Namespace, endpoint_host: str | None) -> list[str]:
    if args.hostname:
        return list(dict.fromkeys(args.hostname))
    names = [socket.gethostname(), "localhost"]  # no getfqdn(): a DNS lookup can hang for seconds
    if endpoint_host and endpoint_host not in ("0.0.0.0", "::"):
        names.append(endpoint_host)
    return list(dict.fromkeys(n for n in names if n))


# --------------------------------------------------------------------------------------------
# set-up commands
# --------------------------------------------------------------------------------------------
def _make_cert(args: argparse.Namespace) -> int:
    from kilnd.apps.opcua.security import SecurityError, default_application_uri, make_certificate, thumbprint

    pki, _ = _paths(args)
    try:
        host = _endpoint(args.endpoint)[1]
    except UsageError:
        host = None
    if pki.cert.exists() and pki.key.exists():
        print(f"kilnd opcua: {pki.cert} exists already; nothing done")
        return 0
    try:
        cert = make_certificate(pki, args.application_uri or default_application_uri(), _hostnames(args, host))
    except (SecurityError, OSError) as exc:
        print(f"kilnd opcua: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(
        f"created {pki.cert} (key {pki.key})\n  ApplicationUri {args.application_uri or default_application_uri()}\n"
        f"  SHA-1 thumbprint {thumbprint(cert)}\n  give {pki.cert} to the DCS to trust the gateway; put the "
        f"DCS's certificate in {pki.trusted}/"
    )
    return 0


def _add_user(args: argparse.Namespace) -> int:
    from kilnd.apps.opcua.users import UsersError, add_user, read_new_password

    _, path = _paths(args)
    try:
        password = read_new_password()
        new = add_user(path, args.add_user, args.role, password)
    except (UsersError, OSError) as exc:
        print(f"kilnd opcua: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (KeyboardInterrupt, EOFError):
        print("kilnd opcua: cancelled", file=sys.stderr)
        return EXIT_USAGE
    print(f"{'added' if new else 'updated'} user {args.add_user} ({args.role}) in {path}")
    return 0


# --------------------------------------------------------------------------------------------
# serving
# --------------------------------------------------------------------------------------------
def _quiet_asyncua(verbose: bool) -> None:
    # asyncua logs every request at INFO; its trust store logs an untrusted certificate with a
    # traceback (the gateway says so itself, with the file to move).
    logging.getLogger("asyncua").setLevel(logging.INFO if verbose else logging.WARNING)
    logging.getLogger("asyncuagds.validate").setLevel(logging.CRITICAL)  # the trust store's logger


async def _serve(plan: Plan, args: argparse.Namespace) -> int:
    from asyncua import Server, ua

    from kilnd.apps.opcua.bridge import Inbox, send_command
    from kilnd.apps.opcua.mapping import NAMESPACE_URI
    from kilnd.apps.opcua.security import (
        POLICIES,
        ClientTrust,
        SecurityError,
        default_application_uri,
        load_own_certificate,
        make_certificate,
        thumbprint,
    )
    from kilnd.apps.opcua.space import Space
    from kilnd.apps.opcua.users import GatewayUserManager, UserDirectory, UsersError
    from kilnd.apps.opcua.writes import GatewayAttributeService
    from kilnd.bus.errors import BusError
    from kilnd.bus.session import open_session

    pki = plan.pki
    try:
        directory = UserDirectory(plan.users if plan.users.exists() else None)
    except (UsersError, OSError) as exc:
        raise UsageError(str(exc)) from None
    if not directory.users and not plan.allow_anonymous:
        raise UsageError(
            f"no users: add one with `kilnd opcua --add-user NAME --role operator` "
            f"(users file {plan.users}), or allow read-only --allow-anonymous"
        )
    try:
        if not pki.cert.exists() and not pki.key.exists():
            cert = make_certificate(pki, args.application_uri or default_application_uri(), _hostnames(args, plan.host))
            log.info("created a self-signed application certificate %s (thumbprint %s)", pki.cert, thumbprint(cert))
        cert, app_uri = load_own_certificate(pki)
        pki.make_dirs()
    except (SecurityError, OSError) as exc:
        raise UsageError(str(exc)) from None
    trust = ClientTrust(pki)
    await trust.load()
    server = Server(user_manager=GatewayUserManager(directory, plan.allow_anonymous, trust.channel_trusted))
    await server.init()
    server.set_endpoint(plan.endpoint)
    server.set_server_name("kilnd OPC UA gateway")
    server.product_uri = "urn:kilnd:opcua"
    server.manufacturer_name = "kilnd"
    await server.load_certificate(str(pki.cert))
    await server.load_private_key(str(pki.key))
    await server.set_application_uri(app_uri)
    policies = [POLICIES[p] for p in plan.policies]
    if plan.allow_no_security:
        policies.append(ua.SecurityPolicyType.NoSecurity)
    server.set_security_policy(policies)
    if hasattr(server, "set_identity_tokens"):
        server.set_identity_tokens(
            [ua.UserNameIdentityToken] + ([ua.AnonymousIdentityToken] if plan.allow_anonymous else [])
        )
    else:  # asyncua before set_identity_tokens
        server.set_security_IDs(["Username"] + (["Anonymous"] if plan.allow_anonymous else []))
    server.set_certificate_validator(trust.validate)
    server.allow_remote_admin(False)
    ns = await server.register_namespace(NAMESPACE_URI)
    space = Space(server, ns, plan.prefix, stale_s=plan.stale_s, speed_max_rpm=plan.speed_max_rpm, site=plan.site)
    if plan.prefix:
        await space.ensure_kiln(plan.prefix)

    try:
        session = open_session(plan.settings)
    except BusError as exc:
        raise UsageError(str(exc)) from None

    async def send(key: str, payload: dict) -> Any:
        return await send_command(session, key, payload, plan.command_timeout)

    server.iserver.attribute_service = GatewayAttributeService(server.iserver.aspace, space, send, plan.command_timeout)
    loop = asyncio.get_running_loop()
    inbox = Inbox(loop, space.apply)
    subs = []
    tasks: list[asyncio.Task] = []
    stop = asyncio.Event()
    try:
        subs.append(session.declare_subscriber(plan.keyexpr, inbox.on_sample))
        subs.append(session.liveliness().declare_subscriber(plan.keyexpr, inbox.on_sample, history=True))
        quiet = logging.getLogger("asyncua.server.server")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)  # it logs a taken port with a traceback; we say it plainly
        try:
            await server.start()
        except OSError as exc:
            raise UsageError(f"cannot serve {plan.endpoint}: {exc.strerror or exc}") from None
        finally:
            quiet.setLevel(level)
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, stop.set)
            except (NotImplementedError, RuntimeError):
                pass  # no signal handlers off the main thread or on Windows: --duration or Ctrl-C then
        tasks.append(asyncio.create_task(inbox.run()))
        tasks.append(asyncio.create_task(_sweep(space)))
        anon = "anonymous viewers allowed" if plan.allow_anonymous else "no anonymous"
        log.info(
            "serving %s for %s: policies %s%s; %d users, %s; ApplicationUri %s, certificate %s "
            "(thumbprint %s); trusted clients in %s",
            plan.endpoint,
            plan.keyexpr,
            ", ".join(plan.policies),
            " + None" if plan.allow_no_security else "",
            len(directory.users),
            anon,
            app_uri,
            pki.cert,
            thumbprint(cert),
            pki.trusted,
        )
        try:
            await asyncio.wait_for(stop.wait(), plan.duration)
        except TimeoutError:
            pass
    finally:
        for t in tasks:
            t.cancel()
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
        try:
            await server.stop()
        except Exception:  # not started (the port was taken)
            pass
        session.close()
    log.info(
        "stopped: %d samples received, %d coalesced, %d refused (address space full)",
        inbox.received,
        inbox.coalesced,
        inbox.refused,
    )
    return 0


async def _sweep(space: Any) -> None:
    while True:
        await asyncio.sleep(1.0)
        try:
            await space.sweep()
        except Exception:
            log.exception("staleness sweep failed")


def main(argv: list[str] | None = None) -> int:
    if importlib.util.find_spec("asyncua") is None:
        print("kilnd opcua: error: the OPC UA gateway needs asyncua: pip install 'kilnd[opcua]'", file=sys.stderr)
        return EXIT_USAGE
    args = build_parser().parse_args(argv)
    if not logging.getLogger().handlers:  # called directly rather than through kilnd.cli
        from kilnd.loop.logs import setup_logging

        setup_logging("INFO")
    _quiet_asyncua(args.verbose)
    if args.add_user:
        return _add_user(args)
    if args.make_cert:
        return _make_cert(args)
    return run("kilnd opcua", lambda tool: _main(args))


def _main(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(_serve(_plan(args), args))
    except KeyboardInterrupt:
        return 0
