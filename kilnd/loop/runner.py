"""Runs one task on its grid: times each phase, counts overruns, keeps loop statistics.

An exception out of a task phase is a bug, not a device fault (drivers turn those into signal
quality). It is counted and logged at a limited rate and the loop goes on with the next cycle.

`run_virtual` is `cycle` for a clock that stands still within a cycle (a VirtualClock whose
tasks never advance it, as the daemon's and the replay's), run up to a bound: every phase takes
no time, so it reads no clock and adds the cycles to the statistics in one go at each report.
`spin_to_deadline` busy-waits the last ``spin_s`` before a deadline (real time).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from kilnd.loop.clock import Clock, VirtualClock
from kilnd.loop.grid import Grid
from kilnd.loop.stats import LoopStats
from kilnd.loop.task import CyclicTask

log = logging.getLogger("kilnd.loop")

StatsSink = Callable[[str, dict], None]
HEALTHY_MAX_CONSECUTIVE_OVERRUNS = 10


class RateLimitedLog:
    """Log at most once per `interval` seconds of the loop's clock."""

    def __init__(self, interval: float) -> None:
        self.interval = interval
        self._last = -float("inf")

    def ready(self, now: float) -> bool:
        if now - self._last >= self.interval:
            self._last = now
            return True
        return False


