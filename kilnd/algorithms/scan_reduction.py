"""A shell scanner's profile (one revolution, hundreds of points) reduced to kiln sections, with a
quality per section.

Per revolution:

- `SectionMap` places each point (kiln metres from the inlet: the scanner's driver has applied
  its calibration) in the section whose [edge_i, edge_i+1) holds it (or none). It is rebuilt
  only when the scanner's positions change.
- `reduce_profile` (pure): the mean of the section's valid points (a point is valid when its
  quality is not bad and its value is finite: tyres, the girth gear and dust dropouts the
  scanner flags are bad points), and its coverage, valid / all the scanner's points in the
  section. A section's quality: good with coverage >= min_coverage, uncertain with fewer (but at
  least min_points valid points), bad below min_points (no value). The mean, not the median: the
  section's heat balance needs the mean, and a median of a section with two linings picks one.
- `ScanGate` (state across revolutions) marks bad what a scanner cannot flag itself: a section
  whose mean jumps by more than max_jump_c in one revolution (unflagged dust reads low; a shell's
  time constant is about an hour, so it moves ~0.1 K per revolution while the section mean's
  noise is ~0.3 K) until the new level has persisted `persist` revolutions, and the whole image
  when it repeats the previous one exactly (a stuck scanner: real data always moves in its
  last bits).
"""

from __future__ import annotations

import numpy as np

from kilnd.signals.quality import Quality

__all__ = ["ScanGate", "SectionMap", "reduce_profile"]

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)


class SectionMap:
    """Which section each scanner point falls in (-1: none) and how many points each section has."""

    def __init__(self, edges_m) -> None:
        self.edges = np.asarray(edges_m, dtype=float)
        if self.edges.ndim != 1 or self.edges.size < 2 or not np.all(np.diff(self.edges) > 0):
            raise ValueError("section edges must be increasing")
        self.n = self.edges.size - 1
        self._positions = np.zeros(0)
        self.section = np.zeros(0, dtype=np.intp)
        self.expected = np.zeros(self.n)
        self.z = np.zeros(0)

    def update(self, positions: np.ndarray) -> bool:
        """Map the profile's positions (kiln metres); False (no work) when unchanged."""
        if positions.shape == self._positions.shape and np.array_equal(positions, self._positions):
            return False
        self._positions = np.array(positions, dtype=float)
        self.z = self._positions
        sec = np.searchsorted(self.edges, self.z, side="right") - 1
        sec[(self.z < self.edges[0]) | (self.z >= self.edges[-1]) | ~np.isfinite(self.z)] = -1
        self.section = sec.astype(np.intp)
        inside = self.section >= 0
        self.expected = np.bincount(self.section[inside], minlength=self.n).astype(float)
        return True


def reduce_profile(
    smap: SectionMap,
    values: np.ndarray,
    point_quality: np.ndarray,
    min_coverage: float,
    min_points: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean (N,), quality (N,) int8, coverage (N,)) of one revolution: see the module docstring.
    `values` and `point_quality` are the profile's, in the order of the positions mapped."""
    values = np.asarray(values, dtype=float)
    ok = (np.asarray(point_quality) != BAD) & np.isfinite(values) & (smap.section >= 0)
    sec = smap.section[ok]
    count = np.bincount(sec, minlength=smap.n).astype(float)
    total = np.bincount(sec, weights=values[ok], minlength=smap.n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
        coverage = np.where(smap.expected > 0, count / np.maximum(smap.expected, 1.0), 0.0)
    quality = np.full(smap.n, BAD, dtype=np.int8)
    enough = count >= max(1, int(min_points))
    quality[enough] = UNCERTAIN
    quality[enough & (coverage >= min_coverage)] = GOOD
    mean[~enough] = np.nan
    return mean, quality, coverage


class ScanGate:
    """Dust and stuck-scanner gate across revolutions (see the module docstring)."""

    def __init__(self, n: int, max_jump_c: float = 3.0, persist: int = 10) -> None:
        if not max_jump_c > 0 or persist < 1:
            raise ValueError("max_jump_c must be > 0 and persist >= 1")
        self.max_jump, self.persist = float(max_jump_c), int(persist)
        self.accepted = np.full(n, np.nan)  # last accepted section mean
        self._count = np.zeros(n, dtype=int)
        self._prev: np.ndarray | None = None
        self.rejected = 0  # section means held back as jumps, in all
        self.stuck = 0  # images that repeated the previous one, in all

    def apply(self, raw_values: np.ndarray, mean: np.ndarray, quality: np.ndarray) -> bool:
        """Gate one revolution's section means in place (quality of a rejected section -> BAD);
        `raw_values` is the scanner's image. Returns False when the image is stuck."""
        prev = self._prev
        if prev is not None and prev.shape == raw_values.shape and np.array_equal(prev, raw_values, equal_nan=True):
            self.stuck += 1
            quality[:] = BAD
            return False
        if prev is None or prev.shape != raw_values.shape:
            self._prev = np.array(raw_values, dtype=float)
        else:
            prev[:] = raw_values
        have = quality != BAD
        first = have & ~np.isfinite(self.accepted)
        self.accepted[first] = mean[first]
        jump = have & (np.abs(mean - self.accepted) > self.max_jump)
        self._count[jump] += 1
        self._count[have & ~jump] = 0
        persisted = jump & (self._count >= self.persist)
        self._count[persisted] = 0
        held = jump & ~persisted
        self.rejected += int(held.sum())
        quality[held] = BAD
        take = have & ~held
        self.accepted[take] = mean[take]
        return True

    def reset(self) -> None:
        self.accepted[:] = np.nan
        self._count[:] = 0
        self._prev = None
