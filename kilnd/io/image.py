"""Preallocated values and qualities of a task's points.

Plain Python lists by default: the drive task touches a handful of scalars at 1 kHz and list
indexing of floats is cheaper than numpy scalar access. ``arrays=True`` makes the inputs numpy
arrays (value and stamp float64, quality int8) for a task that works on all of them at once (the
thermal task: thousands of thermocouples are checked, held and published by array operations);
item access and slice assignment work on either, so a driver fills both alike.

An input of kind ``shell_profile`` (a shell scanner's axial profile, one per revolution) also
has a preallocated :class:`~kilnd.signals.profiles.AxialProfile` in ``profiles[signal]``
(``params["capacity"]`` points, default 1024) that the hardware fills in place; its scalar
``value`` is the revolution counter and its ``quality`` the profile's as a whole.
"""

from __future__ import annotations

import math

import numpy as np

from kilnd.signals.points import Point
from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality

PROFILE_KIND = "shell_profile"


class IOImage:
    value: list[float] | np.ndarray
    quality: list[int] | np.ndarray
    stamp: list[float] | np.ndarray

    def __init__(self, inputs: list[Point], outputs: list[Point], arrays: bool = False) -> None:
        self.inputs = list(inputs)
        self.outputs = list(outputs)
        n = len(self.inputs)
        self.arrays = arrays
        if arrays:
            self.value = np.full(n, math.nan)
            self.quality = np.full(n, int(Quality.BAD), dtype=np.int8)
            self.stamp = np.full(n, -math.inf)
        else:
            self.value = [math.nan] * n
            self.quality = [int(Quality.BAD)] * n
            self.stamp = [-math.inf] * n  # monotonic time of the sample
        self.out: list[float] = [0.0] * len(self.outputs)
        self.out_quality: list[int] = [int(Quality.GOOD)] * len(self.outputs)  # of the write
        self.profiles: dict[str, AxialProfile] = {
            p.signal: AxialProfile(int(p.params.get("capacity", 1024)), p.unit)
            for p in self.inputs
            if p.kind == PROFILE_KIND
        }
        self._in_index = {p.signal: i for i, p in enumerate(self.inputs)}
        self._out_index = {p.signal: i for i, p in enumerate(self.outputs)}

    def index(self, signal: str) -> int:
        return self._in_index[signal]

    def out_index(self, signal: str) -> int:
        return self._out_index[signal]
