"""Clocks the loop is handed. Algorithms never read a clock; only the schedulers do.

`MonotonicClock` is CLOCK_MONOTONIC with `time.sleep` (clock_nanosleep on Linux, Python >= 3.11)
to an absolute deadline. `VirtualClock` only moves when told, so a test or a simulation runs the
same loop code on virtual time, as fast as the CPU allows.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""

    def wall(self) -> float:
        """Unix time in seconds matching now(), for timestamps on published samples."""

    def sleep_until(self, deadline: float, stop: threading.Event) -> bool:
        """Block until `deadline` (monotonic seconds); False if `stop` was set meanwhile."""


class MonotonicClock:
    """Real time. No busy-wait for the last microseconds: a spinning thread would hold the GIL
    against the other tasks; the loop threads set a 1 ns timer slack instead (loop.realtime)."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        # Read each time, not offset from monotonic once: an NTP step must reach the timestamps.
        return time.time()

    def sleep_until(self, deadline: float, stop: threading.Event) -> bool:
        # Sleep in slices of at most 0.2 s so a stop request is seen promptly even at 0.1 Hz.
        while not stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            time.sleep(min(remaining, 0.2))
        return not stop.is_set()


class VirtualClock:
    """Virtual time. `sleep_until` jumps to the deadline; `advance` lets a test spend time."""

    def __init__(self, start: float = 0.0, wall_offset: float = 1.7e9) -> None:
        self._t = start
        self.wall_offset = wall_offset  # wall() - now()

    def now(self) -> float:
        return self._t

    def wall(self) -> float:
        return self._t + self.wall_offset

    def advance(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("virtual time cannot go backwards")
        self._t += seconds

    def sleep_until(self, deadline: float, stop: threading.Event) -> bool:
        if deadline > self._t:
            self._t = deadline
        return not stop.is_set()
