"""The vectorised reader of recordings: whole columns at once, for the files that need no care.

:func:`kilnd.tools.csv_format.read_recording` tries this first. It reads a file whose body is
plain (no quotes, no carriage return, no blank or short line, a newline at its end: every file
kilnd writes, and most exports) in blocks of about 4 MB: each block split once into cells, each
column taken as a list slice of them and converted by its kind (`CONVERTERS`: one function per
column kind, so another kind, e.g. a profile column, is one more entry). Anything out of the
ordinary, or a cell a converter cannot take, returns None, and the careful reader reads the file
instead and names the line of the problem; so both readers give the same `Recording` for every
file this one reads (tests/test_recording.py checks that on the edge cases), and every error
message stays the careful reader's.

The cost is the float parsing of every cell (about 0.35 us each); a quality cell is a dict look-up.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from kilnd.tools import csv_format as fmt

__all__ = ["CONVERTERS", "read_fast"]

BLOCK_CHARS = 1 << 22  # the text converted at a time: bounds the memory of the cell lists


class _Fallback(Exception):
    """Not for this reader: let the careful one read the file (and say what is wrong)."""


def _floats(cells: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(values, has a value) of a value column's cells; an empty cell is NaN, no value."""
    try:
        return np.array(cells, dtype=float), np.ones(len(cells), dtype=bool)
    except ValueError:
        pass
    nan = math.nan
    try:
        values = np.array([float(c) if c else nan for c in cells])
    except ValueError:
        raise _Fallback from None  # not a number (or blank but not empty): the careful reader
    return values, np.array([c != "" for c in cells], dtype=bool)


def _times(cells: list[str], col: fmt._Column) -> np.ndarray:
    """Seconds of the time column (numbers, else ISO 8601 date-times), scaled by its unit."""
    try:
        t = np.array(cells, dtype=float)
    except ValueError:
        try:
            t = np.array([fmt._parse_time(c) for c in cells])
        except ValueError:
            raise _Fallback from None
    if col.scale != 1.0:
        t = t * col.scale
    return t


def _qualities(cells: list[str]) -> np.ndarray:
    codes = fmt._QUALITY_CODE
    try:
        return np.array([codes[c] for c in cells], dtype=np.int8)
    except KeyError:
        pass
    try:  # " Good", "BAD": what the careful reader accepts too
        return np.array([codes[c.strip().lower()] for c in cells], dtype=np.int8)
    except KeyError:
        raise _Fallback from None


# Column kind (fmt._Column.kind) -> converter of a block's cells of one column.
CONVERTERS: dict[str, Callable[..., object]] = {"time": _times, "value": _floats, "quality": _qualities}


def _blocks(text: str, start: int):
    """Blocks of whole lines from ``start``, each about BLOCK_CHARS long."""
    end = len(text)
    while start < end:
        stop = min(start + BLOCK_CHARS, end)
        if stop < end:
            stop = text.rfind("\n", start, stop) + 1
            if stop <= start:  # one line longer than a block
                stop = text.find("\n", start + BLOCK_CHARS) + 1
        yield text[start:stop]
        start = stop


def read_fast(path: str, column_map: Mapping[str, str], wanted: set[str] | None) -> fmt.Recording | None:
    """The recording, or None when this reader does not take the file (see the module doc)."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError):
        return None  # the careful reader says why
    first = text.find("\n")
    if first < 0 or '"' in text or "\r" in text or not text.endswith("\n") or "\n\n" in text:
        return None
    raw = text[:first].split(",")
    try:
        time_col, vcols, qcols, notices = fmt._header(path, raw, column_map, wanted)
    except fmt.RecordingError:
        return None
    width = len(raw)
    if first + 1 >= len(text):
        return None  # no data rows: the careful reader's message
    t_parts: list[np.ndarray] = []
    v_parts: dict[str, list[np.ndarray]] = {c.name: [] for c in vcols}
    has_parts: dict[str, list[np.ndarray]] = {c.name: [] for c in vcols}
    q_parts: dict[str, list[np.ndarray]] = {c.name: [] for c in qcols}
    try:
        for block in _blocks(text, first + 1):
            rows = block.count("\n")
            cells = block.replace("\n", ",").split(",")
            cells.pop()  # after the last newline
            if len(cells) != rows * width:
                return None  # a line with too few or too many fields
            t_parts.append(_times(cells[time_col.index :: width], time_col))
            for c in vcols:
                v, has = _floats(cells[c.index :: width])
                v_parts[c.name].append(v)
                has_parts[c.name].append(has)
            for c in qcols:
                q_parts[c.name].append(_qualities(cells[c.index :: width]))
    except _Fallback:
        return None
    t = np.concatenate(t_parts)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        return None  # the careful reader names the line
    values, quality = {}, {}
    for c in vcols:
        v = np.concatenate(v_parts[c.name])
        has = np.concatenate(has_parts[c.name])
        q = np.concatenate(q_parts[c.name]) if c.name in q_parts else None
        values[c.name], quality[c.name] = v, fmt._column_quality(v, has, q)
    return fmt.Recording(t, values, quality, path, notices, np.arange(2, len(t) + 2, dtype=np.int64))
