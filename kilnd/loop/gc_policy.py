"""The cyclic garbage collector kept out of the loops: timed, and run only in a slack window.

A collection holds the GIL for its whole length, whichever thread triggers it, so an automatic
collection in the thermal task (or the bus's threads) delays the drive task as much as one in the
drive task itself. With ``loop.gc = "slack"`` the daemon freezes the heap after start-up (every
object made until then is left out of collections for good), turns automatic collection off,
and the thermal task's thread collects after its own cycle, at the moment just after a drive
cycle has ended (`SlackCollector`): the youngest generation every thermal cycle, the middle one
every 10th, everything every 100th. What the loops allocate per cycle is little and short-lived
(reference counting frees it), so there is little to collect and a collection is short.

`GcMonitor` times every collection through ``gc.callbacks``: per window (a task's loop
statistics interval) the collections of each generation, their longest and total time, and how
many ran in that task's own thread.
"""

from __future__ import annotations

import gc
import threading
import time

from kilnd.loop.slack import Slack

__all__ = ["GcMonitor", "SlackCollector"]

MAX_EVENTS = 100_000


class _Window:
    __slots__ = ("counts", "total", "longest", "own")

    def __init__(self) -> None:
        self.counts = [0, 0, 0]
        self.total = 0.0
        self.longest = 0.0
        self.own = 0


class GcMonitor:
    """Collections by window: ``watch(task)`` from the task's thread, ``take(task)`` per report."""

    def __init__(self) -> None:
        self._windows: dict[str, _Window] = {}
        self.totals = _Window()  # since install: never taken
        self.by_task: dict[str, int] = {}  # since install: collections in each task's thread
        # (monotonic start, seconds, task or None) of each collection, the first MAX_EVENTS
        self.events: list[tuple[float, float, str | None]] = []
        self._threads: dict[int, str] = {}  # thread ident -> task
        self._started: dict[int, float] = {}
        self._installed = False

    def install(self) -> None:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True

    def uninstall(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._callback)
            self._installed = False

    def reset_totals(self) -> None:
        """Start the totals and events afresh (after start-up's own collections)."""
        self.totals = _Window()
        self.by_task = {}
        self.events = []

    def watch(self, task: str) -> None:
        """Keep a window for ``task``, whose thread is the calling one."""
        self._threads[threading.get_ident()] = task
        self._windows.setdefault(task, _Window())

    def _callback(self, phase: str, info: dict) -> None:
        ident = threading.get_ident()
        if phase == "start":
            self._started[ident] = time.perf_counter()
            return
        t0 = self._started.pop(ident, None)
        if t0 is None:
            return
        took = time.perf_counter() - t0
        gen = min(int(info.get("generation", 0)), 2)
        own = self._threads.get(ident)
        t = self.totals
        t.counts[gen] += 1
        t.total += took
        t.longest = max(t.longest, took)
        if own is not None:
            self.by_task[own] = self.by_task.get(own, 0) + 1
        if len(self.events) < MAX_EVENTS:
            self.events.append((time.monotonic() - took, took, own))
        for task, w in list(self._windows.items()):
            w.counts[gen] += 1
            w.total += took
            if took > w.longest:
                w.longest = took
            if task == own:
                w.own += 1

    def take(self, task: str) -> dict[str, object]:
        """The window of ``task`` since its last take, for its loop statistics (and a new one):
        ``{"collections": [gen0, gen1, gen2], "max_us", "total_us", "in_task"}``."""
        w = self._windows.get(task)
        self._windows[task] = _Window()
        if w is None:
            w = _Window()
        return {
            "collections": w.counts,
            "max_us": round(w.longest * 1e6, 1),
            "total_us": round(w.total * 1e6, 1),
            "in_task": w.own,
        }


class SlackCollector:
    """`after_cycle`, run in the thermal task's thread after each of its cycles: wait for the
    fastest task's slack (`kilnd.loop.slack.Slack`: just after its next cycle, or the one it is
    in), then collect one generation (0; 1 every ``middle_every``-th; 2 every ``full_every``-th
    call)."""

    def __init__(self, slack: Slack, middle_every: int = 10, full_every: int = 100) -> None:
        self.slack = slack
        self.middle_every = middle_every
        self.full_every = full_every
        self.calls = 0

    def generation(self) -> int:
        k = self.calls
        return 2 if k % self.full_every == 0 else (1 if k % self.middle_every == 0 else 0)

    def after_cycle(self) -> None:
        self.calls += 1
        gen = self.generation()
        self.slack.wait(guard_s=self.slack.period)  # a whole fast period: it starts right after one
        gc.collect(gen)
