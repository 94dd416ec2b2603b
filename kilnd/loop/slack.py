"""The fastest task's slack: where a slower thread can hold the GIL without delaying it.

A Python thread holds the GIL while it runs bytecode; a loop thread that wakes meanwhile waits
for it, up to ``loop.gil_switch_interval_s`` and the rest of whatever C call the holder is in.
The drive task wakes every millisecond and works a few tens of microseconds; the thermal task
works for a millisecond or so once a second. `Slack.wait` lets the slower thread step aside:
called between its phases, it sleeps (without the GIL) past the fast task's next cycle when that
cycle is due within ``guard_s``, or when the fast task is still in the cycle it has just begun,
so the slower task's next phase starts just after a fast cycle ended and has most of a period to
itself. The garbage collector's slack collections wait the same way (`kilnd.loop.gc_policy`).
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["Slack"]


class Slack:
    def __init__(
        self,
        next_deadline: Callable[[], float | None],
        period: float,
        now: Callable[[], float] = time.monotonic,
        guard_s: float = 300e-6,
        margin_s: float = 150e-6,
    ) -> None:
        """``next_deadline``: the fast task's next deadline (None before it runs); ``period``:
        its period; ``margin_s``: how long its cycle takes (its busy time, most of the time)."""
        self.next_deadline = next_deadline
        self.period = period
        self.now = now
        self.guard_s = guard_s
        self.margin_s = margin_s
        self.waited = 0.0  # seconds slept, all calls

    def wait(self, guard_s: float | None = None) -> float:
        """Sleep to just after the fast task's cycle when one is due within ``guard_s`` (default
        the instance's) or has just begun; returns the seconds slept."""
        deadline = self.next_deadline()
        if deadline is None:
            return 0.0
        now = self.now()
        left = deadline - now
        guard = self.guard_s if guard_s is None else guard_s
        if 0.0 < left < guard:
            sleep = left + self.margin_s
        else:
            since = self.period - left  # into the cycle that began at deadline - period
            sleep = self.margin_s - since if 0.0 <= since < self.margin_s else 0.0
        if 0.0 < sleep < 0.1:
            time.sleep(sleep)  # (without the GIL: the fast cycle runs meanwhile)
            self.waited += sleep
            return sleep
        return 0.0
