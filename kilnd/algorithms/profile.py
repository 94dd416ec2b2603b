"""Piecewise profiles of time: set points, speed references, burden mass, ambient temperature.

A `Profile` maps simulated time t (s) to a value. ``kind="step"`` holds each point's value until
the next point (zero-order hold); ``kind="linear"`` interpolates between points. Before the first
point the first value holds, after the last point the last value holds. Two points at the same
time make a jump in a linear profile (the later one wins from that instant on).

Look-up is a bisection on a precomputed tuple of times, so `value` costs about a microsecond and
can be called from the 1 kHz drive plant.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable
from typing import Literal

__all__ = ["Profile"]


class Profile:
    """Piecewise-constant or piecewise-linear function of time."""

    __slots__ = ("_t", "_v", "kind")

    def __init__(
        self,
        points: Iterable[tuple[float, float]],
        kind: Literal["step", "linear"] = "step",
    ) -> None:
        pts = [(float(t), float(v)) for t, v in points]
        if not pts:
            raise ValueError("a profile needs at least one point")
        if kind not in ("step", "linear"):
            raise ValueError(f"kind must be 'step' or 'linear', got {kind!r}")
        for t, v in pts:
            if not (math.isfinite(t) and math.isfinite(v)):
                raise ValueError(f"profile points must be finite, got {(t, v)}")
        for (t0, _), (t1, _) in zip(pts, pts[1:]):
            if t1 < t0:
                raise ValueError("profile times must be non-decreasing")
        self._t = tuple(t for t, _ in pts)
        self._v = tuple(v for _, v in pts)
        self.kind = kind

    @classmethod
    def constant(cls, value: float) -> Profile:
        return cls([(0.0, value)])

    @property
    def points(self) -> list[tuple[float, float]]:
        return list(zip(self._t, self._v))

    def value(self, t: float) -> float:
        ts = self._t
        k = bisect_right(ts, t)  # ts[k-1] <= t < ts[k]
        if k == 0:
            return self._v[0]
        if self.kind == "step" or k == len(ts):
            return self._v[k - 1]
        t0, t1 = ts[k - 1], ts[k]
        v0, v1 = self._v[k - 1], self._v[k]
        return v0 + (v1 - v0) * (t - t0) / (t1 - t0)  # t1 > t0 here: bisect_right skips ties

    __call__ = value

    def held_over(self, t: float) -> tuple[float, float]:
        """An interval [start, end) around t over which `value` does not change (empty, (t, t),
        where a linear segment slopes), so a caller stepping time looks up again only past it."""
        ts = self._t
        k = bisect_right(ts, t)
        if k == 0:
            return -math.inf, ts[0]
        if k == len(ts):
            return ts[-1], math.inf
        if self.kind == "step" or self._v[k - 1] == self._v[k]:
            return ts[k - 1], ts[k]
        return t, t

    def __repr__(self) -> str:
        return f"Profile({self.points!r}, kind={self.kind!r})"
