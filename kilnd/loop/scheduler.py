"""Schedulers: the only code that runs task cycles.

`ThreadedScheduler` gives each task its own thread on a real clock, so a slow device in one task
never stalls another. `VirtualScheduler` runs all tasks in one thread on a virtual clock in
deadline order: the same cycles, deterministic, faster than real time.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from kilnd.loop.clock import VirtualClock
from kilnd.loop.realtime import apply_thread_settings
from kilnd.loop.runner import TaskRunner

log = logging.getLogger("kilnd.loop")

START_TIMEOUT_S = 60.0  # opening every device of every task must not take longer


class ThreadedScheduler:
    """Start-up in two steps: every task starts (opens its devices) in its own thread; then,
    once all have, `before_run` runs (the daemon freezes the heap there, while no loop runs) and
    every task goes on one grid from a common t0. A task thread that dies or fails to start sets
    `stop_event` and records why in `failures`, so the daemon stops instead of running half.
    ``after_cycle``: per task name, called in that task's thread after each of its cycles, outside
    its timed phases (the daemon's garbage collections in the thermal task's slack);
    ``on_thread_start(task name)`` is called in each task's thread first."""

    def __init__(
        self,
        runners: list[TaskRunner],
        before_run: Callable[[], None] = lambda: None,
        after_cycle: dict[str, Callable[[], None]] | None = None,
        on_thread_start: Callable[[str], None] = lambda name: None,
    ) -> None:
        self.runners = runners
        self._on_thread_start = on_thread_start
        self._after_cycle = dict(after_cycle or {})  # by task name: run in its thread after each cycle
        self.stop_event = threading.Event()
        self.failures: list[BaseException] = []
        self._before_run = before_run
        self._threads: list[threading.Thread] = []
        self._started = threading.Barrier(len(runners) + 1)
        self._go = threading.Event()
        self._t0 = 0.0

    def _fail(self, runner: TaskRunner, exc: BaseException) -> None:
        log.error("%s: task thread failed", runner.task.name, exc_info=exc)
        self.failures.append(exc)
        self.stop_event.set()
        self._go.set()

    def _run(self, runner: TaskRunner) -> None:
        self._on_thread_start(runner.task.name)
        runner.rt = apply_thread_settings(runner.task.name, runner.fifo_priority, runner.cpu)
        try:
            runner.task.start(runner.clock.now())
        except BaseException as exc:
            self._fail(runner, exc)
            self._started.abort()
            runner.stop()  # close whatever the failed start opened
            return
        try:
            self._started.wait(START_TIMEOUT_S)
            self._go.wait()
            if self.stop_event.is_set():
                return
            runner.begin(self._t0)
            spin, after = runner.spin_s, self._after_cycle.get(runner.task.name)
            while runner.clock.sleep_until(runner.deadline - spin, self.stop_event):
                if spin:
                    runner.spin_to_deadline()
                runner.cycle()
                if after is not None:
                    after()
        except threading.BrokenBarrierError:
            pass
        except BaseException as exc:
            self._fail(runner, exc)
        finally:
            try:
                runner.stop()
            except BaseException as exc:
                self._fail(runner, exc)

    def start(self) -> None:
        for r in self.runners:
            th = threading.Thread(target=self._run, args=(r,), name=f"kilnd-{r.task.name}", daemon=True)
            th.start()
            self._threads.append(th)
        try:
            self._started.wait(START_TIMEOUT_S)
        except threading.BrokenBarrierError:
            if not self.failures:
                self.failures.append(TimeoutError(f"tasks did not start within {START_TIMEOUT_S:g} s"))
            self.stop_event.set()
        if not self.stop_event.is_set():
            self._before_run()
            clock = self.runners[0].clock
            self._t0 = clock.now()
        self._go.set()

    def request_stop(self) -> None:
        self.stop_event.set()

    def join(self, timeout: float | None = None) -> None:
        for th in self._threads:
            th.join(timeout)

    def alive(self) -> bool:
        return all(th.is_alive() for th in self._threads)


class VirtualScheduler:
    """All runners in one thread in deadline order (the first in list order on a tie). The
    earliest runs a batch of cycles up to the next deadline of another, so the order is that of
    picking the earliest before every cycle without doing so. ``still_clock=True``: no task
    advances the clock within a cycle (the daemon's, the replay's), so the runners use
    `TaskRunner.run_virtual`; tests whose tasks spend virtual time leave it False."""

    def __init__(self, runners: list[TaskRunner], clock: VirtualClock, still_clock: bool = False) -> None:
        for r in runners:
            if r.clock is not clock:
                raise ValueError("all runners must share the scheduler's virtual clock")
        self.runners = runners
        self.clock = clock
        self.still_clock = still_clock
        self.stop_event = threading.Event()

    def run(self, duration: float) -> None:
        runners, clock, stop = self.runners, self.clock, self.stop_event
        for r in runners:
            r.task.start(clock.now())
        t0 = clock.now()
        for r in runners:
            r.begin(t0)
        end = t0 + duration
        try:
            while not stop.is_set():
                i = min(range(len(runners)), key=lambda j: runners[j].deadline)
                runner = runners[i]
                if runner.deadline > end:
                    break
                # run it while its deadline comes before every other's (or ties and it is first)
                bound, first = end, True  # first: runner i goes before the others at `bound`
                for j, r in enumerate(runners):
                    if j == i:
                        continue
                    if r.deadline < bound:
                        bound, first = r.deadline, i < j
                    elif r.deadline == bound and j < i:
                        first = False
                grid = runner.grid
                assert grid is not None
                if self.still_clock:
                    runner.run_virtual(clock, bound, first, end, stop)
                    continue
                while True:
                    dl = grid.deadline
                    if dl > bound or (dl == bound and not first) or dl > end:
                        break
                    clock.sleep_until(dl, stop)
                    runner.cycle()
                    if stop.is_set():
                        break
        finally:
            for r in runners:
                r.stop()

    def request_stop(self) -> None:
        self.stop_event.set()
