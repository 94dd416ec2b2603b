"""An infrared shell scanner's OPC UA server (asyncua), fed by a revolution source.

The server serves what a line scanner publishes per kiln revolution, in the namespace
``urn:kilnd:sim:shell-scanner`` with string NodeIds that are the browse path under Objects
(``ShellScanner/Profile/Mean``)::

    ShellScanner/
      Identification/  Manufacturer, Model, SerialNumber, FirmwareVersion
      Status/          Healthy (Boolean), State (Int32: 0 ok, 2 fault)
      Revolution/      Counter (UInt32, +1 per revolution, written last), LapTime (Double, s),
                       EndTime (DateTime of the revolution's end)
      Profile/         Positions (Double[n], scanner units, metres here), ObservedStart,
                       ObservedEnd (Double), Mean, Min, Max (Double[n], degC, NaN where blocked
                       or invalid), Valid (Boolean[n])

Before the first revolution Counter and the arrays read BadWaitingForInitialData. A revolution
is written in one go, the arrays first and the counter last, with nothing awaited in between
that could let a client's Read see half of it.

**The source** is a :class:`~sim_hardware.scanner_source.ScannerSource`: anything with
``positions_m`` and ``revolution(now)`` (the production kiln's scanner model once it is there;
until then the stand-in, :class:`~sim_hardware.scanner_source.StandInScanner`).

**Positions.** The source gives kiln metres from the inlet; the server publishes them in the
scanner's own coordinates, the inverse of the device's configured calibration
(``s = (z - offset_m) / (direction * scale)``), so a driver configured for that mounting
reads the kiln's positions back.

**Security** (``security``, an :class:`EmulatorSecurity`): by default the None policy and
anonymous logins (a loopback bench). Secured, it offers only the given policy with SignAndEncrypt
under its own certificate, accepts only the listed client certificates (any, if none are
listed) and only the listed users with their passwords: a rejected certificate is
BadSecurityChecksFailed at CreateSession, a wrong password BadUserAccessDenied at ActivateSession,
as a plant's scanner server answers.

**Faults** (``faults.mode``): ``silent`` stalls the server (its event loop blocks: connections
stay open, nothing is answered); ``stuck`` keeps publishing the last image while the counter
advances; ``skip`` advances the counter by 3 per revolution (two missed); ``dust`` blanks 3-8 m
runs of points (NaN, Valid false), a blocked view. stop()/start() take the server down and up on
the same port.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from asyncua import Server, ua
from asyncua.common.utils import ServiceError
from asyncua.crypto.permission_rules import User, UserRole
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from kilnd.config.opcua_policies import POLICY_NAMES
from sim_hardware.emulators.faults import Faults
from sim_hardware.scanner_source import Revolution, ScannerSource

__all__ = ["MODES", "NAMESPACE_URI", "EmulatorSecurity", "ScannerOpcuaEmulator"]

NAMESPACE_URI = "urn:kilnd:sim:shell-scanner"
MODES = ("ok", "silent", "stuck", "skip", "dust")
VT = ua.VariantType
_POLL_S = 0.02  # how often the server asks the source for a new revolution
_WAITING = ua.StatusCode(ua.StatusCodes.BadWaitingForInitialData)

logging.getLogger("asyncua").setLevel(logging.ERROR)  # the emulator's clients come and go


@dataclass(frozen=True)
class EmulatorSecurity:
    """A secured scanner server: ``policy`` (a name of kilnd.config.opcua_policies), the
    server's own certificate and key (files or their contents, PEM or DER; its SubjectAltName
    URI is the server's ApplicationUri), the client certificates it trusts (DER; empty: any)
    and its users (name -> password; empty: anonymous logins)."""

    policy: str
    certificate: Path | bytes
    private_key: Path | bytes
    trusted: tuple[bytes, ...] = ()
    users: dict[str, str] = field(default_factory=dict)


class _Users:
    """asyncua's user manager: the listed users with their passwords, or anyone if none."""

    def __init__(self, users: dict[str, str]) -> None:
        self.users = users

    def get_user(self, iserver, username=None, password=None, certificate=None) -> User | None:
        if not self.users:
            return User(role=UserRole.User)
        if username in self.users and password == self.users[username]:
            return User(role=UserRole.User, name=username)
        return None  # BadUserAccessDenied


def _application_uri(cert: x509.Certificate) -> str:
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return san.get_values_for_type(x509.UniformResourceIdentifier)[0]


