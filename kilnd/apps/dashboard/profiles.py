"""The dashboard's axial profiles: the latest of each profile key, its hot spots, and a heat map
of the last revolutions (revolutions x position) to draw the kiln over time.

A profile (``shell/profile``, ``thermal/profile/ti_hat``; kilnd.signals.profiles' payload) is
sent to the browsers once per revolution, compact: ``{"z": positions, "v": values (null: none),
"q": quality codes, "u": unit, "rev", "ts", "rt", "qs": the profile's quality as a whole,
"hot": [[start m, end m, peak], ...], "grid": [z0, dz, bins]}``; an update also carries the
heat-map rows added since the last one (``"rows": [[ts, rev, row], ...]``: two revolutions
within one push interval are both drawn).

Hot spots are the runs of points at or above ``hot_c`` (``--hot-spot``, 400 degC) of a shell
profile (a key under ``shell/``): what a shell scanner alarm looks at.

The heat map keeps, per key, the last ``rows`` revolutions binned onto a fixed grid of at most
``bins`` columns (set by the key's first profile, from its first to its last position): each
bin holds the **max** of the valid points in it, so a hot spot narrower than a bin still shows;
a bin with none is null. Values are rounded to 0.1 degC.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from kilnd.signals.profiles import parse_profile
from kilnd.tools.profile_view import overall_quality

__all__ = ["HEAT_BINS", "HEAT_ROWS", "HOT_SPOT_C", "ProfileStore"]

HEAT_BINS = 240
HEAT_ROWS = 480  # 4 h of 30 s revolutions
HOT_SPOT_C = 400.0
SHELL = "shell/"


def _round(a: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(x) else round(x, 1) for x in a.tolist()]


def hot_spots(z: np.ndarray, v: np.ndarray, hot_c: float) -> list[list[float]]:
    """[start m, end m, peak] of each run of points at or above ``hot_c``."""
    with np.errstate(invalid="ignore"):
        hot = v >= hot_c
    d = np.diff(np.concatenate(([0], hot.view(np.int8), [0])))
    return [
        [float(z[a]), float(z[b - 1]), round(float(np.max(v[a:b])), 1)]
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))
    ]


class _Heat:
    def __init__(self, z: np.ndarray, bins: int, rows: int) -> None:
        z0, z1 = float(z[0]), float(z[-1])
        n = max(1, min(bins, z.size))
        self.z0, self.dz, self.n = z0, (z1 - z0) / n if z1 > z0 else 1.0, n
        self.rows: deque[tuple[float, int, list[float | None]]] = deque(maxlen=rows)

    def row(self, z: np.ndarray, v: np.ndarray) -> list[float | None]:
        b = np.clip(((z - self.z0) / self.dz).astype(int), 0, self.n - 1)
        out = np.full(self.n, np.nan)
        ok = np.isfinite(v)
        np.fmax.at(out, b[ok], v[ok])
        return _round(out)


class ProfileStore:
    """Not thread-safe: the dashboard state's lock guards it."""

    def __init__(self, hot_c: float = HOT_SPOT_C, bins: int = HEAT_BINS, rows: int = HEAT_ROWS) -> None:
        self.hot_c, self.bins, self.rows = hot_c, bins, rows
        self.latest: dict[str, dict[str, Any]] = {}
        self._heat: dict[str, _Heat] = {}
        self._new_rows: dict[str, list[tuple[float, int, list[float | None]]]] = {}
        self.rejected = 0

    def add(self, key: str, obj: dict[str, Any], rt: float) -> bool:
        """One profile payload; False (and counted) if it is malformed."""
        try:
            z, v, q, unit, ts, rev = parse_profile(obj)
        except ValueError:
            self.rejected += 1
            return False
        if z.size == 0:
            self.rejected += 1
            return False
        heat = self._heat.get(key)
        if heat is None:
            heat = self._heat[key] = _Heat(z, self.bins, self.rows)
        row = heat.row(z, v)
        last = heat.rows[-1] if heat.rows else None
        if last is None or (ts, rev) != (last[0], last[1]):
            heat.rows.append((ts, rev, row))
            self._new_rows.setdefault(key, []).append((ts, rev, row))
        single = obj.get("quality") if isinstance(obj.get("quality"), str) else None
        self.latest[key] = {
            "z": [round(x, 3) for x in z.tolist()],
            "v": _round(v),
            "q": q.tolist(),
            "u": unit,
            "rev": rev,
            "ts": ts,
            "rt": rt,
            "qs": overall_quality(v, q, single),
            "hot": hot_spots(z, v, self.hot_c) if key.startswith(SHELL) else [],
            "grid": [heat.z0, heat.dz, heat.n],
        }
        return True

    def take_update(self, key: str) -> dict[str, Any]:
        """The latest profile of ``key`` with the heat-map rows added since the last call."""
        return {**self.latest[key], "rows": self._new_rows.pop(key, [])}

    def heatmap(self, key: str, window_s: float) -> dict[str, Any] | None:
        """The heat map's rows of the last ``window_s`` before its newest revolution."""
        heat = self._heat.get(key)
        if heat is None:
            return None
        t_end = heat.rows[-1][0] if heat.rows else 0.0
        rows = [r for r in heat.rows if r[0] >= t_end - window_s]
        return {
            "key": key,
            "grid": [heat.z0, heat.dz, heat.n],
            "t": [r[0] for r in rows],
            "rev": [r[1] for r in rows],
            "v": [r[2] for r in rows],
        }
