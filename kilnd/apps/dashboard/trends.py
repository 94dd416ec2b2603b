"""Bounded trend history per signal: two decimation tiers of fixed-size ring buffers.

A tier averages the samples of one time bucket (``width_s``) into one point — mean time, mean
value, worst quality — and keeps the last ``capacity`` points. The defaults keep the last
10 minutes at 0.25 s (enough to see a drive speed step) and the last 2 hours at 5 s, whatever
the signal's rate, in about 65 kB per signal. A query takes the finest tier that still covers
the asked-for window. The bucket in progress is part of every query, so a trend is current up
to its newest sample.

Not thread-safe on its own: :class:`kilnd.apps.dashboard.state.DashboardState` holds the lock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Tier", "Trend", "TierSpec", "DEFAULT_TIERS"]

_NO_Q = -1  # quality code of a bucket that has not seen a sample


@dataclass(frozen=True)
class TierSpec:
    width_s: float
    capacity: int

    @property
    def span_s(self) -> float:
        return self.width_s * self.capacity


DEFAULT_TIERS = (TierSpec(0.25, 2400), TierSpec(5.0, 1440))


class Tier:
    """One decimation level: a ring of (t, value, quality) and the bucket being filled."""

    __slots__ = ("spec", "t", "v", "q", "head", "count", "_b", "_st", "_sv", "_nt", "_nv", "_q")

    def __init__(self, spec: TierSpec) -> None:
        self.spec = spec
        n = spec.capacity
        self.t = np.zeros(n)
        self.v = np.zeros(n)
        self.q = np.zeros(n, dtype=np.int8)
        self.head = 0  # next slot to write
        self.count = 0
        self._b: int | None = None  # bucket index in progress
        self._st = self._sv = 0.0
        self._nt = self._nv = 0
        self._q = _NO_Q

    # -- writing -----------------------------------------------------------------------------
    def _push(self, t: float, v: float, q: int) -> None:
        # Keep the ring sorted in time (a chart needs that): a point not after the last is a
        # duplicate of what a preloaded recording already holds.
        if self.count and t <= self.t[(self.head - 1) % self.spec.capacity]:
            return
        self.t[self.head], self.v[self.head], self.q[self.head] = t, v, q
        self.head = (self.head + 1) % self.spec.capacity
        self.count = min(self.count + 1, self.spec.capacity)

    def _current(self) -> tuple[float, float, int] | None:
        if self._b is None or self._nt == 0:
            return None
        v = self._sv / self._nv if self._nv else math.nan
        return self._st / self._nt, v, self._q

    def _flush(self) -> None:
        cur = self._current()
        if cur is not None:
            self._push(*cur)
        self._b, self._st, self._sv, self._nt, self._nv, self._q = None, 0.0, 0.0, 0, 0, _NO_Q

    def add(self, t: float, value: float | None, quality: int) -> None:
        b = math.floor(t / self.spec.width_s)
        if self._b is None or b > self._b:
            self._flush()
            self._b = b
        elif b < self._b:  # older than the bucket in progress: it belongs to a finished point
            return
        self._st += t
        self._nt += 1
        if value is not None and math.isfinite(value):
            self._sv += value
            self._nv += 1
        self._q = max(self._q, quality)

    def extend(self, t: np.ndarray, v: np.ndarray, q: np.ndarray) -> None:
        """Append many samples at once (a recording), vectorised; ``t`` must not decrease."""
        if t.size == 0:
            return
        self._flush()
        b = np.floor(t / self.spec.width_s).astype(np.int64)
        starts = np.concatenate(([0], np.flatnonzero(np.diff(b)) + 1))
        counts = np.diff(np.append(starts, t.size))
        finite = np.isfinite(v)
        sums = np.add.reduceat(np.where(finite, v, 0.0), starts)
        nv = np.add.reduceat(finite.astype(np.int64), starts)
        tm = np.add.reduceat(t, starts) / counts
        with np.errstate(invalid="ignore", divide="ignore"):
            vm = np.where(nv > 0, sums / np.maximum(nv, 1), np.nan)
        qm = np.maximum.reduceat(q.astype(np.int8), starts)
        keep = slice(max(0, tm.size - self.spec.capacity), tm.size)
        for ti, vi, qi in zip(tm[keep], vm[keep], qm[keep]):
            self._push(float(ti), float(vi), int(qi))

    # -- reading -----------------------------------------------------------------------------
    def oldest(self) -> float | None:
        if not self.count:
            cur = self._current()
            return cur[0] if cur else None
        return float(self.t[(self.head - self.count) % self.spec.capacity])

    def full(self) -> bool:
        return self.count == self.spec.capacity

    def since(self, t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the points with t >= t0, oldest first, the bucket in progress last."""
        n, cap = self.count, self.spec.capacity
        idx = (np.arange(self.head - n, self.head)) % cap
        t, v, q = self.t[idx], self.v[idx], self.q[idx]
        cur = self._current()
        if cur is not None and (not n or cur[0] > t[-1]):
            t = np.append(t, cur[0])
            v = np.append(v, cur[1])
            q = np.append(q, np.int8(cur[2]))
        m = t >= t0
        return t[m], v[m], q[m]


class Trend:
    """The tiers of one signal."""

    __slots__ = ("tiers", "last_t")

    def __init__(self, specs: tuple[TierSpec, ...] = DEFAULT_TIERS) -> None:
        self.tiers = [Tier(s) for s in specs]
        self.last_t: float | None = None

    def add(self, t: float, value: float | None, quality: int) -> None:
        for tier in self.tiers:
            tier.add(t, value, quality)
        if self.last_t is None or t > self.last_t:
            self.last_t = t

    def extend(self, t: np.ndarray, v: np.ndarray, q: np.ndarray) -> None:
        for tier in self.tiers:
            tier.extend(t, v, q)
        if t.size and (self.last_t is None or t[-1] > self.last_t):
            self.last_t = float(t[-1])

    def window(self, t_end: float, window_s: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(bucket width, t, v, q) of the finest tier that covers [t_end - window_s, t_end]."""
        t0 = t_end - window_s
        chosen = self.tiers[-1]
        for tier in self.tiers:
            old = tier.oldest()
            # covers the window, or has never dropped a point (then no coarser tier knows more)
            if (old is not None and old <= t0) or not tier.full():
                chosen = tier
                break
        t, v, q = chosen.since(t0)
        return chosen.spec.width_s, t, v, q