async def _secure(server: Server, sec: EmulatorSecurity) -> None:
    data = sec.certificate if isinstance(sec.certificate, bytes) else sec.certificate.read_bytes()
    pem = data.lstrip().startswith(b"-----BEGIN")
    cert = x509.load_pem_x509_certificate(data) if pem else x509.load_der_x509_certificate(data)
    await server.load_certificate(cert.public_bytes(serialization.Encoding.DER), format="der")
    key = sec.private_key if isinstance(sec.private_key, bytes) else sec.private_key.read_bytes()
    await server.load_private_key(key, format="pem" if key.lstrip().startswith(b"-----BEGIN") else "der")
    await server.set_application_uri(_application_uri(cert))
    server.set_security_policy([getattr(ua.SecurityPolicyType, f"{POLICY_NAMES[sec.policy]}_SignAndEncrypt")])
    server.set_identity_tokens([ua.UserNameIdentityToken] if sec.users else [ua.AnonymousIdentityToken])
    if sec.trusted:
        trusted = set(sec.trusted)

        async def validate(peer: x509.Certificate, app: ua.ApplicationDescription) -> None:
            if peer.public_bytes(serialization.Encoding.DER) not in trusted:
                raise ServiceError(ua.StatusCodes.BadSecurityChecksFailed)

        server.set_certificate_validator(validate)


