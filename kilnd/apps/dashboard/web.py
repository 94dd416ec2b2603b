"""The web side of the dashboard: the page's static files, the event stream, a small JSON API.

    GET  /                 the page (static/index.html; app.js, app.css, vendor/ beside it)
    GET  /events           Server-Sent Events: a snapshot, then updates every push interval
    GET  /api/snapshot     the same snapshot as JSON
    GET  /api/trend?key=K&key=K2&window=S   trend points of the last S seconds (decimated)
    GET  /api/heatmap?key=K&window=S   a profile's heat map (revolutions x position) of the last S s
    GET  /api/stats        connected browsers, their queue overflows, bus drops
    POST /api/ack          {"alarm": NAME | "all"} -> cmd/alarm/ack on the bus, and its reply

The ack is the only request that writes anything to the kiln side. It must be a JSON POST
from this page's own origin: a browser does not send a cross-site JSON POST without a CORS
preflight, which this server never grants, so another web site open in the operator's browser
cannot acknowledge alarms through it. On a loopback address every request must also name the
host as localhost, 127.0.0.1 or [::1]: a DNS-rebinding page (evil.example resolving to
127.0.0.1) is same-origin to itself, but its requests carry its own name. ``--read-only``
refuses acks altogether.

One thread per connection (ThreadingHTTPServer); only an ``/events`` thread waits on its
socket, with a send timeout, so a stuck browser costs one thread and never the push thread.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import mimetypes
import socket
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

from kilnd.apps.dashboard.bridge import MAX_ALARM_NAME
from kilnd.apps.dashboard.state import MAX_TREND_KEYS, MAX_WINDOW_S
from kilnd.bus.encoding import dumps

if TYPE_CHECKING:
    from kilnd.apps.dashboard.server import Dashboard

__all__ = ["DashboardHTTPServer", "Handler", "load_static", "sse_message"]

log = logging.getLogger("kilnd.apps.dashboard")

STATIC_DIR = Path(__file__).resolve().parent / "static"
KEEPALIVE_S = 15.0  # an SSE comment at least this often keeps proxies and the browser content
# Kernel send buffer of an event stream. Left to autotuning, Linux lets megabytes pile up for a
# browser that stopped reading before a write blocks; 256 KiB is seconds of updates (and far
# more than a LAN or WAN link needs in flight), so a stuck browser reaches its bounded queue and
# its send timeout soon, with little memory held.
SSE_SNDBUF = 256 * 1024
MAX_BODY = 4096
_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".png": "image/png",
    ".svg": "image/svg+xml",
}
_HEADERS = (
    ("X-Content-Type-Options", "nosniff"),
    ("Referrer-Policy", "no-referrer"),
    ("X-Frame-Options", "DENY"),  # nobody frames the ack button under a decoy
    (
        "Content-Security-Policy",
        "default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; frame-ancestors 'none'",
    ),
)


def load_static(root: Path = STATIC_DIR) -> dict[str, tuple[bytes, str]]:
    """URL path -> (content, content type) of every file under ``root``, read once: the server
    serves only these (no path from a request ever reaches the file system)."""
    files: dict[str, tuple[bytes, str]] = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            url = "/" + p.relative_to(root).as_posix()
            ctype = _TYPES.get(p.suffix) or mimetypes.guess_type(p.name)[0] or "text/plain; charset=utf-8"
            files[url] = (p.read_bytes(), ctype)
    if "/index.html" not in files:
        raise FileNotFoundError(f"{root}/index.html is missing (a broken installation?)")
    files["/"] = files["/index.html"]
    return files


def sse_message(obj: Any) -> bytes:
    return b"data: " + dumps(obj) + b"\n\n"


class DashboardHTTPServer(ThreadingHTTPServer):
    daemon_threads = True  # a browser's open stream must not keep the process alive
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], app: Dashboard) -> None:
        self.address_family = socket.AF_INET6 if ":" in address[0] else socket.AF_INET
        self.app = app
        super().__init__(address, Handler)
        self.loopback_only = _is_loopback(address[0])


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_LOCAL_NAMES = ("localhost", "127.0.0.1", "[::1]")


class Handler(BaseHTTPRequestHandler):
    server: DashboardHTTPServer
    server_version = "kilnd-dashboard"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("%s %s", self.address_string(), format % args)

    # -- responses -----------------------------------------------------------------------------
    def _headers(
        self,
        status: int,
        ctype: str,
        length: int | None = None,
        cache: bool = False,
        extra: tuple[tuple[str, str], ...] = (),
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        for k, v in extra:
            self.send_header(k, v)
        if length is not None:
            self.send_header("Content-Length", str(length))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        for k, v in _HEADERS:
            self.send_header(k, v)
        self.end_headers()

    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False) -> None:
        self._headers(status, ctype, len(body), cache)
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, dumps(obj), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"ok": False, "error": message})

    # -- GET -----------------------------------------------------------------------------------
    def do_HEAD(self) -> None:
        self.do_GET()

    def _host_ok(self) -> bool:
        if not self.server.loopback_only:
            return True  # reachable under names this server cannot know (see --listen)
        host = self.headers.get("Host", "")
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if name in _LOCAL_NAMES:
            return True
        self._error(403, f"unexpected Host {host!r}: this dashboard answers to localhost only")
        return False

    def do_GET(self) -> None:
        if not self._host_ok():
            return
        url = urlsplit(self.path)
        app = self.server.app
        if url.path == "/events":
            return self._events()
        if url.path == "/api/snapshot":
            return self._json(200, app.state.snapshot())
        if url.path == "/api/trend":
            return self._trend(parse_qs(url.query))
        if url.path == "/api/heatmap":
            return self._heatmap(parse_qs(url.query))
        if url.path == "/api/stats":
            return self._json(200, {"clients": app.hub.stats(), "bus": app.state.bus, "read_only": app.read_only})
        f = app.static.get(url.path)
        if f is None:
            return self._error(404, f"no such page: {url.path}")
        self._send(200, f[0], f[1], cache=url.path.startswith("/vendor/"))

    def _trend(self, query: dict[str, list[str]]) -> None:
        keys = query.get("key", [])
        if not keys:
            return self._error(400, "give at least one key=SIGNAL")
        if len(keys) > MAX_TREND_KEYS:
            return self._error(400, f"at most {MAX_TREND_KEYS} keys per request, got {len(keys)}")
        try:
            window = float(query.get("window", ["600"])[0])
        except ValueError:
            return self._error(400, "window must be a number of seconds")
        if not (0 < window <= MAX_WINDOW_S and math.isfinite(window)):
            return self._error(400, f"window must be in (0, {MAX_WINDOW_S:g}] seconds")
        self._json(200, self.server.app.state.trend(keys, window))

    def _heatmap(self, query: dict[str, list[str]]) -> None:
        key = (query.get("key") or [""])[0]
        try:
            window = float(query.get("window", ["7200"])[0])
        except ValueError:
            return self._error(400, "window must be a number of seconds")
        if not (0 < window <= MAX_WINDOW_S and math.isfinite(window)):
            return self._error(400, f"window must be in (0, {MAX_WINDOW_S:g}] seconds")
        heat = self.server.app.state.heatmap(key, window)
        if heat is None:
            return self._error(404, f"no profile {key!r} on the bus")
        self._json(200, heat)

    def _events(self) -> None:
        app = self.server.app
        client = app.hub.add(self.address_string())
        if client is None:
            return self._error(503, "too many dashboard clients")
        try:
            # no buffering in a reverse proxy (nginx honours this header), or updates arrive in lumps
            self._headers(200, "text/event-stream", extra=(("X-Accel-Buffering", "no"),))
            self.wfile.write(b"retry: 2000\n\n")  # the browser reconnects 2 s after a drop
            self.wfile.flush()
            self.connection.settimeout(app.send_timeout_s)
            self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SSE_SNDBUF)
            while not client.closed:
                resync, items = client.take(KEEPALIVE_S)
                if resync:  # first message, or this browser fell behind: the whole picture
                    items = [sse_message(app.state.snapshot())]
                if not items:
                    if client.closed:
                        break
                    items = [b": keepalive\n\n"]
                self.wfile.write(b"".join(items))
                self.wfile.flush()
                client.sent += len(items)
        except OSError:  # the browser went away, or its socket stayed full past the timeout
            pass
        finally:
            app.hub.remove(client)

    # -- POST ----------------------------------------------------------------------------------
    def do_POST(self) -> None:
        if not self._host_ok():
            return
        url = urlsplit(self.path)
        if url.path != "/api/ack":
            return self._error(404, f"no such endpoint: POST {url.path}")
        app = self.server.app
        origin = self.headers.get("Origin")
        host = self.headers.get("Host", "")
        if origin is not None and urlsplit(origin).netloc != host:
            return self._error(403, f"cross-origin request from {origin} refused")
        if self.headers.get_content_type() != "application/json":
            return self._error(415, "the body must be JSON (Content-Type: application/json)")
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            return self._error(400, "bad Content-Length")
        if not 0 < length <= MAX_BODY:
            return self._error(413 if length > MAX_BODY else 400, f"the body must be 1..{MAX_BODY} bytes, got {length}")
        try:
            body = json.loads(self.rfile.read(length))
        except (ValueError, UnicodeDecodeError):
            return self._error(400, "the body is not valid JSON")
        alarm = body.get("alarm") if isinstance(body, dict) else None
        if not isinstance(alarm, str) or not alarm.strip() or len(alarm) > MAX_ALARM_NAME:
            return self._error(
                400, f'the body must be {{"alarm": NAME or "all"}}, a name of 1..{MAX_ALARM_NAME} characters'
            )
        if app.read_only:
            return self._error(403, "this dashboard is read-only (started with --read-only)")
        result = app.bridge.ack(alarm.strip(), source=f"http {self.address_string()}")
        self._json(HTTPStatus.OK if result["ok"] else HTTPStatus.GATEWAY_TIMEOUT, result)
