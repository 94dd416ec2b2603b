"""Recordings: kilnd's CSV file of signal samples, and its reader and writer (no bus here).

The format
----------
One header line, then one row per sample time::

    t,burner/fuel_flow,burner/fuel_flow#quality,thermal/slice/1/t2,thermal/slice/1/t2#quality,...
    1765555200.0123,18.02,good,812.25,good,...
    1765555200.0311,,,,,...

- ``t`` is the time of the row in seconds: the ``ts`` of the samples (Unix seconds) in files
  kilnd writes. A file from elsewhere may have seconds from any origin, or ISO 8601 date-times
  (``2025-03-01T12:00:00.5+01:00``; one without an offset is taken as UTC), once its time
  column is mapped to ``t`` (see the column map below). ``t`` never decreases.
- One column per signal, named as on the bus **without** the prefix (``thermal/slice/1/t2``,
  ``sim/thermal/slice/1/t1``, ``drive/torque_hat``), in engineering units, written with
  ``repr`` (the shortest text that reads back to the same float).
- Per signal an optional quality column ``<name>#quality``: ``good``, ``uncertain`` or ``bad``.
  A missing quality column, or an empty quality cell next to a value, means good.
- Per signal an optional ``<name>#std`` column: the standard deviation an estimator published
  with the value (the Kalman filters'), no quality column of its own.
- Samples of one cycle of a task share one ``ts`` and so one row. A row carries a signal when
  its value or its quality cell is not empty; empty cells are signals that had no sample at that
  time (another task's row). A sample without a value (``null`` on the bus, NaN) is written as
  an empty value with quality ``bad``, and reads back as NaN with quality bad whatever label it
  has.

Axial profiles (``shell/profile``, ``thermal/profile/ti_hat``: hundreds of points a
revolution) are not columns here. They go in **long format** beside the recording, in
``<name>.profiles.csv`` (``t,signal,revolution,position_m,value,quality``, one row per point
and revolution; :mod:`kilnd.tools.profile_csv`), which :func:`read_recording` reads into
``Recording.profiles`` when it is there. A recording of profiles alone is a header-only
``<name>.csv`` and its profiles file.

Reading: :func:`read_recording` gives numpy arrays per column (:class:`Recording`), with errors
that name the line (:class:`RecordingError`). A plain file (kilnd's own, most exports) is read a
column at a time (:mod:`kilnd.tools.csv_fast`); anything out of the ordinary, line by line with
the csv module (the careful reader here), which names the line of a problem. A column map renames a vendor's columns
(``{"Slice1_TC_N": "thermal/slice/1/t2", "Time": "t"}``; ``"t[min]"``, ``"t[h]"``, ``"t[ms]"``
scale a time column given in those units to seconds; quality columns map like any other, e.g.
``"Slice1_TC_N_status": "thermal/slice/1/t2#quality"``).

Writing: :class:`RecordingWriter` turns samples that arrive in any order (a bus subscriber's)
into rows in time order, and writes only whole lines with one ``write`` per flush, at least every
``flush_interval_s`` (0.5 s), so a writer that is killed loses at most its pending rows and the
unflushed ones: ``hold_s + flush_interval_s`` (0.75 s) plus the bus's delivery time.

Columns that appear after the header is written: a CSV header cannot grow, so the writer either
is given its columns (the header is written at once) or, with ``columns=None``, takes every
signal seen during a **warm-up** window (``warmup_s``, 2.5 s of arrival time: more than two
cycles of a 1 Hz task) and then writes the header and the rows buffered so far. A signal first
seen after that is **skipped with one notice** and counted in ``skipped``; the file never holds
a column that silently starts mid-way. A writer killed during its warm-up leaves an empty file.
A sample that arrives after its row was written (more than ``hold_s`` late) is dropped and
counted in ``late``: the file keeps ``t`` in order.
"""

from __future__ import annotations

import csv
import heapq
import io
import math
import os
import re
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

__all__ = [
    "NO_SAMPLE",
    "QUALITY_SUFFIX",
    "QUALITIES",
    "STD_SUFFIX",
    "Recording",
    "RecordingError",
    "RecordingWriter",
    "load_column_map",
    "natural_key",
    "read_recording",
    "write_history",
]

