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
    `stop_event` and records why in `failures`, so the daemon stops instead of running half."""

    def __init__(self, runners: list[TaskRunner], before_run: Callable[[], None] = lambda: None) -> None:
        self.runners = runners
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
            while runner.clock.sleep_until(runner.deadline, self.stop_event):
                runner.cycle()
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
    def __init__(self, runners: list[TaskRunner], clock: VirtualClock) -> None:
        for r in runners:
            if r.clock is not clock:
                raise ValueError("all runners must share the scheduler's virtual clock")
        self.runners = runners
        self.clock = clock
        self.stop_event = threading.Event()

    def run(self, duration: float) -> None:
        for r in self.runners:
            r.task.start(self.clock.now())
        t0 = self.clock.now()
        for r in self.runners:
            r.begin(t0)
        end = t0 + duration
        try:
            while not self.stop_event.is_set():
                runner = min(self.runners, key=lambda r: r.deadline)
                if runner.deadline > end:
                    break
                self.clock.sleep_until(runner.deadline, self.stop_event)
                runner.cycle()
        finally:
            for r in self.runners:
                r.stop()

    def request_stop(self) -> None:
        self.stop_event.set()
