"""A shell scanner's OPC UA server, read by an asyncua client in a thread of its own
(``scanner-opcua``). It fills the task's ``shell_profile`` point: the process image's
preallocated :class:`~kilnd.signals.profiles.AxialProfile` gets each new revolution, the
point's value is the revolution counter and its quality the revolution's.

The loop never waits for the scanner. asyncua is asyncio: the client runs its own event loop in
its own thread, subscribed to the revolution counter (the revolution trigger; it also reads the
counter every ``max(timeout_s, 0.5)`` s, which is how a stalled server is noticed). On a new
counter value it reads the counter, the temperatures and the positions (or start and end), the
validity flags and the revolution's end time in one Read request, checks and calibrates the
revolution (:mod:`drivers.scanner.quality`) into its own buffer, and hands it over
(:mod:`drivers.scanner.handover`). ``read()`` takes the newest revolution, if there is one, and
copies it into the image (about 1000 floats): it never waits on the client.

Consistency: the counter is read in the same Read request as the arrays, so they belong
together when the server writes the arrays and the counter in one update (as the emulator does);
a server that updates them one by one could pair a counter with the next revolution's arrays.

Security (:mod:`drivers.scanner.security`): with a ``security_policy`` the client connects with
it and SignAndEncrypt, as its application certificate, optionally pinning the server's, and
logs in with ``username`` and the password of ``password_file``. A failed handshake, a rejected
login or an unusable certificate is a failed connect like a refused one, with its reason.

Faults: a request that fails or takes longer than ``timeout_s`` (a stalled or dead server, a
lost link) ends the client's session; the next ``read()`` raises DeviceError, so the composite
hardware marks the point BAD and reopens the driver in the background with its backoff. No
revolution for ``checks.max_lap_s`` on a live connection (the kiln stopped, the scanner no
longer triggers): the point is BAD without an error. The checks keep their state across
reconnects, so the revolutions missed during an outage show as a counter jump.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np
from asyncua import Client, ua

from drivers.base import DeviceError
from drivers.scanner.handover import Handover, Revolution
from drivers.scanner.quality import BAD, COUNTER_MODULO, UNCERTAIN, RevolutionChecks, describe
from drivers.scanner.security import describe_connect_failure, load_credentials, secure_connect
from kilnd.config.scanner import ScannerNodes, ScannerOpcua
from kilnd.io.image import PROFILE_KIND, IOImage
from kilnd.signals.points import Point
from kilnd.signals.profiles import AxialProfile

log = logging.getLogger("kilnd.drivers.scanner")
_asyncua_log = logging.getLogger("asyncua")
if _asyncua_log.level == logging.NOTSET:  # its reconnect chatter is the driver's to report
    _asyncua_log.setLevel(logging.ERROR)

_FULL_NODE_ID = ("ns=", "i=", "s=", "g=", "b=")


def _describe(exc: BaseException) -> str:
    if isinstance(exc, (TimeoutError, asyncio.TimeoutError)):
        return "no answer in time"
    if isinstance(exc, ua.UaStatusCodeError):
        return f"{type(exc).__name__}"
    if isinstance(exc, ValueError):  # ours: a node the server does not know
        return str(exc)
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}{': ' + text if text else ''}"


async def node_id(client: Client, text: str, namespace_uri: str | None) -> ua.NodeId:
    """A configured NodeId: full (``ns=2;s=...``), with a namespace URI (``nsu=URI;s=...``), or
    a string identifier in ``namespace_uri``."""
    if text.startswith("nsu="):
        uri, _, rest = text[4:].partition(";")
        return ua.NodeId.from_string(f"ns={await client.get_namespace_index(uri)};{rest}")
    if text.startswith(_FULL_NODE_ID):
        return ua.NodeId.from_string(text)
    if namespace_uri is None:
        raise ValueError(f"node {text!r} is not a full NodeId and no namespace_uri is configured")
    return ua.NodeId(text, await client.get_namespace_index(namespace_uri))


@dataclass
class _Nodes:
    counter: object
    read: list  # the nodes of one revolution's Read, the counter first
    layout: str  # "positions" | "span"
    has_valid: bool
    has_end_time: bool


# A node that exists but has no value yet is fine at connect; any other bad status is not.
_NOT_YET = (ua.StatusCodes.BadWaitingForInitialData,)


async def _resolve(client: Client, n: ScannerNodes, timeout_s: float) -> _Nodes:
    """The configured nodes, each checked with one Read: a NodeId the server does not know is
    a clear connect failure, not a scanner that never turns."""
    uri = n.namespace_uri
    texts = [n.counter, n.temperatures]
    if n.positions is not None:
        texts.append(n.positions)
        layout = "positions"
    else:
        assert n.start is not None and n.end is not None  # validated
        texts += [n.start, n.end]
        layout = "span"
    texts += [t for t in (n.valid, n.end_time) if t is not None]
    nodes = [client.get_node(await node_id(client, t, uri)) for t in texts]
    dvs = await asyncio.wait_for(client.read_attributes(nodes), timeout_s)
    for text, dv in zip(texts, dvs):
        if dv.StatusCode is not None and dv.StatusCode.is_bad() and dv.StatusCode.value not in _NOT_YET:
            raise ValueError(f"node {text!r}: {dv.StatusCode.name}")
    return _Nodes(nodes[0], nodes, layout, n.valid is not None, n.end_time is not None)


class _Wake:
    """asyncua's subscription handler: a counter notification wakes the client's loop."""

    def __init__(self, event: asyncio.Event) -> None:
        self.event = event

    def datachange_notification(self, node, val, data) -> None:  # on the client's loop
        self.event.set()

    def status_change_notification(self, status) -> None:
        self.event.set()


def _good(dv: ua.DataValue) -> bool:
    return dv.StatusCode is None or dv.StatusCode.is_good()


class ScannerOpcuaDriver:
    derived = False  # reads its own device (cf. the sector scanner)

    def __init__(self, name: str, settings: ScannerOpcua, inputs: list[Point], outputs: list[Point]) -> None:
        if outputs:
            raise ValueError(f"device '{name}': a scanner has no outputs ({', '.join(p.signal for p in outputs)})")
        if len(inputs) != 1 or inputs[0].kind != PROFILE_KIND:
            raise ValueError(
                f"device '{name}': a scanner-opcua gives one {PROFILE_KIND} point, its profile; got "
                + ", ".join(f"{p.signal} ({p.kind})" for p in inputs)
            )
        if not settings.endpoint:
            raise ValueError(f"device '{name}': a scanner-opcua needs its endpoint (opc.tcp://host:port)")
        self.name = name
        self.settings = settings
        self.inputs = inputs
        self.outputs = outputs
        cap = settings.capacity
        self._handover: Handover[Revolution] = Handover(lambda: Revolution(AxialProfile(cap, settings.unit)))
        self._checks = RevolutionChecks(settings.checks, settings.calibration, cap)
        self._own = AxialProfile(cap, settings.unit)  # used when the image has none for the point
        self._profile = self._own
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._wake: asyncio.Event | None = None
        self._failure: str | None = None
        self._revolution: int | None = None  # the last one given to the image
        self._quality = BAD
        self._arrival = -math.inf
        self.status = "not opened"

    # -- binding -----------------------------------------------------------------------------
    def bind_image(self, image: IOImage) -> None:
        """Fill the image's own profile of the point from now on (DeviceHardware calls this)."""
        self._profile = image.profiles.get(self.inputs[0].signal, self._own)

    # -- DeviceDriver ------------------------------------------------------------------------
    def open(self) -> None:
        self.close()
        s = self.settings
        self._failure = None
        ready = threading.Event()
        th = threading.Thread(target=self._thread_main, args=(ready,), name=f"kilnd-scanner-{self.name}", daemon=True)
        self._thread = th
        th.start()
        if not ready.wait(3.0 * s.timeout_s + 1.0):  # connect is bounded by 2 x timeout_s
            self.close()
            raise DeviceError(f"{self.name}: connect {s.endpoint}: no answer in time")
        if self._failure is not None:
            why = self._failure
            self.close()
            raise DeviceError(why)
        self.status = "connected"

    def read(self, values: list[float], quality: list[int]) -> None:
        th = self._thread
        if self._failure is not None or th is None or not th.is_alive():
            raise DeviceError(self._failure or f"{self.name}: not open")
        slot = self._handover.take()
        if slot is not None:
            p = slot.profile
            pos, val, q = p.view()
            self._profile.set(pos, val, q, p.revolution, p.ts)
            self.status = slot.status
            self._quality = slot.quality
            # A revolution the loop never took (overwritten by a newer one) is missed here too.
            last = self._revolution
            if last is not None and 1 < (p.revolution - last) % COUNTER_MODULO < COUNTER_MODULO // 2:
                self._quality = max(self._quality, UNCERTAIN)
            self._revolution, self._arrival = p.revolution, slot.arrival
        if self._revolution is None:
            values[0], quality[0] = math.nan, BAD  # connected, no revolution yet
            return
        values[0] = float(self._revolution)
        quality[0] = self._quality if time.monotonic() - self._arrival <= self.settings.checks.max_lap_s else BAD

    def write(self, values: list[float]) -> None:
        if values:
            raise DeviceError(f"{self.name}: a scanner has no outputs")

    def close(self) -> None:
        th, loop = self._thread, self._loop
        self._thread = None
        if loop is not None:
            try:
                loop.call_soon_threadsafe(self._signal_stop)
            except RuntimeError:  # the loop has ended already
                pass
        if th is not None:
            th.join(2.0 * self.settings.timeout_s + 1.0)  # a disconnect is bounded by timeout_s

    # -- the client's thread -----------------------------------------------------------------
    def _signal_stop(self) -> None:
        for ev in (self._stop, self._wake):
            if ev is not None:
                ev.set()

    def _thread_main(self, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._session(ready))
        finally:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for t in pending:
                t.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.close()
            self._loop = None
            ready.set()

    async def _session(self, ready: threading.Event) -> None:
        s = self.settings
        self._stop, self._wake = asyncio.Event(), asyncio.Event()
        client = Client(s.endpoint, timeout=s.timeout_s)
        try:
            try:
                creds = load_credentials(s)  # read at each connect: a changed password is picked up
                # with a policy: GetEndpoints, the secure channel, the session and the login
                await asyncio.wait_for(secure_connect(client, creds), 2.0 * s.timeout_s)
                nodes = await asyncio.wait_for(_resolve(client, s.nodes, s.timeout_s), 2.0 * s.timeout_s)
                sub = await client.create_subscription(s.publishing_interval_ms, _Wake(self._wake))
                await asyncio.wait_for(sub.subscribe_data_change([nodes.counter], queuesize=4), s.timeout_s)
            except Exception as exc:  # refused, timed out, unknown node, rejected login, ...
                self._failure = f"{self.name}: connect {s.endpoint}: {describe_connect_failure(exc, s, _describe)}"
                return
            finally:
                ready.set()
            try:
                await self._serve(client, nodes)
            except Exception as exc:
                if not self._stop.is_set():
                    self._failure = f"{self.name}: {_describe(exc)}"
                    log.warning("%s", self._failure)
        finally:
            try:
                await asyncio.wait_for(client.disconnect(), s.timeout_s)
            except Exception:  # the server is gone or stalled: nothing to close politely
                pass

    async def _serve(self, client: Client, nodes: _Nodes) -> None:
        s = self.settings
        assert self._stop is not None and self._wake is not None
        health_s = max(s.timeout_s, 0.5)
        last: int | None = None
        while not self._stop.is_set():
            notified = True
            try:
                await asyncio.wait_for(self._wake.wait(), health_s)
            except TimeoutError:
                notified = False
            self._wake.clear()
            if self._stop.is_set():
                return
            if not notified:  # a direct look at the counter: a stalled server fails here
                dv = await asyncio.wait_for(client.read_attributes([nodes.counter]), s.timeout_s)
                if not _good(dv[0]) or dv[0].Value is None or dv[0].Value.Value == last:
                    continue
            dvs = await asyncio.wait_for(client.read_attributes(nodes.read), s.timeout_s)
            got = self._hand_over(dvs, nodes, last)
            if got is not None:
                last = got

    def _hand_over(self, dvs: list[ua.DataValue], nodes: _Nodes, last: int | None) -> int | None:
        """Check and hand over the revolution of one Read; its counter, or None if there is
        no (new) revolution in it."""
        if not all(_good(dv) and dv.Value is not None for dv in dvs[:2]):
            return None  # before the scanner's first revolution (BadWaitingForInitialData)
        counter = int(dvs[0].Value.Value)
        if counter == last:
            return None
        temps = np.asarray(dvs[1].Value.Value, dtype=float).ravel()
        k = 2
        if nodes.layout == "positions":
            positions = np.asarray(dvs[k].Value.Value if _good(dvs[k]) else [], dtype=float).ravel()
            k += 1
        else:
            start, end = (float(dv.Value.Value) if _good(dv) else math.nan for dv in dvs[k : k + 2])
            positions = np.linspace(start, end, temps.size)
            k += 2
        valid = None
        if nodes.has_valid:
            dv = dvs[k]
            valid = np.asarray(dv.Value.Value, dtype=bool).ravel() if _good(dv) else np.zeros(temps.size, bool)
            k += 1
        ts = time.time()
        if nodes.has_end_time and _good(dvs[k]) and isinstance(dvs[k].Value.Value, datetime):
            end = dvs[k].Value.Value
            ts = (end if end.tzinfo is not None else end.replace(tzinfo=UTC)).timestamp()
        slot = self._handover.back
        a = self._checks.assess(positions, temps, valid, counter, ts, slot.profile)
        slot.quality, slot.arrival, slot.status = a.quality, time.monotonic(), describe(a)
        self._handover.publish()
        return counter
