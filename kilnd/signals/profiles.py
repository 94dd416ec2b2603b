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
turn it into the payload and back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from kilnd.signals.quality import LABELS, Quality

__all__ = ["PROFILE_FIELDS", "AxialProfile", "is_profile", "parse_profile", "profile_payload"]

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


def profile_payload(
    positions_m: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    unit: str,
    quality: Sequence[int] | np.ndarray | int | str,
    ts: float,
    revolution: int,
) -> dict[str, Any]:
    """The documented payload of one profile (values NaN -> null, bad)."""
    vals = np.asarray(values, dtype=float)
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
