"""The historian's database writer: batches from the backlog into ``kilnd.samples`` by binary COPY,
exactly once, with the partitions and the retention kept up.

One thread, one connection (``synchronous_commit=on``: a commit is on disk before its batch is forgotten).
Each transaction copies the rows of one or more batches (up to
``max_rows``) and records their ids in ``kilnd.batches``; a batch whose outcome is unknown (the
connection broke during a commit, or it comes from the spool of an earlier run) is first looked
up there, so a retry never stores it twice. While the database is down or refuses the schema,
the writer retries with a back-off (1 s doubling to 10 s) and the batches wait in the backlog
(memory, then the spool). A batch the server refuses for its data (not for the connection) is
written row by row, and the rows it still refuses are counted as rejected.

Every hour (and at each connect): partitions for yesterday to the day after tomorrow, the
partitions older than the retention dropped, and ``kilnd.batches`` pruned to a week. DDL runs
with a 2 s lock timeout, so a long query never makes the writer wait long (it retries).
"""

from __future__ import annotations

import logging
import threading
import time
from datetime import date, timedelta
from typing import Any

import psycopg
from psycopg.types.json import Jsonb

from kilnd.apps.historian.spool import Backlog, Batch
from kilnd.tools.pg_schema import (
    COPY_COLUMNS,
    COPY_TYPES,
    SCHEMA,
    SchemaError,
    add_signals,
    check_schema,
    create_partition,
    day_of,
    drop_partitions_before,
    load_signal_ids,
    partition_days,
    to_datetime,
)

__all__ = ["Writer", "connect"]

log = logging.getLogger("kilnd.apps.historian")

MAINTENANCE_S = 3600.0
BATCHES_KEPT_DAYS = 7
_COPY = f"COPY {SCHEMA}.samples ({', '.join(COPY_COLUMNS)}) FROM STDIN (FORMAT BINARY)"
_INSERT = f"INSERT INTO {SCHEMA}.samples ({', '.join(COPY_COLUMNS)}) VALUES (%s, %s, %s, %s, %s, %s, %s)"


def connect(url: str, connect_timeout: float, application_name: str, **kw: Any) -> psycopg.Connection:
    """A connection in autocommit mode (transactions are explicit); OperationalError if none."""
    return psycopg.connect(
        url,
        autocommit=True,
        connect_timeout=max(2, round(connect_timeout)),  # libpq's minimum is 2 s
        application_name=application_name,
        **kw,
    )


def _message(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300] or type(exc).__name__


