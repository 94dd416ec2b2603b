"""The dashboard for a plant: every kiln seen on the bus, an overview tile each, and the kiln page
of :mod:`.server` for each one under its own path.

    GET /                   the plant overview (static/plant.html): a tile per kiln
    GET /api/plant          the tiles as JSON: BZT, speed, alarms, health of every kiln
    GET /<prefix>/...       the kiln page and its API for that kiln (/kiln/2/, /kiln/2/events, ...)

Kilns are found by their liveliness token (``{prefix}/status/alive``) or their status objects
(``{prefix}/status/...``) under ``--kilns`` (default ``kiln/**``); a sample is routed to the
kiln whose prefix it starts with. One subscriber and one liveliness subscriber serve every kiln:
zenoh's callbacks only queue, the push thread routes, ingests (one
:class:`~kilnd.apps.dashboard.state.DashboardState` per kiln) and sends each kiln's updates to
the browsers that look at it (one :class:`~kilnd.apps.dashboard.hub.Hub` per kiln). The kiln
page is served unchanged: its requests are relative to its own path, which names the kiln.
"""

from __future__ import annotations

import collections
import logging
import re
import threading
import time
from typing import TYPE_CHECKING, Any
from urllib.parse import unquote, urlsplit

import zenoh

from kilnd.apps.dashboard.bridge import Bridge
from kilnd.apps.dashboard.hub import Hub
from kilnd.apps.dashboard.state import DashboardState
from kilnd.apps.dashboard.web import DashboardHTTPServer, Handler, load_static, sse_message
from kilnd.bus.errors import BusError, zenoh_message

if TYPE_CHECKING:
    from kilnd.apps.dashboard.plant_history import HistoryFill

__all__ = ["KilnView", "PlantDashboard", "kiln_tile", "prefix_of"]

log = logging.getLogger("kilnd.apps.dashboard")

ALIVE_SUFFIX = "/status/alive"
# Where a kilnd signal starts after its prefix (docs/bus-keys.md): the prefix is what is before.
_ROOTS = ("thermal", "drive", "burner", "pyrometer", "status", "alarms", "sim", "shell", "cmd")
_T1_HAT = re.compile(r"^thermal/slice/(\d+)/t1_hat$")
MAX_KILNS = 64  # a typo in --kilns (e.g. "**") must not make a kiln of every key on the bus
BACKLOG = 200_000
STALE_S = 5.0


def prefix_of(key: str, known: list[str]) -> str | None:
    """The kiln a key belongs to: the longest known prefix it starts with, else the part before
    its first kilnd root segment (``kiln/2/alarms/x`` -> ``kiln/2``); None when neither."""
    best = None
    for p in known:
        if key.startswith(p + "/") and (best is None or len(p) > len(best)):
            best = p
    if best is not None:
        return best
    parts = key.split("/")
    for i, part in enumerate(parts[1:-1], start=1):
        if part in _ROOTS:
            return "/".join(parts[:i])
    return None


def kiln_tile(state: DashboardState, now: float) -> dict[str, Any]:
    """A kiln's overview: its burning-zone temperature (the hottest slice's T1 hat), speed,
    alarms and health, from what its state holds."""
    with state.lock:
        bzt = None
        for key, s in state.signals.items():
            m = _T1_HAT.match(key)
            if m and s.get("v") is not None and (bzt is None or s["v"] > bzt["v"]):
                bzt = {"v": s["v"], "u": s.get("u", ""), "q": s.get("q"), "slice": int(m.group(1)), "rt": s["rt"]}
        speed = state.signals.get("drive/speed")
        alarms = [a for a in state.alarms.values() if a.get("state", "normal") != "normal" or a.get("active")]
        active = [a for a in alarms if a.get("active")]
        unack = [a for a in alarms if a.get("state") in ("unack", "rtn_unack")]
        loops = {k[5:]: v for k, v in state.status.items() if k.startswith("loop/")}
        devices = {k[8:]: v for k, v in state.status.items() if k.startswith("devices/")}
        drive = state.status.get("drive") or {}
        alive = state.alive
        newest = max((s["rt"] for s in state.signals.values()), default=None)
    health, why = "ok", ""
    if alive is False:
        health, why = "bad", "daemon gone"
    elif newest is None or now - newest > STALE_S:
        health, why = "stale", "no data"
    elif drive.get("safe_state"):
        health, why = "bad", f"safe state: {drive['safe_state']}"
    elif any(d.get("ok") is False for d in devices.values()):
        health, why = "bad", "device fault: " + ", ".join(sorted(t for t, d in devices.items() if d.get("ok") is False))
    elif any((v.get("errors") or 0) > 0 or (v.get("consecutive_overruns") or 0) >= 10 for v in loops.values()):
        health, why = "bad", "loop errors or stalled"
    elif any(now - v.get("rt", now) > STALE_S for v in loops.values()):
        health, why = "stale", "no loop report"
    return {
        "prefix": state.prefix,
        "alive": alive,
        "bzt": bzt,
        "speed": None if speed is None else {"v": speed.get("v"), "u": speed.get("u", ""), "q": speed.get("q")},
        "mode": drive.get("mode"),
        "alarms": {
            "active": len(active),
            "unack": len(unack),
            "worst": _worst(unack or active),
            "names": sorted(str(a.get("name", "")) for a in (unack or active))[:5],
        },
        "health": health,
        "why": why,
        "age_s": None if newest is None else round(now - newest, 1),
        "loops": {t: {"cycles": v.get("cycles"), "overruns": v.get("overruns")} for t, v in sorted(loops.items())},
    }


