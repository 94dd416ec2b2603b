"""Preallocated values and qualities of a task's points.

Plain Python lists, not numpy arrays: the drive task touches a handful of scalars at 1 kHz and
list indexing of floats is cheaper than numpy scalar access.
"""

from __future__ import annotations

import math

from kilnd.signals.points import Point
from kilnd.signals.quality import Quality


class IOImage:
    def __init__(self, inputs: list[Point], outputs: list[Point]) -> None:
        self.inputs = list(inputs)
        self.outputs = list(outputs)
        self.value: list[float] = [math.nan] * len(self.inputs)
        self.quality: list[int] = [int(Quality.BAD)] * len(self.inputs)
        self.stamp: list[float] = [-math.inf] * len(self.inputs)  # monotonic time of the sample
        self.out: list[float] = [0.0] * len(self.outputs)
        self.out_quality: list[int] = [int(Quality.GOOD)] * len(self.outputs)  # of the write
        self._in_index = {p.signal: i for i, p in enumerate(self.inputs)}
        self._out_index = {p.signal: i for i, p in enumerate(self.outputs)}

    def index(self, signal: str) -> int:
        return self._in_index[signal]

    def out_index(self, signal: str) -> int:
        return self._out_index[signal]
