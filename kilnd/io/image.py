"""Preallocated values and qualities of a task's points.

Plain Python lists, not numpy arrays: the drive task touches a handful of scalars at 1 kHz and
list indexing of floats is cheaper than numpy scalar access.

An input of kind ``shell_profile`` (a shell scanner's axial profile, one per revolution) also
has a preallocated :class:`~kilnd.signals.profiles.AxialProfile` in ``profiles[signal]``
(``params["capacity"]`` points, default 1024) that the hardware fills in place; its scalar
``value`` is the revolution counter and its ``quality`` the profile's as a whole.
"""

from __future__ import annotations

import math

from kilnd.signals.points import Point
from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality

PROFILE_KIND = "shell_profile"


class IOImage:
    def __init__(self, inputs: list[Point], outputs: list[Point]) -> None:
        self.inputs = list(inputs)
        self.outputs = list(outputs)
        self.value: list[float] = [math.nan] * len(self.inputs)
        self.quality: list[int] = [int(Quality.BAD)] * len(self.inputs)
        self.stamp: list[float] = [-math.inf] * len(self.inputs)  # monotonic time of the sample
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
