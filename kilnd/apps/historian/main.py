"""``kilnd historian``: store every sample on the bus in PostgreSQL, and answer history queries.

    kilnd historian --db postgresql://USER@HOST/DB [KEYEXPR] [--connect EP ...] [--mode client|peer]
                    [--zenoh-config FILE] [--init] [--prefix P] [--spool DIR] [--spool-max-mb N]
                    [--retention-days D] [--max-replies N] [--query-workers N] [--no-queries]

``--init`` creates the schema (or migrates it to this kilnd's version) and exits; the historian
itself refuses a database without it. It subscribes to KEYEXPR (default ``kiln/**``) in zenoh
client mode (the plant's router; ``--mode peer`` to reach a daemon without one) and stores each
sample (:mod:`kilnd.tools.pg_schema`): the callback only queues (:mod:`.intake`), a batcher
makes a batch every 0.5 s, a writer copies batches into the database (:mod:`.writer`). While the
database is down or slow the batches wait in a bounded spool on disk (:mod:`.spool`), written
when it is back, also after a restart. It answers ``_time`` queries on KEYEXPR (:mod:`.query`)
and publishes its status on ``{prefix}/status/historian`` every second, with a liveliness token
``{prefix}/status/alive``.

SIGTERM or Ctrl-C: the subscriber goes, what is queued is batched and written (5 s at most),
what could not be written goes to the spool; a SIGKILL loses what was in memory (the queue and
up to four batches: about two seconds of samples).
"""

from __future__ import annotations

import argparse
import fcntl
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from kilnd.tools.common import (
    DEFAULT_KEYEXPR,
    Tool,
    ToolError,
    add_bus_options,
    bus_settings,
    check_keyexpr,
    non_negative_float,
    positive_float,
    positive_int,
    run,
)

__all__ = ["build_parser", "default_spool_dir", "main"]

log = logging.getLogger("kilnd.apps.historian")

DEFAULT_PREFIX = "plant/historian"
STATUS_INTERVAL_S = 1.0
CONNECT_TIMEOUT_S = 5.0
STOP_DRAIN_S = 5.0


def default_spool_dir() -> Path:
    state = os.environ.get("STATE_DIRECTORY")  # systemd's StateDirectory=
    if state:
        return Path(state.split(":")[0]) / "spool"
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "kilnd" / "historian-spool"


def build_parser(prog: str = "kilnd historian") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Store every sample on the bus in PostgreSQL (batched, partitioned by day, spooled to "
        "disk while the database is away) and answer history queries (key?_time=[now(-1h)..]).",
    )
    p.add_argument(
        "keyexpr",
        nargs="?",
        default=DEFAULT_KEYEXPR,
        metavar="KEYEXPR",
        help=f"what to store and serve (default {DEFAULT_KEYEXPR})",
    )
    p.add_argument(
        "--db",
        required=True,
        metavar="URL",
        help="the database, postgresql://USER[:PASSWORD]@HOST[:PORT]/DB[?sslmode=...] (libpq's URL; "
        "a password is better in ~/.pgpass or PGPASSWORD)",
    )
    p.add_argument("--init", action="store_true", help="create or migrate the schema, then exit")
    add_bus_options(p, modes=("client", "peer"))
    for action in p._actions:  # a plant service: behind a router, a client (docs/plant.md)
        if action.dest == "mode":
            action.help = "zenoh mode (default client: the plant's router, or a daemon directly)"
    p.add_argument(
        "--prefix",
        default=DEFAULT_PREFIX,
        metavar="P",
        help=f"key prefix of the historian's own status and liveliness (default {DEFAULT_PREFIX}); "
        "also its name in kilnd.batches",
    )
    p.add_argument(
        "--spool",
        metavar="DIR",
        help="where batches wait while the database is away (default $STATE_DIRECTORY/spool under "
        "systemd, else ~/.local/state/kilnd/historian-spool)",
    )
    p.add_argument(
        "--spool-max-mb", type=positive_float, default=1024.0, metavar="MB", help="the spool's bound (default 1024)"
    )
    p.add_argument(
        "--retention-days",
        type=non_negative_float,
        default=90.0,
        metavar="D",
        help="drop the days older than this (whole days, hourly; 0: keep everything; default 90)",
    )
    p.add_argument(
        "--queue",
        type=positive_int,
        default=200_000,
        metavar="N",
        help="samples queued between the subscriber and the batcher (default 200000)",
    )
    p.add_argument("--batch-s", type=positive_float, default=0.5, metavar="S", help="batching interval (default 0.5 s)")
    p.add_argument(
        "--max-replies",
        type=positive_int,
        default=100_000,
        metavar="N",
        help="a history query that matches more is refused unless it gives _limit (default 100000)",
    )
    p.add_argument(
        "--query-workers", type=positive_int, default=4, metavar="N", help="queries answered at once (default 4)"
    )
    p.add_argument("--no-queries", action="store_true", help="store only: declare no queryable")
    p.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds (tests)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run("kilnd historian", lambda tool: _main(args, tool))


