"""The latest revolution, handed from a scanner's client thread to the loop without waiting.

A triple buffer: the writer fills its own slot and swaps it with the 'ready' one; the reader swaps
'ready' with its own when there is a fresh one. Each swap is a few index assignments under a lock
that is never held while anything is copied, so neither side waits for the other's work, and the
reader always gets the newest whole revolution (an older one that it never took is overwritten,
never queued).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality

T = TypeVar("T")


@dataclass
class Revolution:
    """One slot: a profile in kiln coordinates and what the checks made of it."""

    profile: AxialProfile
    quality: int = int(Quality.BAD)  # of the revolution as a whole
    arrival: float = -math.inf  # monotonic time it was taken from the device
    status: str = ""
    extra: dict = field(default_factory=dict)


class Handover(Generic[T]):
    def __init__(self, make: Callable[[], T]) -> None:
        self._slots = [make(), make(), make()]
        self._back, self._ready, self._front = 0, 1, 2
        self._fresh = False
        self._lock = threading.Lock()
        self.published = 0  # by the writer
        self.taken = 0  # by the reader

    # -- writer ------------------------------------------------------------------------------
    @property
    def back(self) -> T:
        """The writer's slot: fill it, then :meth:`publish`."""
        return self._slots[self._back]

    def publish(self) -> None:
        with self._lock:
            self._back, self._ready = self._ready, self._back
            self._fresh = True
            self.published += 1

    # -- reader ------------------------------------------------------------------------------
    def take(self) -> T | None:
        """The newest slot published since the last take, or None; it is the reader's until the
        next take."""
        with self._lock:
            if not self._fresh:
                return None
            self._front, self._ready = self._ready, self._front
            self._fresh = False
            self.taken += 1
        return self._slots[self._front]

    @property
    def front(self) -> T:
        """The reader's slot (the last one taken)."""
        return self._slots[self._front]
