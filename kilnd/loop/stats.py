"""Loop statistics: per-window min/mean/max of wake latency and of each cycle phase.

Window accumulators are reset each time they are published, so max means 'max since the last
report'. A benchmark can ask for a preallocated sample record to compute percentiles offline.
"""

from __future__ import annotations

import math

import numpy as np


class Accumulator:
    __slots__ = ("n", "total", "lo", "hi")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.total = 0.0
        self.lo = math.inf
        self.hi = -math.inf

    def add(self, x: float) -> None:
        self.n += 1
        self.total += x
        if x < self.lo:
            self.lo = x
        if x > self.hi:
            self.hi = x

    def summary_us(self) -> dict[str, float | None]:
        if self.n == 0:
            return {"min": None, "mean": None, "max": None}
        return {
            "min": round(self.lo * 1e6, 1),
            "mean": round(self.total / self.n * 1e6, 1),
            "max": round(self.hi * 1e6, 1),
        }


PHASES = ("latency", "read", "compute", "write", "publish", "busy")


class LoopStats:
    """Counters for one task. `record(n)` keeps the first n samples of latency/compute/busy."""

    def __init__(self, task: str, period: float, record: int = 0) -> None:
        self.task = task
        self.period = period
        self.cycles = 0
        self.errors = 0
        self.window = {p: Accumulator() for p in PHASES}
        self._latency, self._read, self._compute = (self.window[p] for p in PHASES[:3])
        self._write, self._publish, self._busy = (self.window[p] for p in PHASES[3:])
        self.samples = np.zeros((record, 3)) if record else None
        self.n_samples = 0

    def add_cycle(self, latency: float, read: float, compute: float, write: float, publish: float, busy: float) -> None:
        self.cycles += 1
        self._latency.add(latency)
        self._read.add(read)
        self._compute.add(compute)
        self._write.add(write)
        self._publish.add(publish)
        self._busy.add(busy)
        rec = self.samples
        if rec is not None and self.n_samples < rec.shape[0]:
            row = rec[self.n_samples]
            row[0] = latency
            row[1] = compute
            row[2] = busy
            self.n_samples += 1

    def report(self, grid, ts: float) -> dict:
        """A JSON-ready status object; resets the window accumulators."""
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
        for name, acc in self.window.items():
            out[f"{name}_us"] = acc.summary_us()
            acc.reset()
        return out
