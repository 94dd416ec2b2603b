"""The historian's PostgreSQL schema, its migrations, and the one mapping between a bus payload
and a stored row: shared by ``kilnd historian`` (which writes and answers queries) and the
``postgresql://`` recording source of replay, plot and estimate (which read).

Everything lives in the schema ``kilnd``::

    kilnd.schema_version (version, applied_at)      one row per migration applied
    kilnd.signals (id, key, first_seen)             one row per bus key ever stored
    kilnd.samples (signal_id, ts, value, quality, unit, std, extra)   PARTITION BY RANGE (ts)
    kilnd.samples_YYYYMMDD                          one partition per UTC day
    kilnd.batches (id, writer, rows, committed_at)  the batches written (exactly once, see below)
    kilnd.history                                   a view: key, ts, value, quality as text, ...

Indexes: a btree on ``(signal_id, ts)`` (one signal over a time range: an index range scan of
the partitions the range touches) and a BRIN on ``ts``, both on every partition.

A row of ``kilnd.samples`` is one sample as published:

- a *signal sample* (a payload with ``value``, e.g. ``{"value": 812.2, "unit": "degC",
  "quality": "good", "ts": ..., "std": 0.4}``): ``value`` (double precision; NULL when null or
  not a finite number), ``quality`` (0 good, 1 uncertain, 2 bad, as ``kilnd.signals.quality``),
  ``unit``, ``std``, and ``extra`` (jsonb) with any other field (the estimator's ``excitation``,
  a value that is not a number), NULL when there is none;
- any other JSON object (loop statistics, device health, an axial profile with its
  ``positions_m``/``values`` arrays, ...): the whole object except ``ts`` in ``extra``, and
  ``value``, ``quality``, ``unit``, ``std`` NULL.

``ts`` (timestamptz, microseconds) is the payload's own ``ts`` (the source's time), else the
sample's zenoh timestamp, else when the historian received it. :func:`payload_row` and
:func:`row_payload` are each other's inverse (up to the microsecond of ``ts`` and non-finite
numbers, which JSON cannot carry).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from datetime import UTC, date, datetime, timedelta
from typing import Any

from kilnd.signals.quality import LABELS

__all__ = [
    "COPY_COLUMNS",
    "COPY_TYPES",
    "SCHEMA",
    "SCHEMA_VERSION",
    "Row",
    "SchemaError",
    "add_signals",
    "check_schema",
    "create_partition",
    "day_of",
    "drop_partitions_before",
    "load_signal_ids",
    "migrate",
    "partition_days",
    "partition_name",
    "payload_row",
    "redact",
    "row_payload",
    "schema_version",
    "to_datetime",
]

SCHEMA = "kilnd"
SCHEMA_VERSION = 1
# (signal key, ts Unix s, value, quality code, unit, std, extra): what the historian queues,
# spools (as a JSON array) and copies.
Row = tuple[str, float, float | None, int | None, str | None, float | None, dict[str, Any] | None]
COPY_COLUMNS = ("signal_id", "ts", "value", "quality", "unit", "std", "extra")
COPY_TYPES = ("int4", "timestamptz", "float8", "int2", "text", "float8", "jsonb")
_QUALITY = {label: i for i, label in enumerate(LABELS)}
_SAMPLE_FIELDS = frozenset({"value", "unit", "quality", "ts", "std"})
_ADVISORY_LOCK = 0x6B696C6E64  # 'kilnd': one migration at a time

MIGRATIONS: tuple[tuple[str, ...], ...] = (
    (  # 1: the first schema
        f"CREATE SCHEMA IF NOT EXISTS {SCHEMA}",
        f"""CREATE TABLE {SCHEMA}.schema_version (
                version integer PRIMARY KEY,
                applied_at timestamptz NOT NULL DEFAULT now())""",
        f"""CREATE TABLE {SCHEMA}.signals (
                id integer GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
                key text NOT NULL UNIQUE,
                first_seen timestamptz NOT NULL DEFAULT now())""",
        f"""CREATE TABLE {SCHEMA}.samples (
                signal_id integer NOT NULL,
                ts timestamptz NOT NULL,
                value double precision,
                quality smallint,
                unit text,
                std double precision,
                extra jsonb) PARTITION BY RANGE (ts)""",
        f"CREATE INDEX samples_signal_ts ON {SCHEMA}.samples (signal_id, ts)",
        f"CREATE INDEX samples_ts_brin ON {SCHEMA}.samples USING brin (ts)",
        f"""CREATE TABLE {SCHEMA}.batches (
                id uuid PRIMARY KEY,
                writer text NOT NULL,
                rows integer NOT NULL,
                committed_at timestamptz NOT NULL DEFAULT now())""",
        f"CREATE INDEX batches_committed_at ON {SCHEMA}.batches (committed_at)",
        f"""CREATE VIEW {SCHEMA}.history AS
              SELECT g.key, s.ts, s.value,
                     (ARRAY['good', 'uncertain', 'bad'])[s.quality + 1] AS quality,
                     s.unit, s.std, s.extra
                FROM {SCHEMA}.samples s JOIN {SCHEMA}.signals g ON g.id = s.signal_id""",
    ),
)
assert len(MIGRATIONS) == SCHEMA_VERSION


class SchemaError(Exception):
    """The database has no kilnd schema, or another version of it; the message says what to run."""


def redact(url: str) -> str:
    """A connection URL fit for a log: the password replaced by ``***``."""
    scheme, sep, rest = url.partition("://")
    if not sep or "@" not in rest.split("/", 1)[0]:
        return url
    auth, _, host = rest.partition("@")
    user, colon, _ = auth.partition(":")
    return f"{scheme}://{user}{':***' if colon else ''}@{host}"


# ---------------------------------------------------------------------------------------------
# the schema (the callers hand in a psycopg connection; nothing here imports psycopg)
# ---------------------------------------------------------------------------------------------
def schema_version(conn: Any) -> int:
    """The version of the kilnd schema in the database (0: none)."""
    row = conn.execute("SELECT to_regclass(%s)", (f"{SCHEMA}.schema_version",)).fetchone()
    if row is None or row[0] is None:
        return 0
    got = conn.execute(f"SELECT max(version) FROM {SCHEMA}.schema_version").fetchone()
    return int(got[0] or 0) if got else 0


def migrate(conn: Any) -> tuple[int, int]:
    """Create or migrate the schema to :data:`SCHEMA_VERSION`, in one transaction under an
    advisory lock (two historians starting at once do it once). Returns (before, after)."""
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (_ADVISORY_LOCK,))
        before = schema_version(conn)
        if before > SCHEMA_VERSION:
            raise SchemaError(
                f"the database has kilnd schema version {before}, newer than this kilnd's {SCHEMA_VERSION}: "
                "upgrade kilnd"
            )
        for version in range(before + 1, SCHEMA_VERSION + 1):
            for statement in MIGRATIONS[version - 1]:
                conn.execute(statement)
            conn.execute(f"INSERT INTO {SCHEMA}.schema_version (version) VALUES (%s)", (version,))
    return before, SCHEMA_VERSION


def check_schema(conn: Any) -> None:
    """SchemaError unless the schema is at :data:`SCHEMA_VERSION`."""
    v = schema_version(conn)
    if v == SCHEMA_VERSION:
        return
    if v == 0:
        raise SchemaError("the database has no kilnd schema: create it with `kilnd historian --db URL --init`")
    if v < SCHEMA_VERSION:
        raise SchemaError(
            f"the kilnd schema is at version {v}, this kilnd needs {SCHEMA_VERSION}: "
            "migrate it with `kilnd historian --db URL --init`"
        )
    raise SchemaError(f"the kilnd schema is at version {v}, newer than this kilnd's {SCHEMA_VERSION}: upgrade kilnd")


def day_of(t: float) -> date:
    """The UTC day of Unix time ``t`` (the partition a sample goes to)."""
    return datetime.fromtimestamp(t, UTC).date()


def partition_name(day: date) -> str:
    return f"samples_{day:%Y%m%d}"


def partition_days(conn: Any) -> set[date]:
    """The days that have a partition."""
    rows = conn.execute(
        """SELECT c.relname FROM pg_inherits i
             JOIN pg_class c ON c.oid = i.inhrelid
            WHERE i.inhparent = %s::regclass""",
        (f"{SCHEMA}.samples",),
    ).fetchall()
    out = set()
    for (name,) in rows:
        try:
            out.add(datetime.strptime(name, "samples_%Y%m%d").date())
        except ValueError:  # a partition someone else attached: not ours to manage
            continue
    return out


def create_partition(conn: Any, day: date) -> None:
    """The partition of ``day`` (idempotent)."""
    lo = datetime(day.year, day.month, day.day, tzinfo=UTC)
    hi = lo + timedelta(days=1)
    conn.execute(
        f"CREATE TABLE IF NOT EXISTS {SCHEMA}.{partition_name(day)} PARTITION OF {SCHEMA}.samples "
        f"FOR VALUES FROM ('{lo.isoformat()}') TO ('{hi.isoformat()}')"
    )


def drop_partitions_before(conn: Any, cutoff: date) -> list[str]:
    """Drop the partitions of the days before ``cutoff``; their names."""
    dropped = []
    for day in sorted(partition_days(conn)):
        if day < cutoff:
            conn.execute(f"DROP TABLE IF EXISTS {SCHEMA}.{partition_name(day)}")
            dropped.append(partition_name(day))
    return dropped


def load_signal_ids(conn: Any) -> dict[str, int]:
    return {key: sid for sid, key in conn.execute(f"SELECT id, key FROM {SCHEMA}.signals").fetchall()}


def add_signals(conn: Any, keys: Iterable[str]) -> dict[str, int]:
    """Ids of ``keys``, made for those that have none yet (committed on their own, so an id is
    never one a rolled-back batch made up)."""
    keys = sorted(set(keys))
    if not keys:
        return {}
    with conn.transaction():
        conn.execute(
            f"INSERT INTO {SCHEMA}.signals (key) SELECT unnest(%s::text[]) ON CONFLICT (key) DO NOTHING", (keys,)
        )
        rows = conn.execute(f"SELECT id, key FROM {SCHEMA}.signals WHERE key = ANY(%s)", (keys,)).fetchall()
    return {key: sid for sid, key in rows}


# ---------------------------------------------------------------------------------------------
# payload <-> row (pure)
# ---------------------------------------------------------------------------------------------
def _clean(o: Any) -> Any:
    """JSON that PostgreSQL's jsonb takes: no NaN/inf (null), no NUL character (U+FFFD)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, str):
        return o.replace("\x00", "\ufffd") if "\x00" in o else o
    if isinstance(o, dict):
        return {_clean(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_clean(v) for v in o]
    return o


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def payload_row(key: str, payload: bytes | str, fallback_ts: float | Callable[[], float]) -> Row:
    """The row of one sample; ValueError when the payload is not a JSON object. ``fallback_ts``
    (or what it returns, called only when needed) is the time of a payload without a ``ts``."""
    text = payload.decode("utf-8") if isinstance(payload, (bytes, bytearray, memoryview)) else payload
    obj = json.loads(text)
    if not isinstance(obj, dict):
        raise ValueError(f"payload is JSON but not an object (got {type(obj).__name__})")
    key = _clean(key)
    ts = _number(obj.get("ts"))
    if ts is None:
        ts = fallback_ts() if callable(fallback_ts) else fallback_ts
    if "value" not in obj:
        rest = {k: v for k, v in obj.items() if not (k == "ts" and _number(v) is not None)}
        return (key, ts, None, None, None, None, _clean(rest))
    extra: dict[str, Any] = {}
    raw_value = obj["value"]
    value = _number(raw_value)
    if value is None and raw_value is not None and not isinstance(raw_value, float):
        extra["value"] = raw_value  # a value that is not a number (a bool, a string, ...) as it was
    q = obj.get("quality")
    quality = _QUALITY.get(q) if isinstance(q, str) else None
    if "quality" in obj and quality is None:
        extra["quality"] = q
    u = obj.get("unit")
    unit = u if isinstance(u, str) else None
    if "unit" in obj and unit is None:
        extra["unit"] = u
    s = obj.get("std")
    std = _number(s)
    if "std" in obj and std is None:
        extra["std"] = s
    for k, v in obj.items():
        if k not in _SAMPLE_FIELDS:
            extra[k] = v
    if "ts" in obj and _number(obj["ts"]) is None:
        extra["ts"] = obj["ts"]
    if value is None and quality is None and unit is None and std is None and extra and "value" not in extra:
        extra["value"] = None  # so that the row reads back as a signal sample (see row_payload)
    return (_clean(key), ts, value, quality, None if unit is None else _clean(unit), std, _clean(extra) or None)


def row_payload(
    ts: float, value: float | None, quality: int | None, unit: str | None, std: float | None, extra: Any
) -> dict[str, Any]:
    """The payload of a stored row, as :func:`payload_row` read it (``ts`` Unix seconds)."""
    if isinstance(extra, str):
        extra = json.loads(extra)
    if value is None and quality is None and unit is None and std is None and extra is not None:
        out = dict(extra)  # an object that had no value: loop statistics, a profile, ...
        out.setdefault("ts", ts)
        return out
    out = {"value": value}
    if unit is not None:
        out["unit"] = unit
    if quality is not None:
        out["quality"] = LABELS[quality] if 0 <= quality < len(LABELS) else quality
    out["ts"] = ts
    if std is not None:
        out["std"] = std
    if extra:
        out.update(extra)
    return out


def to_datetime(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)