def _psycopg() -> Any:
    try:
        import psycopg
    except ImportError:
        raise ToolError("kilnd historian needs psycopg: pip install 'kilnd[historian]'") from None
    return psycopg


def _check_url(url: str) -> None:
    if not url.startswith(("postgresql://", "postgres://")):
        raise ToolError(f"--db {url!r}: give a postgresql://USER@HOST/DB URL")


def _init(args: argparse.Namespace, tool: Tool) -> int:
    psycopg = _psycopg()
    from kilnd.apps.historian.writer import connect
    from kilnd.tools.pg_schema import SCHEMA, SchemaError, migrate, redact

    try:
        with connect(args.db, CONNECT_TIMEOUT_S, "kilnd-historian-init") as conn:
            before, after = migrate(conn)
    except psycopg.Error as exc:
        raise ToolError(f"cannot set up the schema in {redact(args.db)}: {' '.join(str(exc).split())}") from None
    except SchemaError as exc:
        raise ToolError(str(exc)) from None
    if before == after:
        tool.say(f"schema {SCHEMA} is at version {after} in {redact(args.db)}: nothing to do")
    else:
        tool.say(f"schema {SCHEMA} {'created' if before == 0 else 'migrated'} to version {after} in {redact(args.db)}")
    return 0


def _lock_spool(directory: Path) -> Any:
    """An exclusive lock on the spool directory, held for the process's life."""
    f = open(directory / ".lock", "w")  # kept open: the lock lives as long as the file
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise ToolError(f"spool {directory} is in use by another historian (give each its own --spool)") from None
    return f


def _first_check(args: argparse.Namespace, tool: Tool) -> None:
    """Refuse a database without the schema at once; a database that is not there is only
    noted (the historian spools until it is)."""
    psycopg = _psycopg()
    from kilnd.apps.historian.writer import connect
    from kilnd.tools.pg_schema import SchemaError, check_schema, redact

    try:
        with connect(args.db, CONNECT_TIMEOUT_S, "kilnd-historian") as conn:
            check_schema(conn)
    except SchemaError as exc:
        raise ToolError(f"{redact(args.db)}: {exc}") from None
    except psycopg.Error as exc:
        why = " ".join(str(exc).split())[:200]
        tool.note(f"database {redact(args.db)} not reachable ({why}); spooling until it is")


def _main(args: argparse.Namespace, tool: Tool) -> int:
    _check_url(args.db)
    if args.init:
        return _init(args, tool)
    _psycopg()
    import zenoh

    from kilnd.apps.historian.intake import Batcher, Intake
    from kilnd.apps.historian.query import HistoryServer
    from kilnd.apps.historian.spool import Backlog, Spool, SpoolError
    from kilnd.apps.historian.writer import Writer
    from kilnd.bus.errors import BusError, zenoh_message
    from kilnd.bus.publisher import SignalPublisher
    from kilnd.bus.session import declare_alive, open_session
    from kilnd.loop.notify import Notifier
    from kilnd.signals.names import check_key
    from kilnd.tools.pg_schema import redact

    check_keyexpr(args.keyexpr)
    try:
        prefix = check_key(args.prefix.strip("/"), "--prefix")
    except ValueError as exc:
        raise ToolError(str(exc)) from None
    if args.mode is None and not args.zenoh_config:
        args.mode = "client"
    settings = bus_settings(args)
    spool_dir = Path(args.spool) if args.spool else default_spool_dir()
    try:
        spool = Spool(spool_dir, int(args.spool_max_mb * 1024 * 1024))
    except SpoolError as exc:
        raise ToolError(str(exc)) from None
    lock = _lock_spool(spool_dir)
    _first_check(args, tool)

    backlog = Backlog(spool)
    if len(spool):
        size = f"{len(spool)} batches ({spool.bytes / 1e6:.1f} MB)"
        tool.note(f"{size} left in {spool_dir} by an earlier run: writing them")
    writer = Writer(args.db, backlog, prefix, args.retention_days, connect_timeout=CONNECT_TIMEOUT_S)
    writer.start()
    intake = Intake(args.queue, zenoh.SampleKind.DELETE)
    batcher = Batcher(intake, backlog, args.batch_s)
    batcher.start()

    stop = threading.Event()
    main_thread = threading.current_thread() is threading.main_thread()

    def _stop(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGTERM, signal.SIGINT)} if main_thread else {}
    notify = Notifier()
    session = None
    server = None
    try:
        session = _open(settings, stop, tool, open_session, BusError, notify)
        if session is None:  # stopped while waiting for the router: what the spool had is written
            _finish(None, batcher, writer, backlog, intake, spool_dir, tool)
            return 0
        try:
            sub = session.declare_subscriber(args.keyexpr, intake.on_sample)
            token = declare_alive(session, prefix)
            status = SignalPublisher(session, prefix)
            handle = status.declare("status/historian")
        except zenoh.ZError as exc:
            raise ToolError(f"cannot subscribe to {args.keyexpr}: {zenoh_message(exc)}") from None
        if not args.no_queries:
            server = HistoryServer(
                session, args.keyexpr, args.db, workers=args.query_workers, max_replies=args.max_replies
            )
            server.start()
        sys.stdout.write(
            f"kilnd historian: storing {args.keyexpr} in {redact(args.db)}"
            f"{'' if args.no_queries else ', answering _time queries'}; spool {spool_dir}; "
            f"status on {prefix}/status/historian\n"
        )
        sys.stdout.flush()
        notify.ready(f"storing {args.keyexpr}")
        deadline = None if args.duration is None else time.monotonic() + args.duration
        last_rows, last_t = writer.counters()["rows"], time.monotonic()
        next_at = time.monotonic()
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            now = time.monotonic()
            w = writer.counters()
            rate = (w["rows"] - last_rows) / max(now - last_t, 1e-6)
            last_rows, last_t = w["rows"], now
            status.put_json(handle, _status(intake, batcher, backlog, w, rate, server))
            notify.watchdog()
            next_at += STATUS_INTERVAL_S
            stop.wait(max(0.0, next_at - time.monotonic()))
        notify.stopping()
        _finish(sub, batcher, writer, backlog, intake, spool_dir, tool)
        del token
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if server is not None:
            server.close()
        if session is not None:
            session.close()
        notify.close()
        lock.close()
    return 0