def _worst(alarms: list[dict[str, Any]]) -> str | None:
    if not alarms:
        return None
    return "alarm" if any(a.get("severity", "alarm") == "alarm" for a in alarms) else "warning"


class KilnView:
    """What the kiln page's handler needs of an app (``state``, ``hub``, ``bridge``, ...), for one kiln."""

    def __init__(self, plant: PlantDashboard, prefix: str, state: Any) -> None:
        self.prefix = prefix
        self.state = state
        self.hub = Hub()
        self.bridge = Bridge(plant.session, prefix, state)  # acks and bus info; never subscribes
        self.read_only = plant.read_only
        self.static = plant.static
        self.send_timeout_s = plant.send_timeout_s


class PlantDashboard:
    """The running plant dashboard: kiln discovery, a state and hub per kiln, HTTP, push thread."""

    def __init__(
        self,
        session: zenoh.Session,
        listen: tuple[str, int] = ("127.0.0.1", 8050),
        *,
        kilns: str = "kiln/**",
        read_only: bool = False,
        push_interval_s: float = 0.25,
        send_timeout_s: float = 10.0,
        history: HistoryFill | None = None,
        state_factory: Any = DashboardState,
    ) -> None:
        self.session = session
        self.keyexpr = kilns
        self.read_only = read_only
        self.push_interval_s = push_interval_s
        self.send_timeout_s = send_timeout_s
        self.history = history
        self._state_factory = state_factory
        self.static = load_static()
        self.kilns: dict[str, KilnView] = {}
        self._kilns_lock = threading.Lock()
        self._queue: collections.deque[tuple[str, bytes, bool, float]] = collections.deque(maxlen=BACKLOG)
        self.dropped = 0
        self.unrouted = 0
        self._handles: list[Any] = []
        self.http = PlantHTTPServer(listen, self)
        self._stop = threading.Event()
        self._served = threading.Event()
        self._pusher = threading.Thread(target=self._push_loop, name="dashboard-push", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.http.server_address[:2]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/"

    # -- bus ---------------------------------------------------------------------------------------
    def start(self) -> None:
        try:
            self._handles.append(self.session.declare_subscriber(self.keyexpr, self._on_sample))
            self._handles.append(
                self.session.liveliness().declare_subscriber(self.keyexpr, self._on_alive, history=True)
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {self.keyexpr}: {zenoh_message(exc)}") from None
        self._pusher.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE, time.time()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._queue.append((str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.DELETE, time.time()))

    def kiln(self, prefix: str) -> KilnView | None:
        with self._kilns_lock:
            return self.kilns.get(prefix)

    def _kiln_for(self, key: str) -> KilnView | None:
        with self._kilns_lock:
            known = list(self.kilns)
        prefix = prefix_of(key, known)
        if prefix is None:
            return None
        view = self.kilns.get(prefix)
        if view is None and (key.endswith(ALIVE_SUFFIX) or f"{prefix}/status/" in key):
            if len(self.kilns) >= MAX_KILNS:
                return None
            state = self._state_factory(prefix)
            if self.history is not None:
                from kilnd.apps.dashboard.plant_history import StateWithHistory

                state = StateWithHistory(state, self.history)
            view = KilnView(self, prefix, state)
            with self._kilns_lock:
                self.kilns[prefix] = view
            log.info("kiln %s seen on the bus", prefix)
        return view

    def _route(self, batch: list[tuple[str, bytes, bool, float]]) -> None:
        by_kiln: dict[str, list[tuple[str, bytes, bool, float]]] = {}
        for item in batch:
            view = self._kiln_for(item[0])
            if view is None:
                self.unrouted += 1
                continue
            by_kiln.setdefault(view.prefix, []).append(item)
        for prefix, items in by_kiln.items():
            self.kilns[prefix].state.ingest(items)

    def _push_loop(self) -> None:
        next_poll = 0.0
        deadline = time.monotonic()
        while not self._stop.is_set():
            try:
                batch = []
                q = self._queue
                while q:
                    batch.append(q.popleft())
                if batch:
                    self._route(batch)
                now = time.monotonic()
                with self._kilns_lock:
                    views = list(self.kilns.values())
                if now >= next_poll:
                    for v in views:
                        v.bridge.poll()
                        v.bridge.dropped = self.dropped
                    next_poll = now + 1.0
                for v in views:
                    msg = v.state.take_update()
                    if msg is not None:
                        v.hub.broadcast(sse_message(msg))
            except Exception:  # a bug here must not silently freeze every browser
                log.exception("dashboard push failed")
            deadline += self.push_interval_s
            delay = deadline - time.monotonic()
            if delay < 0:
                deadline = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def overview(self) -> dict[str, Any]:
        now = time.time()
        with self._kilns_lock:
            views = sorted(self.kilns.values(), key=lambda v: _natural(v.prefix))
        return {
            "mode": "plant",
            "keyexpr": self.keyexpr,
            "now": now,
            "kilns": [kiln_tile(v.state, now) for v in views],
            "bus": {"dropped": self.dropped, "unrouted": self.unrouted},
            "read_only": self.read_only,
        }

    # -- HTTP ----------------------------------------------------------------------------------------
    def serve_forever(self) -> None:
        self._served.set()
        self.http.serve_forever(poll_interval=0.25)

    def serve_in_thread(self) -> threading.Thread:
        t = threading.Thread(target=self.serve_forever, name="dashboard-http", daemon=True)
        t.start()
        self._served.wait(5.0)
        return t

    def close(self) -> None:
        self._stop.set()
        with self._kilns_lock:
            views = list(self.kilns.values())
        for v in views:
            v.hub.close()
        if self._served.is_set():
            self.http.shutdown()
        self.http.server_close()
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # the session may be closed already
                pass
        self._handles.clear()
        if self._pusher.is_alive():
            self._pusher.join(2.0)


def _natural(s: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", s))


class _ServerView:
    """The HTTP server as one request sees it: ``app`` is the kiln the path names."""

    def __init__(self, server: PlantHTTPServer, app: KilnView) -> None:
        self._server = server
        self.app = app

    def __getattr__(self, name: str) -> Any:
        return getattr(self._server, name)


class PlantHandler(Handler):
    """``/`` and ``/api/plant`` are the plant's; ``/<prefix>/...`` is that kiln's page and API,
    served by the kiln page's own :class:`~kilnd.apps.dashboard.web.Handler`."""

    server: Any

    def _plant(self) -> PlantDashboard:
        return self.server.plant

    def _resolve(self) -> bool:
        """Point the request at its kiln (True), or answer it here (False)."""
        plant = self._plant()
        path = unquote(urlsplit(self.path).path)
        query = urlsplit(self.path).query
        if path in ("/", "/index.html"):
            self._send(200, *plant.static["/plant.html"])
            return False
        if path == "/api/plant":
            self._json(200, plant.overview())
            return False
        if path in ("/plant.js", "/plant.css", "/plant-nav.js", "/util.js", "/app.css"):
            body, ctype = plant.static[path]
            self._send(200, body, ctype)
            return False
        if path.startswith("/vendor/"):
            f = plant.static.get(path)
            if f is not None:
                self._send(200, f[0], f[1], cache=True)
                return False
        with plant._kilns_lock:
            known = sorted(plant.kilns, key=len, reverse=True)
        for prefix in known:
            base = "/" + prefix
            if path == base:  # the page's relative URLs need the trailing slash
                self.send_response(301)
                self.send_header("Location", base + "/")
                self.end_headers()
                return False
            if path.startswith(base + "/"):
                rest = path[len(base) :]
                if rest == "/api/plant":  # the kiln page's selector: every kiln, and which it is
                    self._json(200, {**plant.overview(), "current": prefix})
                    return False
                self.server = _ServerView(self.server, plant.kilns[prefix])
                self.path = rest + (f"?{query}" if query else "")
                return True
        self._error(404, f"no kiln or page at {path} (kilns seen: {', '.join(sorted(known)) or 'none yet'})")
        return False

    def do_GET(self) -> None:
        if not self._host_ok():
            return
        if self._resolve():
            super().do_GET()

    def do_POST(self) -> None:
        if not self._host_ok():
            return
        path = urlsplit(self.path).path
        if path.startswith("/api/") or not self._resolve_post():
            self._error(404, f"no such endpoint: POST {path}")
            return
        super().do_POST()

    def _resolve_post(self) -> bool:
        plant = self._plant()
        path = unquote(urlsplit(self.path).path)
        with plant._kilns_lock:
            known = sorted(plant.kilns, key=len, reverse=True)
        for prefix in known:
            base = "/" + prefix
            if path.startswith(base + "/"):
                self.server = _ServerView(self.server, plant.kilns[prefix])
                self.path = path[len(base) :]
                return True
        return False


class PlantHTTPServer(DashboardHTTPServer):
    def __init__(self, address: tuple[str, int], plant: PlantDashboard) -> None:
        import socket

        from kilnd.apps.dashboard.web import _is_loopback

        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.plant = plant
        self.app = None
        super(DashboardHTTPServer, self).__init__(address, PlantHandler)
        self.loopback_only = _is_loopback(address[0])