class Writer(threading.Thread):
    def __init__(
        self,
        url: str,
        backlog: Backlog,
        name: str,
        retention_days: float = 0.0,
        max_rows: int = 50_000,
        connect_timeout: float = 5.0,
        clock: Any = time.time,
    ) -> None:
        super().__init__(name="historian-writer", daemon=True)
        self.url = url
        self.backlog = backlog
        self.writer_name = name
        self.retention_days = retention_days
        self.max_rows = max_rows
        self.connect_timeout = connect_timeout
        self._clock = clock
        self._conn: psycopg.Connection | None = None
        self._ids: dict[str, int] = {}
        self._days: set[date] = set()
        self._next_maintenance = 0.0
        self._stop_event = threading.Event()
        self._idle = threading.Event()
        self._lock = threading.Lock()
        # counters (read by the status thread)
        self.rows = 0
        self.batches = 0
        self.duplicates = 0  # rows of batches found committed already (not stored again)
        self.expired = 0  # rows older than the retention (not stored)
        self.rejected = 0  # rows the server refused for their data
        self.commit_s = 0.0  # duration of the last transaction
        self.newest_ts: float | None = None  # the newest sample time committed
        self.state = "connecting"
        self.dropped_partitions: list[str] = []

    # -- the thread ----------------------------------------------------------------------------
    def run(self) -> None:
        backoff = 1.0
        while not self._stop_event.is_set():
            batches = self.backlog.take(self.max_rows, timeout=0.5)
            if batches:
                self._idle.clear()
            else:
                self._idle.set()
            try:
                conn = self._connection()
                if time.monotonic() >= self._next_maintenance:
                    self._maintain(conn)
                if batches:
                    self._write(conn, batches)
                    self.backlog.done(batches)
                backoff = 1.0
            except (psycopg.OperationalError, psycopg.InterfaceError, psycopg.InternalError) as exc:
                self._lost(batches, f"down: {_message(exc)}")
                self._stop_event.wait(backoff)
                backoff = min(2 * backoff, 10.0)
            except SchemaError as exc:
                self._lost(batches, f"schema: {exc}")
                self._stop_event.wait(10.0)
        self._close()

    def _lost(self, batches: list[Batch], state: str) -> None:
        for b in batches:
            b.uncertain = True  # the commit may have happened: look it up before writing it again
        if state != self.state:
            log.warning("database %s", state)
        self.state = state
        self._close()

    def _close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:
                pass
            self._conn = None

    def stop(self, timeout: float = 5.0) -> None:
        self._stop_event.set()
        self.join(timeout)

    def drain(self, timeout: float) -> bool:
        """Wait until the backlog's memory is written (True) or ``timeout`` passes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.backlog.stats()
            if not st["memory_batches"] and self._idle.is_set():
                return True
            time.sleep(0.05)
        return False

    # -- the connection --------------------------------------------------------------------------
    def _connection(self) -> psycopg.Connection:
        if self._conn is not None and not self._conn.closed:
            return self._conn
        self._conn = None
        # A commit must be durable before its batch leaves the spool, whatever the server's
        # default (synchronous_commit=off loses the last commits in a crash).
        conn = connect(self.url, self.connect_timeout, "kilnd-historian", options="-c synchronous_commit=on")
        try:
            check_schema(conn)
            self._ids = load_signal_ids(conn)
            self._days = partition_days(conn)
        except BaseException:
            conn.close()
            raise
        self._conn = conn
        self._next_maintenance = 0.0
        if self.state != "ok":
            log.info("database connected (%d signals, %d partitions)", len(self._ids), len(self._days))
        self.state = "ok"
        return conn

    def _maintain(self, conn: psycopg.Connection) -> None:
        try:
            self._maintain_now(conn)
        except psycopg.errors.LockNotAvailable:
            # a long query holds kilnd.samples: the partitions and the retention can wait, the
            # writes cannot (the partitions are made days ahead)
            log.warning("maintenance: kilnd.samples is busy (lock timeout); retrying in a minute")
            self._next_maintenance = time.monotonic() + 60.0

    def _maintain_now(self, conn: psycopg.Connection) -> None:
        today = day_of(self._clock())
        with conn.transaction():
            conn.execute("SET LOCAL lock_timeout = '2s'")
            for d in range(-1, 3):
                day = today + timedelta(days=d)
                if day not in self._days:
                    create_partition(conn, day)
                    self._days.add(day)
            if self.retention_days > 0:
                cutoff = day_of(self._clock() - self.retention_days * 86400.0)
                dropped = drop_partitions_before(conn, cutoff)
                if dropped:
                    log.info("retention %g days: dropped %s", self.retention_days, ", ".join(dropped))
                    self.dropped_partitions += dropped
                    self._days = {d for d in self._days if d >= cutoff}
            conn.execute(
                f"DELETE FROM {SCHEMA}.batches WHERE committed_at < now() - make_interval(days => %s)",
                (BATCHES_KEPT_DAYS,),
            )
        self._next_maintenance = time.monotonic() + MAINTENANCE_S

    # -- writing ---------------------------------------------------------------------------------
    def _write(self, conn: psycopg.Connection, batches: list[Batch]) -> None:
        t0 = time.monotonic()
        keys = {r[0] for b in batches for r in b.rows} - self._ids.keys()
        if keys:
            self._ids.update(add_signals(conn, keys))
        cutoff = self._clock() - self.retention_days * 86400.0 if self.retention_days > 0 else None
        days = {day_of(r[1]) for b in batches for r in b.rows if cutoff is None or r[1] >= cutoff}
        self._partitions(conn, days)
        try:
            stored, newest = self._copy(conn, batches, cutoff, each=False)
        except psycopg.errors.CheckViolation:
            # a partition went missing under us (dropped by hand?): look again, then retry
            self._days = partition_days(conn)
            self._partitions(conn, days)
            stored, newest = self._copy(conn, batches, cutoff, each=False)
        except (psycopg.DataError, psycopg.IntegrityError) as exc:
            log.warning("a batch was refused (%s); writing it row by row", _message(exc))
            stored, newest = self._copy(conn, batches, cutoff, each=True)
        with self._lock:
            self.rows += stored
            self.batches += len(batches)
            self.commit_s = time.monotonic() - t0
            if newest is not None and (self.newest_ts is None or newest > self.newest_ts):
                self.newest_ts = newest

    def _partitions(self, conn: psycopg.Connection, days: set[date]) -> None:
        missing = days - self._days
        if not missing:
            return
        with conn.transaction():
            conn.execute("SET LOCAL lock_timeout = '2s'")
            for day in sorted(missing):
                create_partition(conn, day)
        self._days |= missing

    def _copy(
        self, conn: psycopg.Connection, batches: list[Batch], cutoff: float | None, each: bool
    ) -> tuple[int, float | None]:
        ids = self._ids
        stored = 0
        newest: float | None = None
        with conn.transaction():
            uncertain = [b.id for b in batches if b.uncertain]
            done: set[str] = set()
            if uncertain:
                rows = conn.execute(
                    f"SELECT id::text FROM {SCHEMA}.batches WHERE id = ANY(%s::uuid[])", (uncertain,)
                ).fetchall()
                done = {r[0] for r in rows}
            todo = [b for b in batches if b.id not in done]
            dup = sum(len(b) for b in batches if b.id in done)
            expired = 0
            with conn.cursor() as cur:
                if not each:
                    with cur.copy(_COPY) as cp:
                        cp.set_types(list(COPY_TYPES))
                        for b in todo:
                            for key, ts, value, quality, unit, std, extra in b.rows:
                                if cutoff is not None and ts < cutoff:
                                    expired += 1
                                    continue
                                cp.write_row((ids[key], to_datetime(ts), value, quality, unit, std, extra))
                                stored += 1
                                if newest is None or ts > newest:
                                    newest = ts
                else:
                    for b in todo:
                        for key, ts, value, quality, unit, std, extra in b.rows:
                            if cutoff is not None and ts < cutoff:
                                expired += 1
                                continue
                            try:
                                with conn.transaction():
                                    cur.execute(
                                        _INSERT,
                                        (
                                            ids[key],
                                            to_datetime(ts),
                                            value,
                                            quality,
                                            unit,
                                            std,
                                            None if extra is None else Jsonb(extra),
                                        ),
                                    )
                            except (psycopg.DataError, psycopg.IntegrityError) as exc:
                                self.rejected += 1
                                log.warning("%s at %r: refused by the database: %s", key, ts, _message(exc))
                                continue
                            stored += 1
                            if newest is None or ts > newest:
                                newest = ts
                if todo:
                    cur.executemany(
                        f"INSERT INTO {SCHEMA}.batches (id, writer, rows) VALUES (%s::uuid, %s, %s)",
                        [(b.id, self.writer_name, len(b)) for b in todo],
                    )
        with self._lock:
            self.duplicates += dup
            self.expired += expired
        return stored, newest

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return {
                "rows": self.rows,
                "batches": self.batches,
                "duplicates": self.duplicates,
                "expired": self.expired,
                "rejected": self.rejected,
                "commit_s": round(self.commit_s, 4),
                "newest_ts": self.newest_ts,
                "db": self.state,
            }
