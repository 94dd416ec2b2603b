"""History by query: the historian's queryable answers ``get("kiln/2/thermal/slice/3/t1_hat?_time=
[now(-1h)..]")`` from PostgreSQL, one reply per stored sample in time order (:mod:`.selector`).

zenoh runs a queryable's callbacks one at a time, so a slow query would hold up every other one:
the queryable has a channel instead, and ``workers`` threads take queries from it, each with its
own connection (a statement timeout bounds a query's time in the database). A reply carries the
sample's key, its payload as it was published (:func:`kilnd.tools.pg_schema.row_payload`) and its
time as the zenoh timestamp. A bad selector, a query that matches more than ``max_replies``
samples without ``_limit``, or a database that cannot be reached gets one error reply that says
why; a query without ``_time`` gets none (it is not the historian's).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import psycopg
import zenoh

from kilnd.apps.historian.selector import HistoryQuery, bucket_sql, count_sql, history_query, sample_sql
from kilnd.apps.historian.writer import connect
from kilnd.bus.encoding import dumps
from kilnd.bus.time_range import TimeRangeError
from kilnd.signals.quality import LABELS
from kilnd.tools.pg_schema import SCHEMA, row_payload, to_datetime

__all__ = ["HistoryServer"]

log = logging.getLogger("kilnd.apps.historian")

SIGNALS_REFRESH_S = 2.0
ITERSIZE = 2000


class _Signals:
    """The stored keys (id, key, KeyExpr), refreshed from ``kilnd.signals`` as they grow."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_key: dict[str, int] = {}
        self._by_id: dict[int, str] = {}
        self._ke: list[tuple[int, str, zenoh.KeyExpr]] = []
        self._max_id = 0
        self._refreshed = -1e9

    def refresh(self, conn: psycopg.Connection, force: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            if not force and now - self._refreshed < SIGNALS_REFRESH_S:
                return
            rows = conn.execute(
                f"SELECT id, key FROM {SCHEMA}.signals WHERE id > %s ORDER BY id", (self._max_id,)
            ).fetchall()
            for sid, key in rows:
                self._by_key[key] = sid
                self._by_id[sid] = key
                try:
                    self._ke.append((sid, key, zenoh.KeyExpr(key)))
                except zenoh.ZError:  # not a key zenoh would publish on: never matched
                    pass
                self._max_id = max(self._max_id, sid)
            self._refreshed = now

    def match(self, keyexpr: str) -> list[int]:
        with self._lock:
            if not any(c in keyexpr for c in "*$"):
                sid = self._by_key.get(keyexpr)
                return [] if sid is None else [sid]
            ke = zenoh.KeyExpr(keyexpr)
            return [sid for sid, _, k in self._ke if ke.intersects(k)]

    def key(self, sid: int) -> str:
        with self._lock:
            return self._by_id[sid]


class HistoryServer:
    def __init__(
        self,
        session: zenoh.Session,
        keyexpr: str,
        url: str,
        workers: int = 4,
        max_replies: int = 100_000,
        connect_timeout: float = 5.0,
        statement_timeout_s: float = 30.0,
        clock: Any = time.time,
    ) -> None:
        self.session = session
        self.keyexpr = keyexpr
        self.url = url
        self.workers = workers
        self.max_replies = max_replies
        self.connect_timeout = connect_timeout
        self.statement_timeout_s = statement_timeout_s
        self._clock = clock
        self._signals = _Signals()
        self._threads: list[threading.Thread] = []
        self._queryable: Any = None
        self._tsid = session.new_timestamp().get_id()
        self._lock = threading.Lock()
        self.served = 0  # answered (with zero or more replies)
        self.refused = 0  # a bad selector, too many samples
        self.failed = 0  # the database could not answer
        self.replies = 0
        self.last_ms: float | None = None

    def start(self) -> None:
        self._queryable = self.session.declare_queryable(self.keyexpr, complete=False)
        handler = self._queryable.handler
        for i in range(self.workers):
            t = threading.Thread(target=self._work, args=(handler,), name=f"historian-query-{i}", daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:
                pass
        for t in self._threads:
            t.join(2.0)

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return {
                "served": self.served,
                "refused": self.refused,
                "failed": self.failed,
                "replies": self.replies,
                "last_ms": self.last_ms,
            }

    # -- a worker --------------------------------------------------------------------------------
    def _work(self, handler: Any) -> None:
        conn: psycopg.Connection | None = None
        for query in handler:  # ends when the queryable is undeclared or the session closes
            with query:  # leaving the block finishes the query for the querier
                try:
                    conn = self._answer(query, conn)
                except Exception:  # a bug: say so to the querier and in the log, keep serving
                    log.exception("history query %s failed", query.selector)
                    self._count("failed")
                    self._reply_err(query, "kilnd historian: internal error (see its log)")
        if conn is not None:
            conn.close()

    def _count(self, what: str, replies: int = 0, ms: float | None = None) -> None:
        with self._lock:
            setattr(self, what, getattr(self, what) + 1)
            self.replies += replies
            if ms is not None:
                self.last_ms = round(ms, 2)

    @staticmethod
    def _reply_err(query: zenoh.Query, text: str) -> None:
        try:
            query.reply_err(text.encode("utf-8"))
        except zenoh.ZError:
            pass

    def _answer(self, query: zenoh.Query, conn: psycopg.Connection | None) -> psycopg.Connection | None:
        t0 = time.monotonic()
        try:
            hq = history_query(str(query.parameters), self._clock(), self.max_replies)
        except TimeRangeError as exc:
            self._count("refused")
            self._reply_err(query, f"kilnd historian: {exc}")
            return conn
        if hq is None:
            return conn  # not a history query: someone else's (a command, a config query)
        keyexpr = str(query.key_expr)
        try:
            if conn is None or conn.closed:
                conn = connect(
                    self.url,
                    self.connect_timeout,
                    "kilnd-historian-query",
                    options=f"-c statement_timeout={int(self.statement_timeout_s * 1000)}",
                )
            self._signals.refresh(conn)
            ids = self._signals.match(keyexpr)
            if not ids and not any(c in keyexpr for c in "*$"):
                self._signals.refresh(conn, force=True)  # a key first stored a moment ago
                ids = self._signals.match(keyexpr)
            n = self._send(query, conn, hq, ids) if ids else 0
        except psycopg.Error as exc:
            if conn is not None:
                conn.close()
            self._count("failed")
            self._reply_err(query, f"kilnd historian: history unavailable: {' '.join(str(exc).split())[:200]}")
            return None
        except _TooMany as exc:
            self._count("refused")
            self._reply_err(query, f"kilnd historian: {exc}")
            return conn
        self._count("served", n, (time.monotonic() - t0) * 1000.0)
        return conn

    def _send(self, query: zenoh.Query, conn: psycopg.Connection, hq: HistoryQuery, ids: list[int]) -> int:
        limit = hq.limit if hq.limit is not None else self.max_replies
        if hq.limit is None:
            sql, params = count_sql(ids, hq, self.max_replies + 1)
            row = conn.execute(sql, params).fetchone()
            count = int(row[0]) if row else 0
            if count > self.max_replies:
                what = "buckets" if hq.step is not None else "samples"
                raise _TooMany(
                    f"more than {self.max_replies} {what} match {query.selector}: narrow _time, "
                    f"add _limit=N (at most {self.max_replies}) or a coarser step"
                )
        sent = 0
        json_enc = zenoh.Encoding.APPLICATION_JSON
        with conn.transaction(), conn.cursor(name="history") as cur:
            cur.itersize = ITERSIZE
            if hq.step is None:
                sql, params = sample_sql(ids, hq, limit)
                cur.execute(sql, params)
                for sid, ts, value, quality, unit, std, extra in cur:
                    t = ts.timestamp()
                    payload = dumps(row_payload(t, value, quality, unit, std, extra))
                    query.reply(
                        self._signals.key(sid), payload, encoding=json_enc, timestamp=zenoh.Timestamp(ts, self._tsid)
                    )
                    sent += 1
            else:
                sql, params = bucket_sql(ids, hq, limit)
                cur.execute(sql, params)
                for sid, t, mean, lo, hi, n, worst, unit in cur:
                    obj: dict[str, Any] = {"value": mean, "unit": unit or ""}
                    if worst is not None:
                        obj["quality"] = LABELS[worst] if 0 <= worst < len(LABELS) else worst
                    obj.update({"ts": t, "min": lo, "max": hi, "n": n, "step": hq.step})
                    query.reply(
                        self._signals.key(sid),
                        dumps(obj),
                        encoding=json_enc,
                        timestamp=zenoh.Timestamp(to_datetime(t), self._tsid),
                    )
                    sent += 1
        return sent


class _TooMany(Exception):
    pass
