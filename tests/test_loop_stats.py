"""Loop statistics (kilnd.loop.stats): the percentiles of the fixed-size histograms against
numpy on known data, no allocation per cycle, the report's fields (old ones kept, percentiles
added); and the virtual scheduler's still-clock path reports what the general one does."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from kilnd.loop.clock import VirtualClock
from kilnd.loop.grid import Grid
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.loop.stats import Histogram, LoopStats, bin_upper_us


@pytest.mark.parametrize(
    "scale_us, width_us",
    [(30.0, 1.0), (400.0, 1.0), (20000.0, 64.0)],  # 1 us bins below 2048 us, 64 us above
)
def test_percentiles_match_numpy_to_the_bin(scale_us, width_us):
    rng = np.random.default_rng(1)
    x = rng.gamma(2.0, scale_us / 2.0, 40_000) * 1e-6  # s: a skewed latency-like distribution
    if width_us == 64.0:
        x = x[(x > 2.2e-3) & (x < 0.13)]  # all in the coarse bins
    x = x[:10007]  # p n is never a whole number: numpy's rank is then exact
    h = Histogram()
    for v in x.tolist():
        h.add(v)
    got = h.percentiles(float(x.min()), float(x.max()))
    for name, p in (("p50", 50), ("p99", 99), ("p99_9", 99.9)):
        want = np.percentile(x * 1e6, p, method="inverted_cdf")  # the order statistic
        # the upper edge of the bin holding it: never below it, at most a bin width above
        assert want <= got[name] + 0.05 <= want + width_us + 0.1, (name, want, got[name])
    assert got["p99_9"] <= round(float(x.max()) * 1e6, 1)


def test_percentiles_of_few_samples_and_the_overflow():
    h = Histogram()
    for v in (5e-6, 5e-6, 7.2e-6, 1.0):  # the last is beyond the histogram's range (1 s)
        h.add(v)
    got = h.percentiles(5e-6, 1.0)
    assert got["p50"] == 6.0  # the 2nd of 4 is 5 us: bin [5, 6) us
    assert got["p99"] == 1e6  # the 4th: the overflow bin, capped at the max
    assert bin_upper_us(0) == 1.0 and math.isinf(bin_upper_us(2048 + 2048))
    assert Histogram().percentiles(0.0, 0.0) == {"p50": None, "p99": None, "p99_9": None}


def test_adding_a_cycle_allocates_nothing_that_stays():
    stats = LoopStats("drive", 1e-3)
    grid = Grid(1e-3, 0.0)
    rng = np.random.default_rng(2)
    rows = (rng.gamma(2.0, 20.0, (50, 6)) * 1e-6).tolist()
    tracemalloc.start()
    try:
        for _ in range(300):  # every bin these touch is past the small-int cache
            for row in rows:
                stats.add_cycle(*row)
        before = tracemalloc.take_snapshot()
        for _ in range(100):
            for row in rows:
                stats.add_cycle(*row)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = [d for d in after.compare_to(before, "filename") if d.traceback[0].filename.endswith("loop/stats.py")]
    # Sums and counts are replaced in place: 5000 cycles leave nothing behind (a float or a
    # container kept per cycle would be 120 kB and more; the float free list's state can leave
    # one object either way).
    assert sum(d.size_diff for d in grown) <= 64, grown
    report = stats.report(grid, 1.0)
    assert report["cycles"] == 20000 and report["latency_us"]["p99"] is not None


def test_the_report_keeps_its_fields_and_adds_percentiles():
    stats = LoopStats("drive", 1e-3)
    for k in range(1000):
        lat = (10 + k % 100) * 1e-6
        stats.add_cycle(lat, 1e-6, 2e-6, 1e-6, 1e-6, 5e-6 + lat)
    r = stats.report(Grid(1e-3, 0.0), 12.0)
    for phase in ("latency", "read", "compute", "write", "publish", "busy"):
        assert {"min", "mean", "max"} <= set(r[f"{phase}_us"])
    lat = r["latency_us"]
    assert (lat["min"], lat["max"]) == (10.0, 109.0)
    assert lat["p50"] == 60.0 and lat["p99"] == 109.0  # 59.x us is in [59, 60): its upper edge
    assert set(r["busy_us"]) == {"min", "mean", "max", "p50", "p99", "p99_9"}
    empty = stats.report(Grid(1e-3, 0.0), 13.0)  # the window was reset
    assert empty["latency_us"] == {"min": None, "mean": None, "max": None, "p50": None, "p99": None, "p99_9": None}


class _Task:
    def __init__(self, name, period):
        self.name, self.period, self.wakes = name, period, []

    def start(self, t): ...
    def read(self, t, dt):
        self.wakes.append((t, dt))

    def compute(self, t, dt): ...
    def write(self, t, dt): ...
    def publish(self, t, wall): ...
    def stop(self): ...


def _run(still: bool):
    clock = VirtualClock()
    tasks = [_Task("drive", 0.001), _Task("thermal", 0.25), _Task("other", 0.001)]
    reports = []
    runners = [TaskRunner(t, clock, stats_sink=lambda n, r: reports.append((n, r))) for t in tasks]
    VirtualScheduler(runners, clock, still_clock=still).run(3.0)
    return [t.wakes for t in tasks], reports, [r.stats.cycles for r in runners]


def test_the_still_clock_path_runs_and_reports_what_the_general_one_does():
    # The same cycles in the same order with the same dt, and the same reports: every phase
    # took no time, so the zero cycles added in one go equal the cycles timed one by one.
    assert _run(True) == _run(False)


def test_a_task_that_moves_the_clock_is_refused_on_the_still_path():
    clock = VirtualClock()

    class Mover(_Task):
        def compute(self, t, dt):
            clock.advance(1e-4)

    with pytest.raises(RuntimeError, match="moved the virtual clock"):
        VirtualScheduler([TaskRunner(Mover("x", 0.01), clock)], clock, still_clock=True).run(1.0)
