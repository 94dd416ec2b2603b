"""The time-range selector of Zenoh's storages (``key?_time=[now(-1h)..]``), and the selector
parameters around it: a pure parser, no clock (``now`` is handed in), no zenoh import.

The grammar is zenoh's own (``zenoh_util::time_range``, which the Python package does not
expose)::

    <'[' | ']'> <start?> .. <end?> <'[' | ']'>        e.g. [now(-1h)..]   [2025-03-01T00:00:00Z..now()[
    <'[' | ']'> <start> ; <duration> <'[' | ']'>        e.g. [now(-2h);30m]

- A bracket that points inwards includes its bound, one that points outwards excludes it:
  ``[a..b]`` is a <= t <= b, ``]a..b[`` is a < t < b. An empty bound is unbounded.
- An instant is ``now()``, ``now(<duration>)`` (``now(-1h)``, ``now(90)``) or an RFC 3339 date-time
  in UTC or with an offset (``2025-03-01T12:00:00Z``, ``2025-03-01 12:00:00.25+01:00``; one without
  an offset is UTC). A date alone, or a bare number of Unix seconds, is not an instant.
- A duration is a decimal number of seconds with an optional unit: ``u`` (microseconds), ``ms``,
  ``s``, ``m``, ``h``, ``d``, ``w`` (``1.5h``, ``-10m``, ``30``).

Selector parameters are separated by ``;``, which the duration form also uses, so
:func:`split_parameters` reads a bracketed value whole (zenoh's own ``Parameters`` would cut
``_time=[now(-1h);30m]`` in two). A parameter given twice is an error, as zenoh recommends.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import UTC, datetime

__all__ = [
    "TimeRange",
    "TimeRangeError",
    "format_instant",
    "parse_duration",
    "parse_instant",
    "parse_time_range",
    "split_parameters",
]

_UNITS = {"u": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0, "w": 604800.0}
_DURATION = re.compile(r"^\s*([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*(u|ms|s|m|h|d|w)?\s*$")
_NOW = re.compile(r"^now\((.*)\)$")
# RFC 3339, weakly: 'T' or a space between date and time, optional fraction, optional offset.
_RFC3339 = re.compile(r"^(\d{4})-(\d{2})-(\d{2})[Tt ](\d{2}):(\d{2}):(\d{2})(\.\d+)?\s*(Z|z|[+-]\d{2}:?\d{2})?$")


class TimeRangeError(ValueError):
    """A selector or time range that cannot be read; the message says what was expected."""


@dataclass(frozen=True)
class TimeRange:
    """``start``/``end`` in Unix seconds (None: unbounded), each inclusive or not."""

    start: float | None = None
    end: float | None = None
    start_inclusive: bool = True
    end_inclusive: bool = True

    def __contains__(self, t: object) -> bool:
        if not isinstance(t, (int, float)):
            return False
        if self.start is not None and (t < self.start or (t == self.start and not self.start_inclusive)):
            return False
        if self.end is not None and (t > self.end or (t == self.end and not self.end_inclusive)):
            return False
        return True

    @property
    def span(self) -> float:
        """end - start in seconds (inf when a bound is open)."""
        if self.start is None or self.end is None:
            return math.inf
        return self.end - self.start

    def empty(self) -> bool:
        """True when no instant can be in the range (start after end)."""
        if self.start is None or self.end is None:
            return False
        if self.start == self.end:
            return not (self.start_inclusive and self.end_inclusive)
        return self.start > self.end


def parse_duration(text: str) -> float:
    """Seconds of ``30``, ``1.5h``, ``-10m``, ``250ms``, ``2w``..."""
    m = _DURATION.match(text)
    if m is None:
        raise TimeRangeError(
            f"{text!r} is not a duration: a number of seconds with an optional unit u, ms, s, m, h, d or w (e.g. 10m)"
        )
    value = float(m.group(1)) * _UNITS[m.group(2) or "s"]
    if not math.isfinite(value):
        raise TimeRangeError(f"{text!r} is not a finite duration")
    return value


def parse_instant(text: str, now: float) -> float:
    """Unix seconds of ``now()``, ``now(-1h)`` or an RFC 3339 date-time."""
    s = text.strip()
    m = _NOW.match(s)
    if m is not None:
        inner = m.group(1).strip()
        return now + (parse_duration(inner) if inner else 0.0)
    m = _RFC3339.match(s)
    if m is None:
        raise TimeRangeError(
            f"{text!r} is not an instant: now(), now(-1h) or an RFC 3339 date-time such as 2025-03-01T12:00:00Z"
        )
    year, month, day, hour, minute, second = (int(m.group(i)) for i in range(1, 7))
    frac = float(m.group(7)) if m.group(7) else 0.0
    offset = m.group(8)
    try:
        base = datetime(year, month, day, hour, minute, second, tzinfo=UTC).timestamp()
    except ValueError as exc:
        raise TimeRangeError(f"{text!r}: {exc}") from None
    if offset and offset not in ("Z", "z"):
        sign = -1.0 if offset[0] == "-" else 1.0
        digits = offset[1:].replace(":", "")
        hours, minutes = int(digits[:2]), int(digits[2:])
        if hours > 23 or minutes > 59:
            raise TimeRangeError(f"{text!r}: offset {offset} is out of range")
        base -= sign * (hours * 3600 + minutes * 60)
    return base + frac


def parse_time_range(text: str, now: float) -> TimeRange:
    """The time range of a ``_time`` value, with ``now()`` taken as ``now`` (Unix seconds)."""
    s = text.strip()
    if len(s) < 2 or s[0] not in "[]" or s[-1] not in "[]":
        raise TimeRangeError(
            f"{text!r} is not a time range: [START..END] or [START;DURATION], e.g. [now(-1h)..] "
            "(a bound may be empty; ']' at the start or '[' at the end excludes it)"
        )
    start_inclusive = s[0] == "["
    end_inclusive = s[-1] == "]"
    body = s[1:-1]
    if ".." in body:
        a, _, b = body.partition("..")
        start = parse_instant(a, now) if a.strip() else None
        end = parse_instant(b, now) if b.strip() else None
    elif ";" in body:
        a, _, d = body.partition(";")
        if not a.strip():
            raise TimeRangeError(f"{text!r}: the [START;DURATION] form needs a start")
        start = parse_instant(a, now)
        end = start + parse_duration(d)
    else:
        raise TimeRangeError(f"{text!r}: expected '..' (or ';' and a duration) between the bounds")
    rng = TimeRange(start, end, start_inclusive, end_inclusive)
    if rng.empty():
        raise TimeRangeError(f"{text!r} is empty: it ends before it starts")
    return rng


def split_parameters(raw: str) -> dict[str, str]:
    """Selector parameters ``a=1;_time=[now(-1h);30m];flag`` as a dict; a value that begins with
    a bracket runs to the closing one (so a ``;`` inside it does not split). A flag without ``=``
    has the value ``""``. Raises TimeRangeError for a name given twice or an unclosed bracket."""
    out: dict[str, str] = {}
    i, n = 0, len(raw)
    while i < n:
        j = i
        while j < n and raw[j] not in "=;":
            j += 1
        name = raw[i:j]
        value = ""
        if j < n and raw[j] == "=":
            k = j + 1
            if k < n and raw[k] in "[]":
                end = k + 1
                while end < n and raw[end] not in "[]":
                    end += 1
                if end >= n:
                    raise TimeRangeError(f"parameter {name!r}: the bracket of {raw[k:]!r} is not closed")
                value = raw[k : end + 1]
                j = end + 1
                if j < n and raw[j] != ";":
                    raise TimeRangeError(f"parameter {name!r}: unexpected {raw[j:]!r} after {value!r}")
            else:
                end = k
                while end < n and raw[end] != ";":
                    end += 1
                value = raw[k:end]
                j = end
        if name:
            if name in out:
                raise TimeRangeError(f"parameter {name!r} is given twice")
            out[name] = value
        i = j + 1
    return out


def format_instant(t: float) -> str:
    """RFC 3339 in UTC with microseconds, as a selector bound: ``2025-03-01T12:00:00.250000Z``."""
    return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")