QUALITY_SUFFIX = "#quality"
STD_SUFFIX = "#std"  # a value's standard deviation: one column, no quality of its own
QUALITIES = ("good", "uncertain", "bad")
_QUALITY_CODE = {"good": 0, "uncertain": 1, "bad": 2, "": -1}
GOOD, UNCERTAIN, BAD = 0, 1, 2
NO_SAMPLE = -1  # quality code of a cell that holds no sample
TIME = "t"
_TIME_UNITS = {"t": 1.0, "t[s]": 1.0, "t[ms]": 1e-3, "t[min]": 60.0, "t[h]": 3600.0}
_CHUNK_ROWS = 20_000  # rows converted to numbers at a time (bounds the memory of the text)


class RecordingError(Exception):
    """A recording (or a column map) that cannot be read; the message names the file and line."""


def natural_key(name: str) -> tuple:
    """Sort key that puts ``slice/2`` before ``slice/10``."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
@dataclass
class Recording:
    """A recording in memory. ``values[name]`` is float (NaN where no value), ``quality[name]``
    int8: 0 good, 1 uncertain, 2 bad, -1 (``NO_SAMPLE``) where the row carries no sample of it."""

    t: np.ndarray
    values: dict[str, np.ndarray]
    quality: dict[str, np.ndarray]
    path: str = "<memory>"
    notices: list[str] = field(default_factory=list)
    lines: np.ndarray | None = None  # the file line of each row, for messages
    # signal -> its revolutions, from <name>.profiles.csv (kilnd.tools.profile_csv.ProfileSeries)
    profiles: dict = field(default_factory=dict)

    @classmethod
    def from_arrays(
        cls,
        t,
        values: Mapping[str, Iterable[float]],
        quality: Mapping[str, Iterable[int]] | None = None,
        path: str = "<memory>",
    ) -> Recording:
        """Build one in memory: a NaN value without a given quality is 'no sample'."""
        t = np.asarray(t, dtype=float)
        vals, quals = {}, {}
        for name, v in values.items():
            v = np.asarray(v, dtype=float)
            if v.shape != t.shape:
                raise ValueError(f"{name}: {v.shape} values for {t.shape} times")
            if quality is not None and name in quality:
                q = np.asarray(quality[name], dtype=np.int8).copy()
            else:
                q = np.where(np.isnan(v), NO_SAMPLE, GOOD).astype(np.int8)
            q[(q >= 0) & ~np.isfinite(v)] = BAD
            vals[name], quals[name] = v, q
        return cls(t, vals, quals, path)

    @property
    def signals(self) -> list[str]:
        return list(self.values)

    def __contains__(self, name: object) -> bool:
        return name in self.values

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def present(self, name: str) -> np.ndarray:
        """Rows that carry a sample of ``name`` (all False if there is no such column)."""
        q = self.quality.get(name)
        return np.zeros(len(self.t), dtype=bool) if q is None else q >= 0

    def rows_with(self, names: Iterable[str]) -> np.ndarray:
        """Rows that carry a sample of any of ``names``."""
        mask = np.zeros(len(self.t), dtype=bool)
        for n in names:
            if n in self.quality:
                mask |= self.quality[n] >= 0
        return mask

    def samples(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, value, quality) of the rows that carry ``name``."""
        m = self.present(name)
        return self.t[m], self.values[name][m], self.quality[name][m]

    def median_interval(self, names: Iterable[str]) -> float | None:
        """Median time between consecutive rows that carry any of ``names`` (None: < 2 rows)."""
        t = self.t[self.rows_with(names)]
        dt = np.diff(t)
        dt = dt[dt > 0]
        return float(np.median(dt)) if dt.size else None

    def line_of(self, row: int) -> int | None:
        return None if self.lines is None else int(self.lines[row])


