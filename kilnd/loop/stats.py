"""Loop statistics: per-window min/mean/max of wake latency and of each cycle phase, and the
percentiles of latency and busy time from fixed-size histograms.

The window is reset each time it is reported, so max means 'max since the last report'. Adding a
cycle allocates no container: six running min/mean/max accumulators in slots and two preallocated
histograms (`Histogram`: 1 us bins up to 2048 us, then 64 us bins up to ~133 ms, then one
overflow bin), so a percentile is exact to its bin (at most 1 us off below 2 ms, 64 us above;
never above the window's max). A report scans only the bins between the window's min and max. A
benchmark can ask for a preallocated sample record to compute percentiles offline.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from itertools import accumulate

import numpy as np

PHASES = ("latency", "read", "compute", "write", "publish", "busy")
FINE_BINS = 2048  # 1 us each: 0 .. 2048 us
COARSE_SHIFT = 6  # 64 us each from there
COARSE_BINS = 2048  # .. 2048 + 2048 * 64 us = 133 ms
N_BINS = FINE_BINS + COARSE_BINS + 1  # and one overflow bin
_LAST = N_BINS - 1
PERCENTILES = (("p50", 0.5), ("p99", 0.99), ("p99_9", 0.999))


def bin_of(seconds: float) -> int:
    """The histogram bin of a duration (negative: bin 0)."""
    us = int(seconds * 1e6) if seconds > 0.0 else 0
    if us < FINE_BINS:
        return us
    b = FINE_BINS + ((us - FINE_BINS) >> COARSE_SHIFT)
    return b if b < _LAST else _LAST


def bin_upper_us(b: int) -> float:
    """The upper edge of bin b in microseconds (inf for the overflow bin)."""
    if b < FINE_BINS:
        return float(b + 1)
    if b >= _LAST:
        return math.inf
    return float(FINE_BINS + ((b - FINE_BINS + 1) << COARSE_SHIFT))


class Histogram:
    """Counts of durations in the fixed bins above; `percentiles` then `clear` per window."""

    __slots__ = ("counts", "n")

    def __init__(self) -> None:
        self.counts = [0] * N_BINS
        self.n = 0

    def add(self, seconds: float) -> None:
        self.counts[bin_of(seconds)] += 1
        self.n += 1

    def percentiles(self, lo: float, hi: float, n: int | None = None) -> dict[str, float | None]:
        """p50/p99/p99.9 in us: the upper edge of the bin where the cumulative count reaches
        ceil(p n) (numpy's inverted_cdf, rounded up to the bin), capped at ``hi``; ``lo`` and
        ``hi`` (s) are the window's min and max, which bound the bins to scan."""
        n = self.n if n is None else n
        if n == 0:
            return {name: None for name, _ in PERCENTILES}
        a, b = bin_of(lo), bin_of(hi)
        cum = list(accumulate(self.counts[a : b + 1]))
        out: dict[str, float | None] = {}
        for name, p in PERCENTILES:
            k = bisect_left(cum, math.ceil(p * n - 1e-9))
            out[name] = round(min(bin_upper_us(a + k), hi * 1e6), 1)
        return out

    def clear(self, lo: float, hi: float) -> None:
        a, b = bin_of(lo), bin_of(hi)
        self.counts[a : b + 1] = _ZEROS[: b + 1 - a]
        self.n = 0


_ZEROS = [0] * N_BINS


def _summary(n: int, total: float, lo: float, hi: float) -> dict[str, float | None]:
    if n == 0:
        return {"min": None, "mean": None, "max": None}
    return {"min": round(lo * 1e6, 1), "mean": round(total / n * 1e6, 1), "max": round(hi * 1e6, 1)}


class LoopStats:
    """Counters for one task. ``record=n`` keeps the first n cycles' latency, compute, busy and
    wake time (`samples`, columns in that order; the wake time from `record_wake`).

    ``add_cycle`` takes the phases of one cycle; ``add_zero_cycles(k)`` adds k cycles whose every
    phase took no time (a virtual clock's), in one go; ``add_spin`` the time a cycle spun before
    its deadline (``loop.drive.spin_us``)."""

    __slots__ = (
        "task",
        "period",
        "cycles",
        "errors",
        "n",
        "lat_t",
        "lat_lo",
        "lat_hi",
        "read_t",
        "read_lo",
        "read_hi",
        "comp_t",
        "comp_lo",
        "comp_hi",
        "write_t",
        "write_lo",
        "write_hi",
        "pub_t",
        "pub_lo",
        "pub_hi",
        "busy_t",
        "busy_lo",
        "busy_hi",
        "lat_hist",
        "busy_hist",
        "spin_n",
        "spin_t",
        "spin_hi",
        "samples",
        "n_samples",
    )

    def __init__(self, task: str, period: float, record: int = 0) -> None:
        self.task = task
        self.period = period
        self.cycles = 0
        self.errors = 0
        self.lat_hist = Histogram()
        self.busy_hist = Histogram()
        self._reset()
        self.samples = np.zeros((record, 4)) if record else None
        self.n_samples = 0

    def _reset(self) -> None:
        inf = math.inf
        self.n = 0
        self.lat_t = self.read_t = self.comp_t = self.write_t = self.pub_t = self.busy_t = 0.0
        self.lat_lo = self.read_lo = self.comp_lo = self.write_lo = self.pub_lo = self.busy_lo = inf
        self.lat_hi = self.read_hi = self.comp_hi = self.write_hi = self.pub_hi = self.busy_hi = -inf
        self.spin_n = 0
        self.spin_t = 0.0
        self.spin_hi = 0.0

    def add_cycle(self, latency: float, read: float, compute: float, write: float, publish: float, busy: float) -> None:
        self.cycles += 1
        self.n += 1
        # unrolled: one attribute per statistic, no container touched but the two histograms
        self.lat_t += latency
        if latency < self.lat_lo:
            self.lat_lo = latency
        if latency > self.lat_hi:
            self.lat_hi = latency
        self.read_t += read
        if read < self.read_lo:
            self.read_lo = read
        if read > self.read_hi:
            self.read_hi = read
        self.comp_t += compute
        if compute < self.comp_lo:
            self.comp_lo = compute
        if compute > self.comp_hi:
            self.comp_hi = compute
        self.write_t += write
        if write < self.write_lo:
            self.write_lo = write
        if write > self.write_hi:
            self.write_hi = write
        self.pub_t += publish
        if publish < self.pub_lo:
            self.pub_lo = publish
        if publish > self.pub_hi:
            self.pub_hi = publish
        self.busy_t += busy
        if busy < self.busy_lo:
            self.busy_lo = busy
        if busy > self.busy_hi:
            self.busy_hi = busy
        us = int(latency * 1e6) if latency > 0.0 else 0
        if us >= FINE_BINS:
            us = FINE_BINS + ((us - FINE_BINS) >> COARSE_SHIFT)
            if us > _LAST:
                us = _LAST
        self.lat_hist.counts[us] += 1
        us = int(busy * 1e6) if busy > 0.0 else 0
        if us >= FINE_BINS:
            us = FINE_BINS + ((us - FINE_BINS) >> COARSE_SHIFT)
            if us > _LAST:
                us = _LAST
        self.busy_hist.counts[us] += 1
        rec = self.samples
        if rec is not None and self.n_samples < rec.shape[0]:
            row = rec[self.n_samples]
            row[0] = latency
            row[1] = compute
            row[2] = busy
            self.n_samples += 1

    def record_wake(self, t: float) -> None:
        """The wake time (clock seconds) of the cycle just added, into the record."""
        if self.samples is not None and 0 < self.n_samples <= self.samples.shape[0]:
            self.samples[self.n_samples - 1, 3] = t

    def add_zero_cycles(self, k: int) -> None:
        if k <= 0:
            return
        self.cycles += k
        self.n += k
        self.lat_lo = min(self.lat_lo, 0.0)
        self.lat_hi = max(self.lat_hi, 0.0)
        self.read_lo, self.read_hi = min(self.read_lo, 0.0), max(self.read_hi, 0.0)
        self.comp_lo, self.comp_hi = min(self.comp_lo, 0.0), max(self.comp_hi, 0.0)
        self.write_lo, self.write_hi = min(self.write_lo, 0.0), max(self.write_hi, 0.0)
        self.pub_lo, self.pub_hi = min(self.pub_lo, 0.0), max(self.pub_hi, 0.0)
        self.busy_lo, self.busy_hi = min(self.busy_lo, 0.0), max(self.busy_hi, 0.0)
        self.lat_hist.counts[0] += k
        self.busy_hist.counts[0] += k

    def add_spin(self, seconds: float) -> None:
        self.spin_n += 1
        self.spin_t += seconds
        if seconds > self.spin_hi:
            self.spin_hi = seconds

    def report(self, grid, ts: float, interval_s: float | None = None) -> dict:
        """A JSON-ready status object; resets the window. ``interval_s``: the wall time the
        window covers, for the spin's share of a CPU."""
        n = self.n
        out = {
            "task": self.task,
            "period_s": self.period,
            "cycles": self.cycles,
            "overruns": grid.overruns,
            "consecutive_overruns": grid.consecutive,
            "missed_slots": grid.missed_slots,
            "errors": self.errors,
            "ts": ts,
        }
        lat = _summary(n, self.lat_t, self.lat_lo, self.lat_hi)
        busy = _summary(n, self.busy_t, self.busy_lo, self.busy_hi)
        self.lat_hist.n = self.busy_hist.n = n
        lat.update(self.lat_hist.percentiles(self.lat_lo, self.lat_hi))
        busy.update(self.busy_hist.percentiles(self.busy_lo, self.busy_hi))
        out["latency_us"] = lat
        out["read_us"] = _summary(n, self.read_t, self.read_lo, self.read_hi)
        out["compute_us"] = _summary(n, self.comp_t, self.comp_lo, self.comp_hi)
        out["write_us"] = _summary(n, self.write_t, self.write_lo, self.write_hi)
        out["publish_us"] = _summary(n, self.pub_t, self.pub_lo, self.pub_hi)
        out["busy_us"] = busy
        if self.spin_n:
            spin = _summary(self.spin_n, self.spin_t, 0.0, self.spin_hi)
            spin.pop("min")
            if interval_s:
                spin["cpu_share"] = round(self.spin_t / interval_s, 4)
            out["spin_us"] = spin
        if n:
            self.lat_hist.clear(self.lat_lo, self.lat_hi)
            self.busy_hist.clear(self.busy_lo, self.busy_hi)
        self._reset()
        return out
