"""A shell scanner's revolution turned into kiln positions and signal quality (pure; no I/O).

:class:`RevolutionChecks` takes one revolution as the scanner gave it (its positions, its
temperatures, its own validity flags, its counter) and writes the calibrated profile into a
preallocated :class:`~kilnd.signals.profiles.AxialProfile`: positions in kiln metres from the
inlet, increasing; per point GOOD, UNCERTAIN (a hot spot) or BAD (blocked by design, no valid
reading); and a quality for the revolution as a whole (dropouts, missed revolutions, a stuck
image). The rules are those of :mod:`kilnd.config.scanner`.

It keeps the previous image to tell a stuck scanner (the same values again while the counter
advances) from a steady kiln: a real scanner's image carries noise of a kelvin or so per point,
so two revolutions are never equal to the last bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kilnd.config.scanner import AxialCalibration, ScannerChecks
from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
COUNTER_MODULO = 1 << 32  # a UInt32 counter wraps


@dataclass
class Assessment:
    """What the checks made of the latest revolution, and the running counts."""

    quality: int = BAD
    reason: str = "no revolution yet"
    points: int = 0
    valid: int = 0
    dropout_share: float = 0.0
    dropout_runs: int = 0
    hot_spots: list[tuple[float, float, float]] = field(default_factory=list)  # (start m, end m, peak)
    missed: int = 0  # revolutions missed in all (counter jumps)
    stuck: bool = False
    revolutions: int = 0  # revolutions assessed


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the True runs of ``mask`` (end exclusive)."""
    d = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


class RevolutionChecks:
    def __init__(self, checks: ScannerChecks, calibration: AxialCalibration, capacity: int) -> None:
        self.checks = checks
        self.cal = calibration
        self.capacity = capacity
        self._last = np.full(capacity, np.nan)
        self._last_n = -1
        self._last_counter: int | None = None
        self._same = 0
        self.state = Assessment()

    def assess(
        self,
        positions: np.ndarray,
        temperatures: np.ndarray,
        valid: np.ndarray | None,
        counter: int,
        ts: float,
        out: AxialProfile,
    ) -> Assessment:
        """Write revolution ``counter`` (scanner positions and temperatures, the scanner's own
        ``valid`` flags or None) into ``out``, with quality; return the assessment. A revolution
        that cannot be placed (lengths differ, too many points, positions not distinct) is
        written empty with quality BAD."""
        st = self.state
        st.revolutions += 1
        n = len(temperatures)
        if len(positions) != n or n == 0 or n > self.capacity or (valid is not None and len(valid) != n):
            why = (
                f"{n} temperatures for {len(positions)} positions"
                + ("" if valid is None else f" and {len(valid)} validity flags")
                + (f" (capacity {self.capacity})" if n > self.capacity else "")
            )
            return self._refuse(out, counter, ts, why)
        z = self.cal.apply(np.asarray(positions, dtype=float))
        order = np.argsort(z, kind="stable")
        z = z[order]
        if not (np.all(np.isfinite(z)) and np.all(np.diff(z) > 0)):
            return self._refuse(out, counter, ts, "scanner positions are not distinct finite numbers")
        t = np.asarray(temperatures, dtype=float)[order]
        c = self.checks
        lo, hi = c.valid_range_c
        with np.errstate(invalid="ignore"):
            reading = np.isfinite(t) & (t >= lo) & (t <= hi)
        if valid is not None:
            reading &= np.asarray(valid, dtype=bool)[order]
        blocked = np.zeros(n, dtype=bool)
        for b0, b1 in c.blocked_m:
            blocked |= (z >= b0) & (z <= b1)
        t = np.where(reading & ~blocked, t, np.nan)
        q = np.full(n, GOOD, dtype=np.int8)
        hot_spots: list[tuple[float, float, float]] = []
        if c.hot_spot_c is not None:
            with np.errstate(invalid="ignore"):
                hot = t >= c.hot_spot_c
            q[hot] = UNCERTAIN
            for a, b in zip(*_runs(hot)):
                hot_spots.append((float(z[a]), float(z[b - 1]), float(np.max(t[a:b]))))
        visible = ~blocked
        dropout = visible & ~reading
        n_visible = int(visible.sum())
        share = float(dropout.sum()) / n_visible if n_visible else 1.0
        n_valid = int(np.isfinite(t).sum())

        quality, reasons = GOOD, []
        if n_valid == 0:
            quality, reasons = BAD, ["no valid point"]
        elif share > c.max_dropout:
            quality = UNCERTAIN
            reasons.append(f"dropouts over {share:.0%} of the visible shell")
        if self._last_counter is not None:
            jump = (counter - self._last_counter) % COUNTER_MODULO
            if 1 < jump < COUNTER_MODULO // 2:  # a counter that went back is a restarted scanner
                st.missed += jump - 1
                quality = max(quality, UNCERTAIN)
                reasons.append(f"{jump - 1} revolution(s) missed")
        same = n == self._last_n and np.array_equal(t, self._last[:n], equal_nan=True)
        self._same = self._same + 1 if same else 1
        st.stuck = self._same >= c.stuck_revolutions
        if st.stuck:
            quality = BAD
            q[:] = BAD
            reasons.append(f"stuck: the same image {self._same} revolutions in a row")
        self._last[:n] = t
        self._last_n = n
        self._last_counter = counter
        out.set(z, t, q, counter, ts)
        st.quality = quality
        st.reason = "; ".join(reasons) or "ok"
        st.points, st.valid = n, n_valid
        st.dropout_share = share
        st.dropout_runs = len(_runs(dropout)[0])
        st.hot_spots = hot_spots
        return st

    def _refuse(self, out: AxialProfile, counter: int, ts: float, why: str) -> Assessment:
        st = self.state
        out.set(np.zeros(0), np.zeros(0), BAD, counter, ts)
        self._last_counter = counter
        st.quality, st.reason = BAD, why
        st.points = st.valid = 0
        st.dropout_share, st.dropout_runs, st.hot_spots = 1.0, 0, []
        return st


def describe(a: Assessment) -> str:
    """One line for a device's health: what the last revolution was and why it is not good."""
    if a.revolutions == 0:
        return a.reason
    hs = f", {len(a.hot_spots)} hot spot(s) up to {max(h[2] for h in a.hot_spots):.0f}" if a.hot_spots else ""
    return (
        f"{a.valid}/{a.points} points valid, dropouts {a.dropout_share:.0%} in {a.dropout_runs} run(s){hs}, "
        f"{a.missed} missed in all" + ("" if a.reason == "ok" else f"; {a.reason}")
    )
