"""``kilnd dashboard``: serve a live web page of a kilnd daemon's bus.

    kilnd dashboard [--listen HOST:PORT] [--connect EP ...] [--prefix P | --kilns KEYEXPR]
                    [--history RECORDING ...] [--column-map FILE.toml] [--mode peer|client] [--scout]
                    [--zenoh-config FILE] [--read-only] [--hot-spot C]

It joins the Zenoh network like ``kilnd tail`` (connects to ``tcp/127.0.0.1:7447``, where a
local daemon listens, unless given ``--connect``), so the daemon may run on another machine.
It listens on 127.0.0.1:8050 by default: only this machine's browsers reach it. Another
``--listen`` host (``0.0.0.0:8050``) exposes the page, and its alarm acknowledge, to the
network; ``--read-only`` refuses acknowledges.

With ``--prefix P`` it shows that one kiln; without it, every kiln it sees under ``--kilns``
(default ``kiln/**``): an overview tile per kiln at ``/`` and each kiln's page at ``/<prefix>/``
(:mod:`.plant`). A trend zoomed out past what the page holds is completed from the plant's
historian, when one answers (:mod:`.plant_history`).

Threads: zenoh's callbacks queue raw samples (:mod:`.bridge`); one push thread drains them
every 0.25 s into the state, and broadcasts what changed to the browsers' bounded queues
(:mod:`.hub`); one HTTP thread per connection (:mod:`.web`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

from kilnd.apps.dashboard.profiles import HOT_SPOT_C
from kilnd.tools.common import Tool, ToolError, add_bus_options, bus_settings, positive_float, run

if TYPE_CHECKING:
    from kilnd.apps.dashboard.state import DashboardState

__all__ = ["Dashboard", "main", "build_parser", "parse_listen", "DEFAULT_LISTEN"]

log = logging.getLogger("kilnd.apps.dashboard")

DEFAULT_LISTEN = "127.0.0.1:8050"
DEFAULT_KILNS = "kiln/**"
PUSH_INTERVAL_S = 0.25
BUS_POLL_S = 1.0


class Dashboard:
    """The running dashboard: state, bus bridge, browser hub, HTTP server and push thread."""

    def __init__(
        self,
        session: Any,
        state: DashboardState,
        listen: tuple[str, int] = ("127.0.0.1", 8050),
        *,
        read_only: bool = False,
        push_interval_s: float = PUSH_INTERVAL_S,
        send_timeout_s: float = 10.0,
    ) -> None:
        from kilnd.apps.dashboard.bridge import Bridge
        from kilnd.apps.dashboard.hub import Hub
        from kilnd.apps.dashboard.web import DashboardHTTPServer, load_static

        prefix = state.prefix
        self.prefix = prefix
        self.read_only = read_only
        self.push_interval_s = push_interval_s
        self.send_timeout_s = send_timeout_s
        self.state = state  # may hold preloaded history already
        self.hub = Hub()
        self.bridge = Bridge(session, prefix, self.state)
        self.static = load_static()
        self.http = DashboardHTTPServer(listen, self)  # OSError: address in use, bad host
        self._stop = threading.Event()
        self._served = threading.Event()  # serve_forever() was entered
        self._pusher = threading.Thread(target=self._push_loop, name="dashboard-push", daemon=True)

    @property
    def url(self) -> str:
        host, port = self.http.server_address[:2]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/"

    def start(self) -> None:
        """Subscribe and start pushing (serving is :meth:`serve_forever`'s)."""
        self.bridge.start()
        self._pusher.start()

    def _push_loop(self) -> None:
        from kilnd.apps.dashboard.web import sse_message

        next_poll = 0.0
        deadline = time.monotonic()
        while not self._stop.is_set():
            try:
                batch = self.bridge.drain()
                if batch:
                    self.state.ingest(batch)
                now = time.monotonic()
                if now >= next_poll:
                    self.bridge.poll()
                    next_poll = now + BUS_POLL_S
                msg = self.state.take_update()
                if msg is not None:
                    self.hub.broadcast(sse_message(msg))
            except Exception:  # a bug here must not silently freeze every browser
                log.exception("dashboard push failed")
            # a fixed grid, so that a slow ingest does not stretch the interval
            deadline += self.push_interval_s
            delay = deadline - time.monotonic()
            if delay < 0:
                deadline = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def serve_forever(self) -> None:
        self._served.set()
        self.http.serve_forever(poll_interval=0.25)

    def serve_in_thread(self) -> threading.Thread:
        """Serve from a background thread (tests; embedding); :meth:`close` stops it."""
        t = threading.Thread(target=self.serve_forever, name="dashboard-http", daemon=True)
        t.start()
        self._served.wait(5.0)
        return t

    def close(self) -> None:
        self._stop.set()
        self.hub.close()  # wakes every /events thread, which then returns
        if self._served.is_set():
            # returns at once when serve_forever already ended (e.g. by Ctrl-C); without a
            # serve_forever ever entered it would wait forever, hence the flag
            self.http.shutdown()
        self.http.server_close()
        self.bridge.close()
        if self._pusher.is_alive():
            self._pusher.join(2.0)


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``[V6]:PORT`` or ``PORT`` (on 127.0.0.1) -> (host, port)."""
    s = text.strip()
    if s.isdigit():
        host, port_s = "127.0.0.1", s
    elif s.startswith("["):
        host, sep, port_s = s[1:].partition("]:")
        if not sep:
            raise argparse.ArgumentTypeError(f"{text!r}: an IPv6 address is written [ADDR]:PORT")
    else:
        host, sep, port_s = s.rpartition(":")
        if not sep or not host:
            raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT (e.g. 127.0.0.1:8050)")
        if ":" in host:
            raise argparse.ArgumentTypeError(f"{text!r}: write an IPv6 address as [ADDR]:PORT")
    if not port_s.isdigit() or not 0 <= int(port_s) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: the port must be 0..65535")
    return host, int(port_s)


def build_parser(prog: str = "kilnd dashboard") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Serve a live web dashboard of a kilnd daemon's bus.")
    p.add_argument(
        "--listen",
        "-l",
        type=parse_listen,
        default=parse_listen(DEFAULT_LISTEN),
        metavar="HOST:PORT",
        help=f"where the web page is served (default {DEFAULT_LISTEN}: this machine only; "
        "another host, e.g. 0.0.0.0:8050, exposes the page and its alarm acknowledge "
        "to the network)",
    )
    add_bus_options(p)
    p.add_argument(
        "--prefix",
        default=None,
        metavar="P",
        help="show this one kiln: the daemon's key prefix ([zenoh] prefix, e.g. kiln/lab); "
        "default: every kiln seen under --kilns",
    )
    p.add_argument(
        "--kilns",
        default=DEFAULT_KILNS,
        metavar="KEYEXPR",
        help=f"where the plant's kilns are found without --prefix (default {DEFAULT_KILNS})",
    )
    p.add_argument(
        "--history",
        nargs="+",
        default=[],
        metavar="RECORDING",
        help="kilnd recordings (CSV, as `kilnd record` writes) to preload the trends with",
    )
    p.add_argument(
        "--column-map",
        metavar="FILE.toml",
        help="column map for recordings with other column names (as for kilnd replay)",
    )
    p.add_argument("--read-only", action="store_true", help="refuse alarm acknowledges: the page only shows")
    p.add_argument(
        "--hot-spot",
        type=positive_float,
        default=HOT_SPOT_C,
        metavar="C",
        help=f"shell temperature from which the kiln strip marks a hot spot (default {HOT_SPOT_C:g} degC)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd dashboard", lambda tool: _main(args, tool))


def _main(args: argparse.Namespace, tool: Tool) -> int:
    from kilnd.apps.dashboard.history import load_history
    from kilnd.apps.dashboard.plant_history import HistoryFill, StateWithHistory
    from kilnd.apps.dashboard.state import DashboardState
    from kilnd.bus.session import open_session
    from kilnd.loop.logs import setup_logging
    from kilnd.tools.csv_format import load_column_map

    settings = bus_settings(args)
    if not logging.getLogger().handlers:  # `kilnd dashboard` has set it up already
        setup_logging("INFO")
    state = DashboardState(settings.prefix, hot_c=args.hot_spot)
    # Read before joining the bus: a bad file is a quick, clear error, not a half-started page.
    cmap = load_column_map(args.column_map) if args.column_map else None
    loaded = load_history(state, args.history, cmap) if args.history else []
    if args.prefix is None:
        if args.history:
            raise ToolError("--history needs --prefix (the kiln the recordings are of)")
        return _plant(args, tool, settings)
    prefix = settings.prefix
    session = open_session(settings)
    try:
        history = HistoryFill(session)
        try:
            dash = Dashboard(session, StateWithHistory(state, history), args.listen, read_only=args.read_only)
        except OSError as exc:
            host, port = args.listen
            raise ToolError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        for info in loaded:
            log.info("history %s: %d signals, %d rows", info["path"], info["signals"], info["rows"])
        _serve(dash, history, args, tool, settings, f"prefix {prefix}", plural=False)
    finally:
        session.close()
    return 0


def _plant(args: argparse.Namespace, tool: Tool, settings: Any) -> int:
    """Every kiln under --kilns (kilnd.apps.dashboard.plant)."""
    from kilnd.apps.dashboard.plant import PlantDashboard
    from kilnd.apps.dashboard.plant_history import HistoryFill
    from kilnd.bus.session import open_session
    from kilnd.tools.common import check_keyexpr

    check_keyexpr(args.kilns)
    session = open_session(settings)
    try:
        history = HistoryFill(session)
        try:
            dash = PlantDashboard(session, args.listen, kilns=args.kilns, read_only=args.read_only, history=history)
        except OSError as exc:
            host, port = args.listen
            raise ToolError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        _serve(dash, history, args, tool, settings, f"kilns {args.kilns}", plural=True)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())


def _serve(
    dash: Any, history: Any, args: argparse.Namespace, tool: Tool, settings: Any, scope: str, plural: bool
) -> None:
    """Start the page(s), say where (and warn when the network reaches them without a login),
    serve until Ctrl-C or SIGTERM, then close them and their history."""
    dash.start()
    where = ", ".join(settings.connect) or (f"config {args.zenoh_config}" if args.zenoh_config else "scouting")
    sys.stdout.write(f"kilnd dashboard: {dash.url}  (bus {where}, {scope}{', read-only' if args.read_only else ''})\n")
    sys.stdout.flush()
    if not dash.http.loopback_only:
        what = {
            (False, True): "the page is",
            (False, False): "the page and its alarm acknowledge are",
            (True, True): "the pages are",
            (True, False): "the pages and their alarm acknowledge are",
        }[plural, args.read_only]
        tool.say(
            f"warning: listening on {args.listen[0]}: {what} reachable from the network without "
            "authentication (put it behind a reverse proxy with TLS and login"
            f"{'' if args.read_only else ', or use --read-only'})"
        )

    def _term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _term)
    try:
        dash.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        dash.close()
        history.close()