class TaskRunner:
    def __init__(
        self,
        task: CyclicTask,
        clock: Clock,
        *,
        stats_interval: float = 1.0,
        warn_interval: float = 10.0,
        stats_sink: StatsSink | None = None,
        record: int = 0,
        fifo_priority: int | None = None,
        cpu: int | None = None,
        spin_s: float = 0.0,
        phase_s: float = 0.0,
    ) -> None:
        self.task = task
        self.clock = clock
        self.grid: Grid | None = None
        self.stats = LoopStats(task.name, task.period, record=record)
        self._recording = record > 0
        self.stats_interval = stats_interval
        self.stats_sink = stats_sink
        self._overrun_log = RateLimitedLog(warn_interval)
        self._error_log = RateLimitedLog(warn_interval)
        self._last_wake: float | None = None
        self._next_stats = 0.0
        self._overruns_logged = 0
        self.fifo_priority = fifo_priority
        self.cpu = cpu
        self.spin_s = float(spin_s)
        self.phase_s = float(phase_s)  # this task's grid starts so long after the common t0
        self._zero_cycles = 0  # run_virtual's, not yet in the statistics
        self._fused = getattr(task, "cycle", None)  # all four phases in one call (CyclicTask)
        # The task reads its overruns in a row as an attribute this runner keeps (CyclicTask).
        self._tells_overruns = hasattr(task, "consecutive_overruns")
        # Real time: called between phases to step aside for a faster task (kilnd.loop.slack);
        # returns the seconds it slept.
        self.yield_between: Callable[[], float] | None = None
        self._last_report: float | None = None
        self.rt: dict[str, object] = {}  # what the scheduler's thread settings achieved
        # Clock time at the end of the last healthy cycle (no exception, not in a run of
        # overruns): the daemon's watchdog pings only while every task has one that is recent.
        self.last_healthy: float | None = None

    @property
    def deadline(self) -> float:
        assert self.grid is not None, "start() first"
        return self.grid.deadline

    def begin(self, t0: float) -> None:
        """Put the task on the grid t0 + k*period (after start-up, so that opening devices
        does not count as an overrun; schedulers give all tasks one t0, and a task its own
        ``phase_s`` after it)."""
        t0 = t0 + self.phase_s
        self.grid = Grid(self.task.period, t0)
        self._next_stats = t0 + self.stats_interval
        if self._tells_overruns:
            self.task.consecutive_overruns = 0  # type: ignore[attr-defined]

    def cycle(self) -> None:
        """Run one cycle now (the scheduler has slept until the deadline) and advance the grid."""
        clock, task, grid = self.clock, self.task, self.grid
        assert grid is not None, "start() before cycle()"
        t0 = clock.now()
        latency = t0 - grid.deadline
        dt = task.period if self._last_wake is None else t0 - self._last_wake
        self._last_wake = t0
        t1 = t2 = t3 = None
        y = self.yield_between
        y1 = y2 = y3 = 0.0  # stepping aside before compute, write, publish: no phase's time
        try:
            task.read(t0, dt)
            t1 = clock.now()
            if y is not None:
                y1 = y()
            task.compute(t0, dt)
            t2 = clock.now()
            if y is not None:
                y2 = y()
            task.write(t0, dt)
            t3 = clock.now()
            if y is not None:
                y3 = y()
            task.publish(t0, clock.wall())
        except Exception:
            self.stats.errors += 1
            if self._error_log.ready(t0):
                log.exception("%s: cycle failed (%d errors so far)", task.name, self.stats.errors)
        t4 = clock.now()
        if t3 is not None and grid.consecutive < HEALTHY_MAX_CONSECUTIVE_OVERRUNS:
            self.last_healthy = t4
        # A failed phase and the ones after it count as taking no time.
        t1 = t4 if t1 is None else t1
        t2 = t4 if t2 is None else t2
        t3 = t4 if t3 is None else t3
        self.stats.add_cycle(latency, t1 - t0, t2 - t1 - y1, t3 - t2 - y2, t4 - t3 - y3, t4 - t0 - (y1 + y2 + y3))
        if self._recording:
            self.stats.record_wake(t0)
        grid.advance(t4)
        if self._tells_overruns:
            task.consecutive_overruns = grid.consecutive  # type: ignore[attr-defined]
        if grid.overruns > self._overruns_logged and self._overrun_log.ready(t4):
            log.warning(
                "%s: %d overruns (%d slots missed, %d consecutive) of period %.6f s",
                task.name,
                grid.overruns,
                grid.missed_slots,
                grid.consecutive,
                task.period,
            )
            self._overruns_logged = grid.overruns
        if t4 >= self._next_stats:
            self._report(t4)

    def _report(self, now: float) -> None:
        self._next_stats += self.stats_interval * max(1, int((now - self._next_stats) // self.stats_interval) + 1)
        self.stats.add_zero_cycles(self._zero_cycles)
        self._zero_cycles = 0
        if self.stats_sink is None:
            return
        interval = None if self._last_report is None else now - self._last_report
        self._last_report = now
        assert self.grid is not None
        report = self.stats.report(self.grid, self.clock.wall(), interval)
        report["rt"] = self.rt
        try:
            self.stats_sink(self.task.name, report)
        except Exception:
            self.stats.errors += 1
            if self._error_log.ready(now):
                log.exception("%s: publishing loop statistics failed", self.task.name)

    def run_virtual(self, clock: VirtualClock, bound: float, first: bool, end: float, stop: threading.Event) -> None:
        """`cycle` at each deadline up to `bound` (at it too if `first`) and `end`, on a clock that
        stands still within a cycle: the clock is set to each deadline here (it only moves
        forward: deadlines do) and must not move within a cycle; the same task calls, grid and
        reports, with every phase and the latency 0; a stop request is seen within 16 cycles.
        The loop keeps the grid and the last wake in locals (a virtual run does little else per
        cycle) and writes them back before a report and at the end."""
        task, grid = self.task, self.grid
        assert grid is not None, "start() before cycle()"
        fused, offset = self._fused, clock.wall_offset
        last = self._last_wake
        start, period, slot = grid.start, grid.period, grid.slot
        dl = grid.deadline
        next_stats = self._next_stats
        n = 0
        try:
            while not (dl > bound or (dl == bound and not first) or dl > end):
                clock._t = dl
                dt = task.period if last is None else dl - last
                last = dl
                try:
                    if fused is not None:
                        fused(dl, dt, dl + offset)
                    else:
                        task.read(dl, dt)
                        task.compute(dl, dt)
                        task.write(dl, dt)
                        task.publish(dl, dl + offset)
                    self.last_healthy = dl
                except Exception:
                    self.stats.errors += 1
                    if self._error_log.ready(dl):
                        log.exception("%s: cycle failed (%d errors so far)", task.name, self.stats.errors)
                if clock._t != dl:
                    raise RuntimeError(f"{task.name}: a task moved the virtual clock; use still_clock=False")
                n += 1
                # Grid.advance(dl): a cycle that ends at its own deadline is never an overrun.
                slot += 1
                t0, dl = dl, start + slot * period
                if t0 >= next_stats:
                    self._write_back(grid, slot, dl, last, n)
                    n = 0
                    self._report(t0)
                    next_stats = self._next_stats
                if not n & 15 and stop.is_set():
                    break
        finally:
            self._write_back(grid, slot, dl, last, n)

    def _write_back(self, grid: Grid, slot: int, deadline: float, last: float | None, cycles: int) -> None:
        grid.consecutive = 0
        if self._tells_overruns:
            self.task.consecutive_overruns = 0  # type: ignore[attr-defined]
        grid.slot, grid.deadline = slot, deadline
        self._last_wake = last
        self._zero_cycles += cycles

    def spin_to_deadline(self) -> None:
        """Busy-wait until the deadline (the scheduler slept until spin_s before it); the time
        spun goes to the statistics. It holds the GIL: keep spin_s to tens of microseconds."""
        now = self.clock.now
        deadline = self.deadline
        t0 = t = now()
        while t < deadline:
            t = now()
        self.stats.add_spin(t - t0)

    def stop(self) -> None:
        self.stats.add_zero_cycles(self._zero_cycles)
        self._zero_cycles = 0
        self.task.stop()
