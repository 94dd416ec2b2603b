"""Axial profiles: values along the kiln, one message per revolution (a shell scanner's image
reduced to a profile, or an estimate per section), and their bus payload.

The payload (JSON, ``application/json``), e.g. on ``{prefix}/shell/profile``::

    {"positions_m": [0.0, 0.1, ...], "values": [231.5, null, ...], "unit": "degC",
     "quality": ["good", "bad", ...], "ts": 1765555200.0, "revolution": 1234}

- ``positions_m``: axial position of each point in metres from the kiln's inlet, increasing.
- ``values``: one per position; ``null`` where there is no value (a blocked view, a dropout).
- ``quality``: one label for the whole profile, or one per point (``good``/``uncertain``/``bad``);
  a ``null`` value is ``bad`` whatever its label.
- ``ts``: Unix time of the revolution; ``revolution``: the scanner's revolution counter.

:class:`AxialProfile` is the preallocated in-memory form a reader fills in place (no
allocation per revolution) and a task reads; :func:`profile_payload` and :func:`parse_profile`
turn it into the payload and back. :class:`ProfileEncoder` writes the payload's JSON bytes for
the bus, the same bytes as ``json.dumps`` of :func:`profile_payload` (compact separators) made
in bulk: positions, which rarely change, are encoded once per change, and values rounded to a
fixed number of decimals are formatted by numpy as one character matrix, not per value
(``benchmarks/profile_encoding.py``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import orjson

from kilnd.signals.quality import LABELS, Quality

__all__ = [
    "PROFILE_FIELDS",
    "AxialProfile",
    "Decimals",
    "ProfileEncoder",
    "is_profile",
    "json_numbers",
    "parse_profile",
    "profile_payload",
]

# Decimals of (positions, values) a profile is published with: None keeps every digit (repr).
Decimals = tuple[int | None, int | None]

PROFILE_FIELDS = ("positions_m", "values", "unit", "quality", "ts", "revolution")
_CODE = {label: i for i, label in enumerate(LABELS)}


class AxialProfile:
    """Up to ``capacity`` points along the kiln; ``n`` of them hold the latest revolution.

    ``revolution`` is -1 until the first one; a reader bumps it (and sets ``ts``) each time it
    writes a new revolution, so a task sees a new one by comparing counters."""

    __slots__ = ("capacity", "n", "positions_m", "values", "quality", "revolution", "ts", "unit")

    def __init__(self, capacity: int, unit: str = "degC") -> None:
        if capacity < 1:
            raise ValueError("a profile holds at least one point")
        self.capacity = capacity
        self.n = 0
        self.positions_m = np.full(capacity, np.nan)
        self.values = np.full(capacity, np.nan)
        self.quality = np.full(capacity, int(Quality.BAD), dtype=np.int8)
        self.revolution = -1
        self.ts = -math.inf
        self.unit = unit

    def set(
        self,
        positions_m: Sequence[float] | np.ndarray,
        values: Sequence[float] | np.ndarray,
        quality: Sequence[int] | np.ndarray | int,
        revolution: int,
        ts: float,
    ) -> None:
        """Write one revolution (copied into the preallocated arrays; extra points are an error)."""
        n = len(positions_m)
        if n > self.capacity or len(values) != n:
            raise ValueError(f"a profile of {n} positions and {len(values)} values does not fit {self.capacity}")
        self.positions_m[:n] = positions_m
        self.values[:n] = values
        self.quality[:n] = quality
        bad = ~np.isfinite(self.values[:n])
        self.quality[:n][bad] = int(Quality.BAD)
        self.n = n
        self.revolution = int(revolution)
        self.ts = float(ts)

    def view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, values, quality) of the latest revolution (views, not copies)."""
        n = self.n
        return self.positions_m[:n], self.values[:n], self.quality[:n]


