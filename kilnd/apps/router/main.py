"""``kilnd router``: a Zenoh router for the plant network.

    kilnd router [--listen EP ...] [--zenoh-config FILE] [--prefix P] [--kilns KEYEXPR]
                 [--stats-interval S] [--scout] [--duration S]

A router in zenoh's sense (``mode: "router"``, the ``eclipse-zenoh`` package's; the standalone
``zenohd`` would do the same job): kiln PCs, the historian, dashboards and OPC UA gateways
connect to it and it routes between them. It listens on ``tcp/0.0.0.0:7447`` unless told
otherwise (``--listen``, or the ``listen`` of a ``--zenoh-config`` file: TLS, mutual TLS and
access control are that file's, as for the daemon; ``config/zenoh/router-tls.json5`` is the
plant's example). Fields given on the command line override the file; the mode is always router.

On the bus it has its own liveliness token ``{prefix}/status/alive`` and publishes its statistics
on ``{prefix}/status/router`` every ``--stats-interval`` (:mod:`kilnd.apps.router.stats`). Under
systemd it reports readiness once it listens, and watchdog pings while it runs.

Zenoh routes between a router's clients, and between its clients and its peers, but not between
two peers through it (they are expected to reach each other directly): behind a router, give
every subscriber ``--mode client`` (docs/plant.md).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from typing import Any

from kilnd.tools.common import DEFAULT_KEYEXPR, Tool, ToolError, check_keyexpr, positive_float, run

__all__ = ["DEFAULT_LISTEN", "DEFAULT_PREFIX", "build_parser", "main"]

log = logging.getLogger("kilnd.apps.router")

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_PREFIX = "plant/router"


def build_parser(prog: str = "kilnd router") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Run a Zenoh router for the plant network: kiln PCs, the historian, dashboards "
        "and OPC UA gateways connect to it.",
    )
    p.add_argument(
        "--listen",
        "-l",
        action="append",
        default=[],
        metavar="EP",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN}, or the --zenoh-config file's)",
    )
    p.add_argument(
        "--zenoh-config",
        "-c",
        metavar="FILE",
        help="zenoh JSON5 config (TLS, mutual TLS, access control; e.g. config/zenoh/router-tls.json5); "
        "--listen overrides its endpoints",
    )
    p.add_argument(
        "--prefix",
        default=DEFAULT_PREFIX,
        metavar="P",
        help=f"key prefix of the router's own liveliness and statistics (default {DEFAULT_PREFIX})",
    )
    p.add_argument(
        "--kilns",
        default=DEFAULT_KEYEXPR,
        metavar="KEYEXPR",
        help=f"where the kilns' status/alive tokens are counted (default {DEFAULT_KEYEXPR})",
    )
    p.add_argument(
        "--stats-interval", type=positive_float, default=1.0, metavar="S", help="statistics period (default 1 s)"
    )
    p.add_argument(
        "--scout",
        action="store_true",
        help="answer multicast scouting (off by default: it sends UDP multicast on every interface)",
    )
    p.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds (tests)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd router", lambda tool: _main(args, tool))


def _settings(args: argparse.Namespace) -> Any:
    from kilnd.bus.settings import ClientSettingsError
    from kilnd.config.zenoh import ZenohSettings

    fields: dict[str, Any] = {"mode": "router", "multicast_scouting": bool(args.scout)}
    if args.listen:
        fields["listen"] = args.listen
    elif not args.zenoh_config:
        fields["listen"] = [DEFAULT_LISTEN]
    if args.zenoh_config:
        fields["config_file"] = args.zenoh_config
    try:
        return ZenohSettings(prefix=args.prefix.strip("/"), **fields)
    except ValueError as exc:
        errors = exc.errors() if hasattr(exc, "errors") else []
        first = errors[0] if errors else None
        field = str(first["loc"][0]) if first and first["loc"] else ""
        flag = {"listen": "--listen", "prefix": "--prefix", "config_file": "--zenoh-config"}.get(field, field)
        raise ClientSettingsError(f"{flag}: {first['msg'] if first else exc}") from None


def _main(args: argparse.Namespace, tool: Tool) -> int:
    import zenoh

    from kilnd.apps.router.stats import kilns_alive, router_stats
    from kilnd.bus.encoding import dumps
    from kilnd.bus.errors import BusError, zenoh_message
    from kilnd.bus.session import declare_alive, open_session
    from kilnd.loop.notify import Notifier

    check_keyexpr(args.kilns)
    settings = _settings(args)
    prefix = settings.prefix
    session = open_session(settings)
    started = time.monotonic()
    stop = threading.Event()
    notify = Notifier()

    def _stop(signum: int, frame: Any) -> None:
        stop.set()

    main_thread = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)} if main_thread else {}
    try:
        try:
            token = declare_alive(session, prefix)
            pub = session.declare_publisher(
                f"{prefix}/status/router",
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot declare {prefix}/status/*: {zenoh_message(exc)}") from None
        zid = str(session.info.zid())
        listen = list(settings.listen) or _file_listen(args.zenoh_config)
        sys.stdout.write(f"kilnd router: zid {zid}, listening on {', '.join(listen)}, status on {prefix}/status/*\n")
        sys.stdout.flush()
        notify.ready(f"listening on {', '.join(listen)}")
        deadline = None if args.duration is None else time.monotonic() + args.duration
        interval = args.stats_interval
        if notify.watchdog_s is not None:
            interval = min(interval, notify.watchdog_s / 3)
        next_at = time.monotonic()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                info = session.info
                transports = [(str(t.zid), str(t.whatami)) for t in info.transports()]
                links = [(str(lk.zid), lk.dst, lk.auth_identifier) for lk in info.links()]
                tokens = [str(r.ok.key_expr) for r in session.liveliness().get(args.kilns, timeout=0.5) if r.ok]
                stats = router_stats(
                    zid, listen, time.monotonic() - started, transports, links, kilns_alive(tokens, prefix), time.time()
                )
                pub.put(dumps(stats))
            except zenoh.ZError as exc:  # the session is closing
                log.debug("statistics: %s", zenoh_message(exc))
            notify.watchdog()
            next_at += interval
            stop.wait(max(0.0, next_at - time.monotonic()))
        notify.stopping()
        del token
    except BusError as exc:
        raise ToolError(str(exc)) from None
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()  # without it a process with zenoh callbacks can hang at exit
        notify.close()
    return 0


def _file_listen(path: str | None) -> list[str]:
    """The listen endpoints a zenoh config file gives (for the statistics)."""
    import json

    import zenoh

    try:
        value = json.loads(zenoh.Config.from_file(path).get_json("listen/endpoints")) if path else []
    except (zenoh.ZError, ValueError, TypeError):
        return []
    if isinstance(value, dict):  # per-mode endpoints, {"router": [...], ...}
        value = value.get("router", [])
    return [str(v) for v in value] if isinstance(value, list) else []


if __name__ == "__main__":
    sys.exit(main())