def _finish(sub: Any, batcher: Any, writer: Any, backlog: Any, intake: Any, spool_dir: Path, tool: Tool) -> None:
    """Stop taking samples, batch what is queued, write what can be written in time, spool the rest."""
    if sub is not None:
        try:
            sub.undeclare()
        except Exception:  # the session is closing
            pass
    batcher.stop()
    if not writer.drain(STOP_DRAIN_S):
        log.warning("database not done within %.0f s: the rest goes to the spool", STOP_DRAIN_S)
    writer.stop()
    spilled = backlog.spill()
    if spilled:
        tool.note(f"{spilled} rows spooled to {spool_dir} for the next start")
    w = writer.counters()
    tool.say(
        f"stored {w['rows']} rows; received {intake.received}, dropped {intake.dropped + backlog.dropped}, "
        f"rejected {batcher.rejected + w['rejected']}"
    )


def _open(settings: Any, stop: threading.Event, tool: Tool, open_session: Any, bus_error: type, notify: Any) -> Any:
    """The session; while the only trouble is that the router cannot be reached yet, wait for it
    (the writer meanwhile empties the spool; systemd hears it is running). None if stopped while
    waiting."""
    said = False
    while True:
        try:
            return open_session(settings)
        except bus_error as exc:
            if "Unable to connect" not in str(exc):
                raise
            if not said:
                tool.note(f"{exc}; retrying every 2 s")
                notify.ready("waiting for the router")
                said = True
        notify.watchdog()
        if stop.wait(2.0):
            return None


def _status(intake: Any, batcher: Any, backlog: Any, w: dict[str, Any], rate: float, server: Any) -> dict[str, Any]:
    b = backlog.stats()
    now = time.time()
    pending = [t for t in (intake.oldest_rt(), b["oldest_rt"]) if t is not None]
    return {
        "rows": w["rows"],
        "rows_per_s": round(rate, 1),
        "received": intake.received,
        "lag_s": round(max(0.0, now - min(pending)), 3) if pending else 0.0,
        "queue": len(intake.queue),
        "memory_rows": b["memory_rows"],
        "spool": {
            "batches": b["spool_batches"],
            "bytes": b["spool_bytes"],
            "max_bytes": b["spool_max_bytes"],
            "corrupt": b["spool_corrupt"],
        },
        "dropped": {"queue": intake.dropped, "spool": b["dropped"]},
        "rejected": batcher.rejected + w["rejected"],
        "duplicates": w["duplicates"],
        "expired": w["expired"],
        "ignored": intake.ignored,
        "db": w["db"],
        "commit_s": w["commit_s"],
        "newest_ts": w["newest_ts"],
        "queries": server.counters() if server is not None else None,
        "ts": now,
    }


if __name__ == "__main__":
    sys.exit(main())