def load_column_map(path: str | Path) -> dict[str, str]:
    """A column map from a TOML file: ``"vendor name" = "kilnd name"`` pairs, at the top level
    or in a ``[columns]`` table."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read the column map: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{p}: the column map is not valid TOML: {exc}") from None
    table = data.get("columns", data)
    if not isinstance(table, dict):
        raise RecordingError(f'{p}: [columns] must be a table of "vendor name" = "kilnd name"')
    out = {}
    for k, v in table.items():
        if not isinstance(v, str):
            raise RecordingError(
                f"{p}: column map entry {k!r} must be a string (a kilnd signal name), got {type(v).__name__}"
            )
        out[str(k)] = v
    return out


def _parse_time(cell: str) -> float:
    """Seconds from a number or an ISO 8601 date-time (UTC when it has no offset)."""
    try:
        return float(cell)
    except ValueError:
        pass
    s = cell.strip()
    if not s:
        raise ValueError("empty time")
    try:
        d = datetime.fromisoformat(s)
    except ValueError:
        raise ValueError(f"{cell!r} is neither seconds nor an ISO 8601 date-time") from None
    if d.tzinfo is None:
        d = d.replace(tzinfo=UTC)
    return d.timestamp()


class _Column:
    """How one file column is read: its name after the map, and its kind."""

    __slots__ = ("index", "header", "name", "kind", "scale")

    def __init__(self, index: int, header: str, name: str, kind: str, scale: float = 1.0) -> None:
        self.index, self.header, self.name, self.kind, self.scale = index, header, name, kind, scale


def _header(
    path: str, raw: list[str], column_map: Mapping[str, str], wanted: set[str] | None
) -> tuple[_Column, list[_Column], list[_Column], list[str]]:
    notices = []
    if len(raw) == 1 and (";" in raw[0] or "\t" in raw[0]):
        sep = "semicolon" if ";" in raw[0] else "tab"
        raise RecordingError(f"{path}: line 1: the header looks {sep}-separated; recordings are comma-separated (CSV)")
    names: dict[str, int] = {}
    time_col = None
    values, qualities = [], []
    used_map = set()
    for i, h in enumerate(raw):
        h = h.strip()
        if h in column_map:
            used_map.add(h)
        name = column_map.get(h, h).strip()
        if not name:
            raise RecordingError(f"{path}: line 1: column {i + 1} has no name")
        if name in names:
            raise RecordingError(
                f"{path}: line 1: columns {names[name] + 1} and {i + 1} are both "
                f"{name!r}" + (" (after the column map)" if column_map else "")
            )
        names[name] = i
        if name in _TIME_UNITS:
            if time_col is not None:
                raise RecordingError(f"{path}: line 1: two time columns ({time_col.header!r} and {h!r})")
            time_col = _Column(i, h, TIME, "time", _TIME_UNITS[name])
        elif name.endswith(QUALITY_SUFFIX):
            qualities.append(_Column(i, h, name[: -len(QUALITY_SUFFIX)], "quality"))
        else:
            values.append(_Column(i, h, name, "value"))
    unused = [k for k in column_map if k not in used_map]
    if unused:
        notices.append(
            f"column map: {len(unused)} column(s) not in the file: "
            + ", ".join(repr(k) for k in unused[:5])
            + (" ..." if len(unused) > 5 else "")
        )
    if time_col is None:
        shown = ", ".join(repr(h.strip()) for h in raw[:6]) + (", ..." if len(raw) > 6 else "")
        raise RecordingError(
            f"{path}: line 1: no time column 't' (columns: {shown}); map yours in a "
            'column map, e.g. "Time" = "t" (seconds or ISO 8601; "t[min]" for minutes)'
        )
    value_names = {c.name for c in values}
    for q in qualities:
        if q.name not in value_names:
            raise RecordingError(f"{path}: line 1: quality column {q.header!r} has no value column {q.name!r}")
    if wanted is not None:
        values = [c for c in values if c.name in wanted]
        qualities = [c for c in qualities if c.name in wanted]
    return time_col, values, qualities, notices


def _ends_with_newline(path: str) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return True
        f.seek(-1, os.SEEK_END)
        return f.read(1) in (b"\n", b"\r")


def _convert_values(path: str, col: _Column, cells: list[str], lines: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(values, has_value) of one column's cells of one chunk."""
    arr = np.array(cells, dtype=object)
    filled = np.array([c.strip() != "" for c in cells], dtype=bool) if cells else np.zeros(0, bool)
    out = np.full(len(cells), np.nan)
    try:
        out[filled] = arr[filled].astype(float)
    except (ValueError, TypeError):
        for k, c in enumerate(cells):
            if filled[k]:
                try:
                    float(c)
                except ValueError:
                    hint = " (a decimal comma? recordings use '.')" if re.fullmatch(r"\s*-?\d+,\d+\s*", c) else ""
                    raise RecordingError(
                        f"{path}: line {lines[k]}: column {col.header!r}: {c!r} is not a number{hint}"
                    ) from None
        raise
    return out, filled