class ScannerOpcuaEmulator:
    """Serve ``source`` as a shell scanner on ``opc.tcp://host:port/path``; ``start()``
    returns the endpoint. ``calibration``: (offset_m, scale, direction) of the device's
    config, whose inverse turns kiln metres into the positions published."""

    def __init__(
        self,
        source: ScannerSource,
        name: str = "scanner",
        host: str = "127.0.0.1",
        port: int = 4841,
        path: str = "",
        faults: Faults | None = None,
        calibration: tuple[float, float, int] = (0.0, 1.0, 1),
        security: EmulatorSecurity | None = None,
    ) -> None:
        self.source = source
        self.security = security
        self.name = name
        self.host, self.port, self.path = host, port, path.strip("/")
        self.faults = faults if faults is not None else Faults()
        self.calibration = calibration
        self.modes = MODES
        self.published = 0  # revolutions written
        self.counter = 0  # the Counter last written
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._stopping = threading.Event()
        self._error: BaseException | None = None

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://{self.host}:{self.port}" + (f"/{self.path}" if self.path else "")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> str:
        if self.running:
            return self.endpoint
        self._stopping.clear()
        self._error = None
        ready = threading.Event()
        self._thread = threading.Thread(target=self._main, args=(ready,), name=f"scanner-emu-{self.name}", daemon=True)
        self._thread.start()
        ready.wait(10.0)
        if self._error is not None:
            self._thread.join(5.0)
            self._thread = None
            raise OSError(f"cannot serve {self.endpoint}: {self._error}")
        return self.endpoint

    def stop(self) -> None:
        th, loop = self._thread, self._loop
        self._thread = None
        self._stopping.set()  # also ends a 'silent' stall
        if loop is not None and self._stop is not None:
            try:
                loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:
                pass
        if th is not None:
            th.join(10.0)

    def __enter__(self) -> ScannerOpcuaEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the server's thread ---------------------------------------------------------------
    def _main(self, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve(ready))
        except BaseException as exc:  # a port in use, ...: start() reports it
            self._error = exc
        finally:
            ready.set()
            loop.close()
            self._loop = None

    async def _serve(self, ready: threading.Event) -> None:
        self._stop = asyncio.Event()
        sec = self.security
        server = Server(user_manager=_Users(sec.users) if sec is not None else None)
        await server.init()
        server.set_endpoint(f"opc.tcp://{self.host}:{self.port}/{self.path}")
        server.set_server_name(f"kilnd simulated shell scanner ({self.name})")
        if sec is None:
            server.set_security_policy([ua.SecurityPolicyType.NoSecurity])  # a loopback bench
        else:
            await _secure(server, sec)
        nodes = await self._build(server)
        await server.start()
        try:
            ready.set()
            last = None
            image = None
            skipped = 0
            while not self._stop.is_set():
                while self.faults.mode == "silent" and not self._stopping.is_set():
                    time.sleep(0.05)  # blocks the event loop: the whole server stalls
                rev = self.source.revolution(time.monotonic())
                if rev is not None and rev.counter != last:
                    last = rev.counter
                    mode = self.faults.mode
                    if mode == "skip":
                        skipped += 2
                    temps = rev.temperatures
                    if mode == "stuck" and image is not None:
                        temps = image
                    elif mode == "dust":
                        temps = _dust(temps, rev.positions_m)
                    image = temps
                    await self._publish(server, nodes, rev, temps, rev.counter + skipped)
                try:
                    await asyncio.wait_for(self._stop.wait(), _POLL_S)
                except TimeoutError:
                    pass
        finally:
            await server.stop()

    async def _build(self, server: Server) -> dict[str, ua.NodeId]:
        ns = await server.register_namespace(NAMESPACE_URI)
        n = len(self.source.positions_m)
        nodes: dict[str, ua.NodeId] = {}

        async def obj(parent, path: str):
            return await parent.add_object(ua.NodeId(path, ns), ua.QualifiedName(path.rsplit("/", 1)[-1], ns))

        async def var(parent, path: str, value, vtype, array: bool = False, waiting: bool = False):
            node = await parent.add_variable(
                ua.NodeId(path, ns), ua.QualifiedName(path.rsplit("/", 1)[-1], ns), ua.Variant(value, vtype)
            )
            if array:
                await node.write_value_rank(1)
                await node.write_array_dimensions([n])
            if waiting:
                await server.write_attribute_value(node.nodeid, ua.DataValue(ua.Variant(None), StatusCode=_WAITING))
            nodes[path.rsplit("/", 1)[-1]] = node.nodeid
            return node

        root = await obj(server.nodes.objects, "ShellScanner")
        ident = await obj(root, "ShellScanner/Identification")
        for key, text in (
            ("Manufacturer", "kilnd"),
            ("Model", "simulated line scanner"),
            ("SerialNumber", self.name),
            ("FirmwareVersion", "1.0"),
        ):
            await var(ident, f"ShellScanner/Identification/{key}", text, VT.String)
        status = await obj(root, "ShellScanner/Status")
        await var(status, "ShellScanner/Status/Healthy", True, VT.Boolean)
        await var(status, "ShellScanner/Status/State", 0, VT.Int32)
        rev = await obj(root, "ShellScanner/Revolution")
        await var(rev, "ShellScanner/Revolution/Counter", 0, VT.UInt32, waiting=True)
        await var(rev, "ShellScanner/Revolution/LapTime", 0.0, VT.Double)
        await var(rev, "ShellScanner/Revolution/EndTime", datetime.now(UTC), VT.DateTime)
        prof = await obj(root, "ShellScanner/Profile")
        pos = self._scanner_positions(self.source.positions_m)
        await var(prof, "ShellScanner/Profile/Positions", pos.tolist(), VT.Double, array=True)
        await var(prof, "ShellScanner/Profile/ObservedStart", float(pos.min()), VT.Double)
        await var(prof, "ShellScanner/Profile/ObservedEnd", float(pos.max()), VT.Double)
        for key in ("Mean", "Min", "Max"):
            await var(prof, f"ShellScanner/Profile/{key}", [math.nan] * n, VT.Double, array=True, waiting=True)
        await var(prof, "ShellScanner/Profile/Valid", [False] * n, VT.Boolean, array=True)
        return nodes

    def _scanner_positions(self, z: np.ndarray) -> np.ndarray:
        offset, scale, direction = self.calibration
        return (np.asarray(z, dtype=float) - offset) / (direction * scale)

    async def _publish(
        self, server: Server, nodes: dict[str, ua.NodeId], rev: Revolution, temps: np.ndarray, counter: int
    ) -> None:
        """One revolution: the arrays, then the counter. write_attribute_value on the server's
        own address space awaits nothing that yields, so no Read falls in between."""
        ts = datetime.fromtimestamp(rev.end_time, UTC)

        def dv(value, vtype) -> ua.DataValue:
            return ua.DataValue(ua.Variant(value, vtype), SourceTimestamp=ts, ServerTimestamp=ts)

        valid = np.isfinite(temps)
        mean = temps.tolist()
        spread = np.where(valid, 3.0, np.nan)  # the circumference's spread, a stand-in
        write = server.write_attribute_value
        await write(nodes["Positions"], dv(self._scanner_positions(rev.positions_m).tolist(), VT.Double))
        await write(nodes["Mean"], dv(mean, VT.Double))
        await write(nodes["Min"], dv((temps - spread).tolist(), VT.Double))
        await write(nodes["Max"], dv((temps + spread).tolist(), VT.Double))
        await write(nodes["Valid"], dv(valid.tolist(), VT.Boolean))
        await write(nodes["LapTime"], dv(float(rev.lap_s), VT.Double))
        await write(nodes["EndTime"], dv(ts, VT.DateTime))
        await write(nodes["Counter"], dv(counter % (1 << 32), VT.UInt32))
        self.counter = counter
        self.published += 1


def _dust(temps: np.ndarray, z: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """A blocked view: one or two runs of 3-8 m without a reading."""
    rng = rng or np.random.default_rng()
    out = temps.copy()
    for _ in range(int(rng.integers(1, 3))):
        zc, w = rng.uniform(z[0], z[-1]), rng.uniform(3.0, 8.0)
        out[np.abs(z - zc) <= w / 2] = np.nan
    return out
