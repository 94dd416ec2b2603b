"""What one axial-profile payload comes to at a glance (``kilnd tail``, the gateway, the
dashboard): how many points, min / mean / max of the valid ones, where the hottest is, the
revolution, and the quality as a whole.

The quality as a whole: the payload's one label if it has one; with a label per point, the worst
label among the points that have a value (a point without a value, behind a tyre or in dust, is
already ``bad`` on its own and does not make the rest so); ``bad`` when no point has a value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from kilnd.signals.profiles import parse_profile
from kilnd.signals.quality import LABELS

__all__ = ["ProfileSummary", "overall_quality", "summarise"]


@dataclass(frozen=True)
class ProfileSummary:
    n: int
    valid: int
    min: float
    mean: float
    max: float
    hottest_m: float
    revolution: int
    unit: str
    ts: float
    quality: str  # of the profile as a whole
    counts: tuple[int, int, int]  # points good, uncertain, bad

    def value_text(self) -> str:
        """Short: the hottest point and where, e.g. ``max 352.1 @ 54.30 m``."""
        if not self.valid:
            return f"no valid point of {self.n}"
        return f"max {self.max:.5g} @ {self.hottest_m:.2f} m"

    def details(self) -> str:
        """The rest as ``name=value`` pairs."""
        good, unc, bad = self.counts
        stats = f" min={self.min:.5g} mean={self.mean:.5g}" if self.valid else ""
        return f"n={self.n}{stats} rev={self.revolution} good={good} uncertain={unc} bad={bad}"


def overall_quality(values: np.ndarray, codes: np.ndarray, single: str | None) -> str:
    """The quality of a profile as a whole (module docstring)."""
    has = np.isfinite(values)
    if not has.any():
        return "bad"
    if single is not None:
        return single
    return LABELS[int(codes[has].max())]


def summarise(obj: Any) -> ProfileSummary:
    """The summary of a decoded profile payload; ValueError if it is not a well-formed one."""
    pos, vals, codes, unit, ts, rev = parse_profile(obj)
    has = np.isfinite(vals)
    n_valid = int(has.sum())
    single = obj.get("quality", "good") if isinstance(obj.get("quality", "good"), str) else None
    if n_valid:
        v = vals[has]
        k = int(np.argmax(np.where(has, vals, -np.inf)))
        lo, mean, hi, hottest = float(v.min()), float(v.mean()), float(v.max()), float(pos[k])
    else:
        lo = mean = hi = hottest = math.nan
    counts = tuple(int(np.count_nonzero(codes == c)) for c in range(3))
    return ProfileSummary(
        int(vals.size),
        n_valid,
        lo,
        mean,
        hi,
        hottest,
        rev,
        unit,
        ts,
        overall_quality(vals, codes, single),
        (counts[0], counts[1], counts[2]),
    )