def _convert_quality(path: str, col: _Column, cells: list[str], lines: list[int]) -> np.ndarray:
    out = np.empty(len(cells), dtype=np.int8)
    for k, c in enumerate(cells):
        code = _QUALITY_CODE.get(c.strip().lower())
        if code is None:
            raise RecordingError(
                f"{path}: line {lines[k]}: column {col.header!r}: quality {c!r} is not good, uncertain or bad"
            )
        out[k] = code
    return out


def _column_quality(v: np.ndarray, has: np.ndarray, q: np.ndarray | None) -> np.ndarray:
    """A value column's quality codes from its values, which cells had one, and its quality
    column's codes (None: no quality column)."""
    if q is not None:
        labelled = q >= 0
        q = np.where(has & ~labelled, GOOD, q)  # a value with an empty quality cell: good
        q = np.where(~has & labelled, BAD, q)  # a quality without a value: a sample with no value
    else:
        q = np.where(has, GOOD, NO_SAMPLE)
    return np.where((q >= 0) & ~np.isfinite(v), BAD, q).astype(np.int8)


def read_recording(
    path: str | Path,
    column_map: Mapping[str, str] | None = None,
    *,
    columns: Iterable[str] | None = None,
    careful: bool = False,
) -> Recording:
    """Read a recording. ``column_map`` renames the file's columns first (vendor name -> kilnd
    name, the time column -> ``t``); ``columns`` (kilnd names) reads only those signals, which
    is faster on a large file. Raises :class:`RecordingError` naming the line of the problem.
    ``careful``: always the line-by-line reader (the same result; for tests and comparisons)."""
    path = str(path)
    column_map = dict(column_map or {})
    wanted = None if columns is None else set(columns)
    if not careful:
        from kilnd.tools.csv_fast import read_fast  # it imports this module

        fast = read_fast(path, column_map, wanted)
        if fast is not None:
            fast.profiles = _profiles_beside(path, wanted)
            return fast
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    notices: list[str] = []
    t_parts, line_parts = [], []
    val_parts: dict[str, list[np.ndarray]] = {}
    has_parts: dict[str, list[np.ndarray]] = {}
    q_parts: dict[str, list[np.ndarray]] = {}
    reader = csv.reader(f)
    with f:
        try:
            try:
                raw = next(reader)
            except StopIteration:
                raise RecordingError(
                    f"{path}: empty file (no header line); a recorder stopped during its warm-up writes nothing"
                ) from None
            time_col, vcols, qcols, notices = _header(path, raw, column_map, wanted)
            width = len(raw)
            chunk: list[list[str]] = []
            chunk_lines: list[int] = []
            short: tuple[int, int] | None = None  # (line, fields) of a row with too few fields

            def convert() -> None:
                tcells = [r[time_col.index] for r in chunk]
                tv = np.empty(len(chunk))
                for k, cell in enumerate(tcells):
                    try:
                        tv[k] = _parse_time(cell) * time_col.scale
                    except ValueError as exc:
                        raise RecordingError(
                            f"{path}: line {chunk_lines[k]}: column {time_col.header!r}: {exc}"
                        ) from None
                    if not math.isfinite(tv[k]):
                        raise RecordingError(f"{path}: line {chunk_lines[k]}: time {tcells[k]!r} is not finite")
                t_parts.append(tv)
                line_parts.append(np.asarray(chunk_lines, dtype=np.int64))
                for c in vcols:
                    v, has = _convert_values(path, c, [r[c.index] for r in chunk], chunk_lines)
                    val_parts.setdefault(c.name, []).append(v)
                    has_parts.setdefault(c.name, []).append(has)
                for c in qcols:
                    q_parts.setdefault(c.name, []).append(
                        _convert_quality(path, c, [r[c.index] for r in chunk], chunk_lines)
                    )
                chunk.clear()
                chunk_lines.clear()

            for row in reader:
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # a blank line
                if short is not None:
                    raise RecordingError(f"{path}: line {short[0]}: {short[1]} fields, the header has {width}")
                if len(row) != width:
                    if len(row) < width:
                        short = (reader.line_num, len(row))  # an error unless it is the cut-off last line
                        continue
                    raise RecordingError(f"{path}: line {reader.line_num}: {len(row)} fields, the header has {width}")
                chunk.append(row)
                chunk_lines.append(reader.line_num)
                if len(chunk) >= _CHUNK_ROWS:
                    convert()
            if short is not None:
                if _ends_with_newline(path):
                    raise RecordingError(f"{path}: line {short[0]}: {short[1]} fields, the header has {width}")
                notices.append(f"line {short[0]}: the last line is cut off (a writer stopped mid-line); ignored")
            if chunk:
                convert()
        except csv.Error as exc:
            raise RecordingError(f"{path}: line {reader.line_num}: not valid CSV: {exc}") from None
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start} of a block)") from None
    profiles = _profiles_beside(path, wanted)
    if not t_parts:
        if profiles:  # a recording of profiles alone
            return Recording(np.zeros(0), {}, {}, path, notices, np.zeros(0, dtype=np.int64), profiles)
        raise RecordingError(f"{path}: no data rows after the header")
    t = np.concatenate(t_parts)
    lines = np.concatenate(line_parts)
    back = np.nonzero(np.diff(t) < 0)[0]
    if back.size:
        k = int(back[0]) + 1
        raise RecordingError(f"{path}: line {lines[k]}: time goes backwards ({t[k]!r} after {t[k - 1]!r})")
    values, quality = {}, {}
    for c in vcols:
        v = np.concatenate(val_parts[c.name])
        has = np.concatenate(has_parts[c.name])
        q = np.concatenate(q_parts[c.name]) if c.name in q_parts else None
        values[c.name], quality[c.name] = v, _column_quality(v, has, q)
    return Recording(t, values, quality, path, notices, lines, profiles)