def _rounded(x: Sequence[float] | np.ndarray, decimals: int | None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return a if decimals is None else np.round(a, decimals)


def profile_payload(
    positions_m: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    unit: str,
    quality: Sequence[int] | np.ndarray | int | str,
    ts: float,
    revolution: int,
    decimals: Decimals = (None, None),
) -> dict[str, Any]:
    """The documented payload of one profile (values NaN -> null, bad); ``decimals`` rounds the
    positions and the values (None: as they are)."""
    positions_m = _rounded(positions_m, decimals[0])
    vals = _rounded(values, decimals[1])
    finite = np.isfinite(vals)
    out_values = [float(v) if ok else None for v, ok in zip(vals.tolist(), finite.tolist())]
    if isinstance(quality, str):
        q: str | list[str] = quality if finite.all() else [quality if ok else "bad" for ok in finite.tolist()]
    elif isinstance(quality, (int, np.integer)):
        label = LABELS[int(quality)]
        q = label if finite.all() else [label if ok else "bad" for ok in finite.tolist()]
    else:
        codes = np.where(finite, np.asarray(quality, dtype=np.int8), int(Quality.BAD))
        q = [LABELS[c] for c in codes.tolist()]
    return {
        "positions_m": [float(x) for x in np.asarray(positions_m, dtype=float).tolist()],
        "values": out_values,
        "unit": unit,
        "quality": q,
        "ts": float(ts),
        "revolution": int(revolution),
    }


# ---------------------------------------------------------------------------------------------
# the bus encoding, in bulk
# ---------------------------------------------------------------------------------------------
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def json_numbers(values: Sequence[float] | np.ndarray, decimals: int | None) -> bytes:
    """``v1,v2,...``: the JSON numbers of ``values`` rounded as ``np.round(values, decimals)``
    rounds them (None: as they are), each the text ``repr()`` gives (``231.5``, ``231.0``,
    ``-0.0``), ``null`` where not finite: by orjson, all at once (~30 ns a value), unless a
    magnitude below 1e-4 is among them, which orjson writes otherwise (``0.00005``, ``1e-8``):
    then per value."""
    v = np.asarray(values, dtype=float).ravel()
    if decimals is not None:
        with np.errstate(over="ignore"):  # 1e308 rounded overflows: inf, no value
            v = np.round(v, decimals)
    if not v.size:
        return b""
    text = orjson.dumps(np.ascontiguousarray(v), option=_NUMPY)
    if b"e-" not in text and b"0.0000" not in text:  # what repr writes (kilnd.bus.encoding.repr_like)
        return text[1:-1]
    return ",".join(repr(x) if x - x == 0.0 else "null" for x in v.tolist()).encode()


def _label_cells() -> tuple[np.ndarray, np.ndarray]:
    """Each quality label's text ``"label",`` as a row of bytes (zero-padded), and its length."""
    cells = [f'"{label}",'.encode() for label in LABELS]
    table = np.zeros((len(cells), max(map(len, cells))), dtype=np.uint8)
    for i, cell in enumerate(cells):
        table[i, : len(cell)] = np.frombuffer(cell, dtype=np.uint8)
    return table, np.array([len(cell) for cell in cells])


_LABEL_CELLS, _LABEL_LEN = _label_cells()


def _labels(codes: np.ndarray) -> bytes:
    """``"good","bad",...`` of quality codes, made at once."""
    if codes.size == 0:
        return b""
    c = codes.astype(np.intp)
    keep = np.arange(_LABEL_CELLS.shape[1]) < _LABEL_LEN[c][:, None]
    return _LABEL_CELLS[c][keep].tobytes()[:-1]


def _json_float(x: float) -> bytes:
    return repr(float(x)).encode() if math.isfinite(x) else b"null"


class ProfileEncoder:
    """The bus payload of one profile signal, as JSON bytes: ``encode(...)`` gives the bytes of
    ``json.dumps(profile_payload(..., decimals), separators=(",", ":"))`` (kilnd.bus.encoding's
    form). The positions' text is kept while the positions do not change (a scanner's points, a
    task's section centres), the quality labels' while they do not; the values are formatted in
    bulk (:func:`json_numbers`). Positions that are not finite and increasing
    once rounded (what :func:`parse_profile` refuses) raise ValueError. Not thread-safe: one
    encoder per publishing thread and signal."""

    __slots__ = ("unit", "decimals", "_head", "_positions", "_positions_text", "_codes", "_codes_text")

    def __init__(self, unit: str, decimals: Decimals = (None, None)) -> None:
        self.unit = unit
        self.decimals = decimals
        self._head = b',"unit":' + json.dumps(unit, ensure_ascii=False).encode("utf-8") + b',"quality":'
        self._positions = np.zeros(0)
        self._positions_text = b""
        self._codes = np.zeros(0, dtype=np.int8)
        self._codes_text = b"[]"

    def _labels(self, codes: np.ndarray) -> bytes:
        """The per-point labels, kept while they do not change (tyre bands, a steady view)."""
        if codes.shape != self._codes.shape or not np.array_equal(codes, self._codes):
            self._codes = codes.copy()
            self._codes_text = b"[" + _labels(codes) + b"]"
        return self._codes_text

    def encode(
        self,
        positions_m: Sequence[float] | np.ndarray,
        values: Sequence[float] | np.ndarray,
        quality: Sequence[int] | np.ndarray | int | str,
        ts: float,
        revolution: int,
    ) -> bytes:
        pos = np.asarray(positions_m, dtype=float)
        if pos.shape != self._positions.shape or not np.array_equal(pos, self._positions):
            sent = _rounded(pos, self.decimals[0])
            if not (np.isfinite(sent).all() and (np.diff(sent) > 0).all()):
                raise ValueError("positions_m must be finite and increasing (as rounded)")
            self._positions = pos.copy()
            self._positions_text = json_numbers(pos, self.decimals[0])
        vals = np.asarray(values, dtype=float)
        if vals.shape != pos.shape:
            raise ValueError(f"{vals.size} values for {pos.size} positions")
        finite = np.isfinite(vals)
        if isinstance(quality, (str, int, np.integer)):
            label = quality if isinstance(quality, str) else LABELS[int(quality)]
            if label not in _CODE:
                raise ValueError(f"quality {label!r} is not one of {', '.join(LABELS)}")
            if finite.all():
                q = json.dumps(label).encode()
            else:
                q = self._labels(np.where(finite, _CODE[label], int(Quality.BAD)).astype(np.int8))
        else:
            codes = np.asarray(quality, dtype=np.int8)
            if codes.shape != vals.shape:
                raise ValueError(f"{codes.size} quality codes for {vals.size} values")
            q = self._labels(np.where(finite, codes, int(Quality.BAD)).astype(np.int8))
        return b"".join(
            (
                b'{"positions_m":[',
                self._positions_text,
                b'],"values":[',
                json_numbers(vals, self.decimals[1]),
                b"]",
                self._head,
                q,
                b',"ts":',
                _json_float(ts),
                b',"revolution":',
                b"%d" % int(revolution),
                b"}",
            )
        )


def is_profile(obj: Any) -> bool:
    """Whether a decoded payload is a profile (it has positions and values)."""
    return isinstance(obj, dict) and "positions_m" in obj and "values" in obj


def parse_profile(obj: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, float, int]:
    """(positions, values, quality codes, unit, ts, revolution) of a payload; ValueError if it
    is not a well-formed profile."""
    if not is_profile(obj):
        raise ValueError("not a profile: needs positions_m and values")
    pos, vals = obj["positions_m"], obj["values"]
    if not isinstance(pos, list) or not isinstance(vals, list) or len(pos) != len(vals):
        raise ValueError("positions_m and values must be lists of one length")
    try:
        positions = np.array([float(x) for x in pos])
        values = np.array([math.nan if v is None else float(v) for v in vals])
    except (TypeError, ValueError):
        raise ValueError("positions_m and values must be numbers (values may be null)") from None
    if positions.size and not (np.all(np.isfinite(positions)) and np.all(np.diff(positions) > 0)):
        raise ValueError("positions_m must be finite and increasing")
    q = obj.get("quality", "good")
    if isinstance(q, str):
        if q not in _CODE:
            raise ValueError(f"quality {q!r} is not one of {', '.join(LABELS)}")
        codes = np.full(len(values), _CODE[q], dtype=np.int8)
    elif isinstance(q, list) and len(q) == len(values) and all(isinstance(x, str) and x in _CODE for x in q):
        codes = np.array([_CODE[x] for x in q], dtype=np.int8)
    else:
        raise ValueError("quality must be one label or one label per value")
    codes[~np.isfinite(values)] = int(Quality.BAD)
    unit = obj.get("unit", "")
    ts = obj.get("ts")
    rev = obj.get("revolution", -1)
    if (
        not isinstance(unit, str)
        or not isinstance(ts, (int, float))
        or isinstance(rev, bool)
        or not isinstance(rev, int)
    ):
        raise ValueError("unit must be a string, ts a number and revolution an integer")
    return positions, values, codes, unit, float(ts), rev
