"""A recording read from the historian's database instead of a CSV file.

    postgresql://USER@HOST[:PORT]/DB?prefix=kiln/2&from=2025-03-01T00:00:00Z&to=now()

``prefix`` (one kiln's, required) and ``from`` (required) and ``to`` (default ``now()``) are this
reader's; any other parameter (``sslmode=require``, ...) goes to libpq. ``from`` and ``to`` are
instants as in a ``_time`` selector (:mod:`kilnd.bus.time_range`): RFC 3339 (``Z``, or an offset
written ``%2B01:00``: a ``+`` in a URL is a space) or ``now(-2h)``. The range includes both ends.

The result is the :class:`~kilnd.tools.csv_format.Recording` a CSV of the same samples would
give (``kilnd record`` of that kiln over that time): one row per distinct ``ts``, one column per
signal named without the prefix, its quality, and ``<signal>#std`` where the signal carried one.
Only signal samples are read (status objects and profiles are not columns of a recording).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import quote, unquote, urlsplit, urlunsplit

import numpy as np

from kilnd.bus.time_range import TimeRangeError, format_instant, parse_instant
from kilnd.tools.csv_format import NO_SAMPLE, STD_SUFFIX, Recording, RecordingError
from kilnd.tools.pg_schema import SCHEMA, SchemaError, check_schema, redact, to_datetime

__all__ = ["PgSource", "is_pg_source", "parse_pg_source", "read_pg_recording"]

_OWN = ("prefix", "from", "to")
CONNECT_TIMEOUT_S = 5


def is_pg_source(text: str) -> bool:
    return text.startswith(("postgresql://", "postgres://"))


class PgSource:
    __slots__ = ("url", "prefix", "start", "end", "text")

    def __init__(self, url: str, prefix: str, start: float, end: float, text: str) -> None:
        self.url, self.prefix, self.start, self.end, self.text = url, prefix, start, end, text


def parse_pg_source(text: str, now: float) -> PgSource:
    """Split the URL into libpq's part and this reader's; RecordingError naming what is wrong."""
    parts = urlsplit(text)
    own: dict[str, str] = {}
    rest: list[str] = []
    for item in parts.query.split("&") if parts.query else []:
        name, _, value = item.partition("=")
        if unquote(name) in _OWN:
            if unquote(name) in own:
                raise RecordingError(f"{redact(text)}: {unquote(name)} is given twice")
            own[unquote(name)] = unquote(value)  # not unquote_plus: '+' stays '+'
        else:
            rest.append(item)
    where = redact(urlunsplit(parts._replace(query="")))
    prefix = own.get("prefix", "").strip("/")
    if not prefix:
        raise RecordingError(f"{where}: give the kiln's prefix, e.g. ?prefix=kiln/2&from=now(-1h)")
    if "from" not in own:
        raise RecordingError(f"{where}: give from=, e.g. from=2025-03-01T00:00:00Z or from=now(-1h)")
    try:
        start = parse_instant(own["from"], now)
        end = parse_instant(own.get("to", "now()"), now)
    except TimeRangeError as exc:
        raise RecordingError(f"{where}: {exc}") from None
    if end < start:
        raise RecordingError(f"{where}: to ({format_instant(end)}) is before from ({format_instant(start)})")
    url = urlunsplit(parts._replace(query="&".join(rest)))
    label = f"{where}?prefix={quote(prefix, safe='/')}&from={format_instant(start)}&to={format_instant(end)}"
    return PgSource(url, prefix, start, end, label)


def read_pg_recording(
    text: str, columns: Iterable[str] | Callable[[str], bool] | None = None, now: float | None = None
) -> Recording:
    """The recording of one kiln over a time range; ``columns`` (kilnd names, or a predicate on
    them) reads only those signals. RecordingError for a bad URL, a database that cannot be
    reached or has no kilnd schema, or no samples."""
    src = parse_pg_source(text, time.time() if now is None else now)
    try:
        import psycopg
    except ImportError:
        raise RecordingError("reading a postgresql:// source needs psycopg: pip install 'kilnd[historian]'") from None
    try:
        with psycopg.connect(src.url, connect_timeout=CONNECT_TIMEOUT_S, application_name="kilnd-tools") as conn:
            check_schema(conn)
            like = src.prefix.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "/%"
            signals = conn.execute(f"SELECT id, key FROM {SCHEMA}.signals WHERE key LIKE %s", (like,)).fetchall()
            names = {sid: key[len(src.prefix) + 1 :] for sid, key in signals}
            names = {sid: n for sid, n in names.items() if _wanted(n, columns)}
            rows = _fetch(conn, list(names), src) if names else []
    except psycopg.Error as exc:
        raise RecordingError(f"{src.text}: {' '.join(str(exc).split())}") from None
    except SchemaError as exc:
        raise RecordingError(f"{src.text}: {exc}") from None
    if not rows:
        raise RecordingError(
            f"{src.text}: no samples of {src.prefix} between {format_instant(src.start)} and {format_instant(src.end)}"
        )
    return _recording(rows, names, src.text)


def _wanted(name: str, columns: Iterable[str] | Callable[[str], bool] | None) -> bool:
    if columns is None:
        return True
    if callable(columns):
        return bool(columns(name) or columns(name + STD_SUFFIX))
    wanted = set(columns)
    return name in wanted or name + STD_SUFFIX in wanted


def _fetch(conn: Any, ids: list[int], src: PgSource) -> list[Any]:
    sql = (
        "COPY (SELECT s.signal_id, extract(epoch FROM s.ts)::float8, s.value, s.quality, s.std "
        f"FROM {SCHEMA}.samples s WHERE s.signal_id = ANY(%s) AND s.ts >= %s AND s.ts <= %s "
        "AND (s.value IS NOT NULL OR s.quality IS NOT NULL OR s.unit IS NOT NULL OR s.std IS NOT NULL "
        "OR s.extra IS NULL) ORDER BY s.ts) TO STDOUT (FORMAT BINARY)"
    )
    out = []
    with conn.cursor() as cur:
        with cur.copy(sql, (ids, to_datetime(src.start), to_datetime(src.end))) as cp:
            cp.set_types(["int4", "float8", "float8", "int2", "float8"])
            for row in cp.rows():
                out.append(row)
    return out


def _recording(rows: list, names: dict[int, str], path: str) -> Recording:
    ts = np.fromiter((r[1] for r in rows), dtype=float, count=len(rows))
    t, index = np.unique(ts, return_inverse=True)
    values: dict[str, np.ndarray] = {}
    quality: dict[str, np.ndarray] = {}
    for (sid, _, value, q, std), i in zip(rows, index.tolist()):
        name = names[sid]
        v = values.get(name)
        if v is None:
            v = values[name] = np.full(len(t), np.nan)
            quality[name] = np.full(len(t), NO_SAMPLE, dtype=np.int8)
        v[i] = np.nan if value is None else value
        quality[name][i] = 0 if q is None else q  # a sample without a quality is good, as in a CSV
        if std is not None:
            s = values.get(name + STD_SUFFIX)
            if s is None:
                s = values[name + STD_SUFFIX] = np.full(len(t), np.nan)
                quality[name + STD_SUFFIX] = np.full(len(t), NO_SAMPLE, dtype=np.int8)
            s[i] = std
            quality[name + STD_SUFFIX][i] = 0
    return Recording.from_arrays(t, values, quality, path=path)
