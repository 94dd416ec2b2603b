"""What a shell scanner sees, one revolution at a time: the interface the scanner emulators are
built around, and a stand-in source until the production kiln's scanner model serves it.

A source has ``positions_m`` (the points' kiln positions, metres from the inlet) and
``revolution(now) -> Revolution | None``: the latest revolution completed by monotonic time
``now`` (positions, temperatures with NaN where the scanner cannot see, its counter, its end
time, its lap time). The production kiln's model (sim_hardware/plant/scanner.py, with the
rotating kiln, the tyres, dust and the revolution trigger) is to implement it; until then
:class:`StandInScanner` does. :func:`sector_stats` is what a scanner's 4-20 mA sector outputs
carry.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["Revolution", "ScannerSource", "StandInScanner", "sector_stats"]


@dataclass(frozen=True)
class Revolution:
    """One revolution as a scanner sees it: kiln positions (m), mean temperatures (degC, NaN
    where it cannot see), its counter, its end time (Unix s) and how long it took (s)."""

    positions_m: np.ndarray
    temperatures: np.ndarray
    counter: int
    end_time: float
    lap_s: float


class ScannerSource(Protocol):
    positions_m: np.ndarray

    def revolution(self, now: float) -> Revolution | None:
        """The latest revolution completed by monotonic time ``now``, None before the first."""


class StandInScanner:
    """A stand-in shell profile until the production kiln's scanner model is there: shell
    temperatures along a ``length_m`` kiln (a feed-end level rising to a burning-zone hump near
    the outlet), tyre bands of ``tyre_band_m`` the scanner cannot see (NaN), a fixed pattern
    (emissivity patches, sigma 2 K) and white noise (``sigma`` per point and revolution). One
    revolution every ``lap_s`` from ``t0``; the counter starts at 1."""

    def __init__(
        self,
        n_points: int = 1000,
        length_m: float = 70.0,
        tyres_m: tuple[float, ...] = (8.75, 36.25, 61.25),
        tyre_band_m: float = 1.25,
        lap_s: float = 30.0,
        sigma: float = 1.5,
        seed: int = 7,
        t0: float | None = None,
    ) -> None:
        self.positions_m = np.linspace(0.0, length_m, n_points)
        z = self.positions_m
        self.blocked = np.zeros(n_points, dtype=bool)
        for zt in tyres_m:
            self.blocked |= np.abs(z - zt) <= tyre_band_m / 2
        rng = np.random.default_rng(seed)
        bz = 0.8 * length_m
        self.base = 180.0 + 60.0 * z / length_m + 130.0 * np.exp(-(((z - bz) / (0.12 * length_m)) ** 2))
        self.base += rng.normal(0.0, 2.0, n_points)
        self.sigma = sigma
        self.lap_s = lap_s
        self._rng = rng
        self._t0 = time.monotonic() if t0 is None else t0
        self._lock = threading.Lock()
        self._k0 = 0  # revolutions counted before the last change of lap_s
        self._since = self._t0
        self._cached: Revolution | None = None

    def set_lap(self, lap_s: float, now: float | None = None) -> None:
        """Change the revolution period from now on (the kiln's speed changed)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._k0 = self._count(now)
            self._since = now
            self.lap_s = lap_s

    def _count(self, now: float) -> int:
        return self._k0 + max(0, int((now - self._since) / self.lap_s))

    def revolution(self, now: float) -> Revolution | None:
        with self._lock:
            k = self._count(now)
            if k == 0:
                return None
            if self._cached is None or self._cached.counter != k:
                t = self.base + self._rng.normal(0.0, self.sigma, self.base.size)
                t[self.blocked] = np.nan
                end_mono = self._since + (k - self._k0) * self.lap_s
                end = time.time() - (now - end_mono)
                self._cached = Revolution(self.positions_m, t, k, end, self.lap_s)
            return self._cached


def sector_stats(rev: Revolution, edges: list[tuple[float, float]]) -> np.ndarray:
    """(mean, min, max) per sector ``[start_m, end_m]`` of a revolution's visible points, as a
    scanner's 4-20 mA sector outputs give them; shape (k, 3), NaN where none is visible."""
    out = np.full((len(edges), 3), np.nan)
    for k, (a, b) in enumerate(edges):
        t = rev.temperatures[(rev.positions_m >= a) & (rev.positions_m <= b)]
        t = t[np.isfinite(t)]
        if t.size:
            out[k] = (t.mean(), t.min(), t.max())
    return out
