"""The progress line of a long offline run (``kilnd replay``, ``kilnd simulate``) on a terminal:

replay [#########.....................]  31.0 %  2.79 of 9.00 h  2.1 h/s
"""

from __future__ import annotations

import math
import time
from typing import TextIO

__all__ = ["ProgressLine", "is_tty"]


def is_tty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


class ProgressLine:
    """``label [###....]  p %  done of total h  speed`` redrawn in place at most every ``every_s``
    of wall time; ``speed`` is "x" (times real time) or "h/s" (hours of data a second)."""

    WIDTH = 30

    def __init__(self, stream: TextIO, label: str, total_s: float, *, every_s: float, speed: str = "x") -> None:
        self.stream, self.label, self.total = stream, label, max(total_s, 1e-9)
        self.every_s, self.speed = every_s, speed
        self.start = time.monotonic()
        self.last = -math.inf  # the first update draws
        self.drawn = False

    def update(self, done_s: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < self.every_s:
            return
        self.last = now
        done = min(max(done_s, 0.0), self.total)
        elapsed = max(now - self.start, 1e-9)
        rate = f"{done / elapsed:.0f}x" if self.speed == "x" else f"{done / 3600.0 / elapsed:.3g} h/s"
        bar = "#" * int(done / self.total * self.WIDTH)
        self.stream.write(
            f"\r{self.label} [{bar:<{self.WIDTH}}] {100 * done / self.total:5.1f} %  {done / 3600:.2f} of "
            f"{self.total / 3600:.2f} h  {rate} "
        )
        self.stream.flush()
        self.drawn = True

    def close(self, done_s: float | None = None) -> None:
        """End the line: drawn once more at ``done_s`` when given; nothing if never drawn."""
        if done_s is not None:
            self.update(done_s, force=True)
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