def _profiles_beside(path: str, wanted: set[str] | None) -> dict:
    from kilnd.tools.profile_csv import profiles_path, read_profiles

    side = profiles_path(path)
    return read_profiles(side, wanted) if side.exists() else {}


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
def _value_text(value) -> tuple[str, bool]:
    """(cell text, finite) of a sample value."""
    if value is None:
        return "", False
    if value is True or value is False:
        return ("1.0" if value else "0.0"), True
    v = float(value)  # numpy scalars too; repr of a plain float reads back exactly
    if v - v != 0.0:
        return "", False
    return repr(v), True


class RecordingWriter:
    """Write samples to a recording file, one row per ``ts`` in time order.

    ``add(name, ts, value, quality)`` from one thread (the caller serialises), ``tick()``
    regularly (it writes rows that are complete and flushes), ``close()`` at the end (writes
    everything still pending, flushes and fsyncs). ``columns``: the signals, in header order, or
    None to learn them during ``warmup_s`` (see the module docstring). ``hold_s``: how long a row
    stays open for samples of the same ``ts`` after its first one arrived. ``on_notice`` gets
    each one-line notice (a skipped column, late samples)."""

    def __init__(
        self,
        path: str | Path,
        columns: Iterable[str] | None = None,
        *,
        warmup_s: float = 2.5,
        hold_s: float = 0.25,
        flush_interval_s: float = 0.5,
        fsync_interval_s: float | None = None,
        overwrite: bool = True,
        clock: Callable[[], float] = time.monotonic,
        on_notice: Callable[[str], None] | None = None,
    ) -> None:
        if not flush_interval_s > 0 or hold_s < 0 or warmup_s < 0:
            raise ValueError("need flush_interval_s > 0, hold_s >= 0, warmup_s >= 0")
        if columns is not None:
            columns = list(columns)
            for c in columns:
                self._check_name(c)  # before the file is created
        self.path = str(path)
        self.hold_s, self.flush_interval_s, self.warmup_s = hold_s, flush_interval_s, warmup_s
        self.fsync_interval_s = fsync_interval_s
        self._clock = clock
        self._notice = on_notice or (lambda msg: None)
        self._file = open(self.path, "wb" if overwrite else "xb", buffering=0)
        self.columns: list[str] | None = None
        self._index: dict[str, int] = {}
        self._seen: dict[str, None] = {}  # signals seen during warm-up, in arrival order
        self._pending: dict[float, dict[str, tuple[str, str]]] = {}
        self._arrival: dict[float, float] = {}
        self._first_arrival: float | None = None
        self._last_written = -math.inf
        self._buf: list[str] = []
        self._last_flush = clock()
        self._last_fsync = self._last_flush
        self.rows = 0
        self.skipped: dict[str, int] = {}
        self.late = 0
        self.closed = False
        self._learnt = columns is None  # the header comes from the warm-up
        if columns is not None:
            self._write_header(columns)

    # -- header --------------------------------------------------------------------------------
    def _write_header(self, columns: list[str]) -> None:
        for c in columns:
            self._check_name(c)
        if len(set(columns)) != len(columns):
            raise ValueError("duplicate column names")
        self.columns = columns
        self._index = {}
        self._single = set()  # columns without a quality column (#std)
        cells = [TIME]
        for c in columns:
            self._index[c] = len(cells)
            if c.endswith(STD_SUFFIX):
                self._single.add(c)
                cells.append(c)
            else:
                cells += [c, c + QUALITY_SUFFIX]
        s = io.StringIO()
        csv.writer(s, lineterminator="\n").writerow(cells)
        self._buf.append(s.getvalue())
        self._width = len(cells)

    @staticmethod
    def _check_name(name: str) -> None:
        base = name[: -len(STD_SUFFIX)] if name.endswith(STD_SUFFIX) else name
        if not base or base in _TIME_UNITS or "#" in base:
            raise ValueError(
                f"{name!r} cannot be a column name (empty, a time column, or a '#' other than a final {STD_SUFFIX!r})"
            )

    # -- samples -------------------------------------------------------------------------------
    def add(self, name: str, ts: float, value, quality: str = "good") -> bool:
        """Queue one sample; False if it was skipped (a column not in the header, a late sample)."""
        if self.closed:
            raise ValueError("the recording is closed")
        if self.columns is not None and name not in self._index:
            n = self.skipped.get(name, 0)
            self.skipped[name] = n + 1
            if n == 0:
                why = (
                    "first seen after the warm-up, when the header was written"
                    if self._learnt
                    else "not one of the recording's columns"
                )
                self._notice(f"{name}: {why}; not recorded")
            return False
        if self.columns is None:
            if name not in self._seen:
                try:
                    self._check_name(name)
                except ValueError as exc:
                    self.skipped[name] = self.skipped.get(name, 0) + 1
                    self._notice(f"{exc}; not recorded")
                    return False
                self._seen[name] = None
        ts = float(ts)
        if not math.isfinite(ts):
            raise ValueError(f"{name}: ts must be finite seconds, got {ts!r}")
        if ts <= self._last_written:
            self.late += 1
            if self.late == 1:
                self._notice(
                    f"{name}: a sample arrived after its row (t={ts!r}) was written; late samples "
                    "are dropped and counted"
                )
            return False
        text, finite = _value_text(value)
        if quality not in _QUALITY_CODE or quality == "":
            quality = "bad"
        if not finite:
            quality = "bad"
        row = self._pending.get(ts)
        now = self._clock()
        if row is None:
            row = self._pending[ts] = {}
            self._arrival[ts] = now
            if self._first_arrival is None:
                self._first_arrival = now
        row[name] = (text, quality)
        return True

    def tick(self) -> None:
        """Write the rows whose hold time is over (and every earlier one), flush when due."""
        now = self._clock()
        if self.columns is None:
            if self._first_arrival is None or now - self._first_arrival < self.warmup_s:
                return
            self._write_header(sorted(self._seen, key=natural_key))
        if self._pending:
            due = [ts for ts, a in self._arrival.items() if now - a >= self.hold_s]
            if due:
                self.emit(max(due))
        if self._buf and now - self._last_flush >= self.flush_interval_s:
            self.flush()
        if self.fsync_interval_s is not None and now - self._last_fsync >= self.fsync_interval_s:
            os.fsync(self._file.fileno())
            self._last_fsync = now

    def emit(self, upto: float | None = None, before: float | None = None) -> None:
        """Write the pending rows with ts <= ``upto`` and ts < ``before`` (all of them by
        default), in time order."""
        if self.columns is None:
            self._write_header(sorted(self._seen, key=natural_key))
        stamps = sorted(ts for ts in self._pending if (upto is None or ts <= upto) and (before is None or ts < before))
        index, width, buf, single = self._index, self._width, self._buf, self._single
        for ts in stamps:
            cells = [""] * width
            cells[0] = repr(ts)
            for name, (text, q) in self._pending.pop(ts).items():
                j = index[name]
                cells[j] = text
                if name not in single:
                    cells[j + 1] = q
            del self._arrival[ts]
            buf.append(",".join(cells) + "\n")
        if stamps:
            self._last_written = stamps[-1]
            self.rows += len(stamps)

    def add_rows(self, series: Mapping[str, Iterable[tuple[float, object, str]]], before: float | None = None) -> None:
        """`add` of every sample of ``series`` (name -> its samples (ts, value, quality)), then
        `emit` (before=``before``): the same rows, built a column at a time instead of a dict
        per sample. Samples at or after ``before`` wait in the pending rows as add() leaves them;
        anything add() would refuse or note (a column not in the header, a late sample, no
        header yet) goes through add() itself."""
        if self.closed:
            raise ValueError("the recording is closed")
        items = [(name, list(samples)) for name, samples in series.items()]
        last = self._last_written
        simple = self.columns is not None
        for name, samples in items:
            if not simple:
                break
            if samples:
                stamps = [s[0] for s in samples]
                lo, hi = min(stamps), max(stamps)
                simple = name in self._index and lo > last and math.isfinite(lo) and math.isfinite(hi)
        if not simple:
            batch = sorted(((ts, name, v, q) for name, samples in items for ts, v, q in samples), key=lambda s: s[0])
            for ts, name, v, q in batch:
                self.add(name, ts, v, q)
            self.emit(before=before)
            return
        index, width, single, codes = self._index, self._width, self._single, _QUALITY_CODE
        rows: dict[float, list[str]] = {}

        def row(ts: float) -> list[str]:
            cells = rows.get(ts)
            if cells is None:
                cells = rows[ts] = [""] * width
                cells[0] = repr(ts)
            return cells

        for ts in [ts for ts in self._pending if before is None or ts < before]:  # rows now complete
            cells = row(ts)
            for name, (text, q) in self._pending.pop(ts).items():
                j = index[name]
                cells[j] = text
                if name not in single:
                    cells[j + 1] = q
            del self._arrival[ts]
        for name, samples in items:
            j = index[name]
            with_quality = name not in single
            for ts, value, quality in samples:
                ts = float(ts)
                if before is not None and ts >= before:
                    self.add(name, ts, value, quality)  # its row may still get samples
                    continue
                got = rows.get(ts)
                cells = row(ts) if got is None else got
                if value.__class__ is float and value - value == 0.0:  # _value_text's usual case
                    cells[j] = repr(value)
                    finite = True
                else:
                    cells[j], finite = _value_text(value)
                if with_quality:
                    cells[j + 1] = quality if finite and quality in codes and quality != "" else "bad"
        if rows:
            stamps = sorted(rows)
            self._buf.extend(",".join(rows[ts]) + "\n" for ts in stamps)
            self._last_written = stamps[-1]
            self.rows += len(stamps)

    def flush(self) -> None:
        """Hand whole lines to the OS in one write (a killed process loses no partial line)."""
        if not self._buf:
            return
        data = "".join(self._buf).encode("utf-8")
        self._buf.clear()
        view = memoryview(data)
        while view:
            n = self._file.write(view)
            view = view[n:]
        self._last_flush = self._clock()

    def close(self) -> None:
        if self.closed:
            return
        try:
            if self.columns is not None or self._seen:
                self.emit()
            self.flush()
            os.fsync(self._file.fileno())
        finally:
            self.closed = True
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_history(
    path: str | Path, history: Mapping[str, Iterable[tuple[float, object, str]]], signals: Iterable[str] | None = None
) -> int:
    """Write a MemoryPublisher-style history ({signal: [(ts, value, quality), ...]}) as a
    recording; ``signals`` picks and orders the columns (default: all with a sample, natural
    order). Returns the number of rows."""
    if signals is None:
        signals = sorted((k for k, h in history.items() if h), key=natural_key)
    signals = list(signals)

    # Merge the per-signal series (each in time order) so that rows can be written as they
    # complete: memory stays bounded by a block of rows, not the whole history.
    def stream(k: int, name: str):
        return ((ts, k, v, q) for ts, v, q in history.get(name, ()) if ts is not None)

    streams = [stream(k, name) for k, name in enumerate(signals)]
    with RecordingWriter(path, signals, hold_s=0.0) as w:
        pending = 0
        last = None
        for ts, k, value, quality in heapq.merge(*streams, key=lambda s: s[0]):
            if ts != last:
                pending += 1
                last = ts
                if pending >= 1024:
                    w.emit(before=ts)
                    w.flush()
                    pending = 1
            w.add(signals[k], ts, value, quality)
    return w.rows
