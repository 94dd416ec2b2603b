"""What a history query asks for, from its selector parameters, and the SQL that answers it
(pure: no database, no zenoh).

    _time=[now(-1h)..]     the time range (Zenoh's storages' selector; kilnd.bus.time_range)
    _limit=N               at most N samples, the first N in time order
    step=5m                one reply per signal and time bucket of that width instead of every
                           sample: mean time, mean value, min, max, count, worst quality

A query without ``_time`` is not a history query (it may be a command on a daemon's
``cmd/**``): the historian does not answer it. More matching samples (or buckets) than the
historian's ``--max-replies`` is refused with an error reply unless ``_limit`` bounds them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from kilnd.bus.time_range import TimeRange, TimeRangeError, parse_duration, parse_time_range, split_parameters
from kilnd.tools.pg_schema import SCHEMA, to_datetime

__all__ = ["HistoryQuery", "bucket_sql", "count_sql", "history_query", "sample_sql"]

MIN_STEP_S = 1e-3


@dataclass(frozen=True)
class HistoryQuery:
    time: TimeRange
    limit: int | None = None
    step: float | None = None


def history_query(raw_parameters: str, now: float, max_replies: int) -> HistoryQuery | None:
    """The query of a selector's parameters; None when it has no ``_time``; TimeRangeError with
    a reason a user can act on for a bad one."""
    params = split_parameters(raw_parameters)
    if "_time" not in params:
        return None
    rng = parse_time_range(params["_time"], now)
    limit = None
    if "_limit" in params:
        text = params["_limit"]
        if not text.isdigit() or int(text) < 1:
            raise TimeRangeError(f"_limit={text!r}: give a whole number of samples >= 1")
        limit = int(text)
        if limit > max_replies:
            raise TimeRangeError(f"_limit={limit}: at most {max_replies} replies per query")
    step = None
    if "step" in params:
        step = parse_duration(params["step"])
        if step < MIN_STEP_S:
            raise TimeRangeError(f"step={params['step']!r}: give a positive width, at least 1ms")
    return HistoryQuery(rng, limit, step)


def _where(ids: list[int], rng: TimeRange) -> tuple[str, dict[str, Any]]:
    clauses = ["s.signal_id = ANY(%(ids)s)"]
    params: dict[str, Any] = {"ids": ids}
    if rng.start is not None:
        clauses.append("s.ts >= %(lo)s" if rng.start_inclusive else "s.ts > %(lo)s")
        params["lo"] = to_datetime(rng.start)
    if rng.end is not None:
        clauses.append("s.ts <= %(hi)s" if rng.end_inclusive else "s.ts < %(hi)s")
        params["hi"] = to_datetime(rng.end)
    return " AND ".join(clauses), params


def count_sql(ids: list[int], q: HistoryQuery, at_most: int) -> tuple[str, dict[str, Any]]:
    """How many replies the query makes, counted up to ``at_most`` (so it stays cheap)."""
    where, params = _where(ids, q.time)
    params["n"] = at_most
    if q.step is None:
        inner = f"SELECT 1 FROM {SCHEMA}.samples s WHERE {where} LIMIT %(n)s"
    else:
        params["step"] = q.step
        inner = (
            f"SELECT 1 FROM {SCHEMA}.samples s WHERE {where} "
            "GROUP BY s.signal_id, floor(extract(epoch FROM s.ts) / %(step)s) LIMIT %(n)s"
        )
    return f"SELECT count(*) FROM ({inner}) c", params


def sample_sql(ids: list[int], q: HistoryQuery, limit: int) -> tuple[str, dict[str, Any]]:
    """Rows (signal_id, ts, value, quality, unit, std, extra) in time order."""
    where, params = _where(ids, q.time)
    params["n"] = limit
    return (
        f"SELECT s.signal_id, s.ts, s.value, s.quality, s.unit, s.std, s.extra FROM {SCHEMA}.samples s "
        f"WHERE {where} ORDER BY s.ts, s.signal_id LIMIT %(n)s",
        params,
    )


def bucket_sql(ids: list[int], q: HistoryQuery, limit: int) -> tuple[str, dict[str, Any]]:
    """Rows (signal_id, mean time s, mean value, min, max, count, worst quality, unit) per bucket."""
    where, params = _where(ids, q.time)
    params["n"] = limit
    params["step"] = q.step
    return (
        "SELECT s.signal_id, avg(extract(epoch FROM s.ts))::float8 AS t, avg(s.value), min(s.value), "
        "max(s.value), count(*), max(s.quality), max(s.unit) "
        f"FROM {SCHEMA}.samples s WHERE {where} "
        "GROUP BY s.signal_id, floor(extract(epoch FROM s.ts) / %(step)s) ORDER BY t, s.signal_id LIMIT %(n)s",
        params,
    )
