"""What ``kilnd replay`` puts in place of the devices and the bus: :class:`RecordedHardware`
fills a task's process image from a recording (its rows, and its axial profiles through
:class:`RecordedProfile`), :class:`ReplayPublisher` keeps the history of the replay's outputs
only, :class:`NoHardware` stands for a task's second device that a recording does not have.
How a cycle picks its row (grace, holding, BAD) is :mod:`kilnd.tools.replay`'s module doc."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.io.hardware import TruthSignal
from kilnd.io.image import PROFILE_KIND, IOImage
from kilnd.signals.points import Point
from kilnd.signals.quality import Quality
from kilnd.tools.csv_format import STD_SUFFIX, Recording
from kilnd.tools.profile_csv import ProfileSeries

__all__ = ["NoHardware", "RecordedHardware", "RecordedProfile", "ReplayPublisher"]

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
_BLOCK_ROWS = 4096  # rows of a recording made Python lists at a time (RecordedHardware)


class RecordedHardware:
    """A task's Hardware that reads a recording instead of devices.

    ``read(t, dt, image)`` maps the task's time ``t`` to recording time ``t + t_offset`` and fills
    the image from the latest row carrying any of ``points`` at or before it (plus half a period of
    grace for timestamp jitter); see the module docstring for missing signals, empty cells and
    gaps. ``write`` ignores the outputs: a replay observes, it does not control."""

    def __init__(
        self,
        recording: Recording,
        points: list[Point],
        period: float,
        t_offset: float,
        on_read: Callable[[float], None] | None = None,
    ) -> None:
        self.truth: list[TruthSignal] = []
        self.period = float(period)
        self.t_offset = float(t_offset)
        self.on_read = on_read
        self.signals = [p.signal for p in points]
        # profile points: (index, their revolutions) from the profiles file
        self._profiles = [
            (j, p.signal, RecordedProfile(recording.profiles[p.signal]) if p.signal in recording.profiles else None)
            for j, p in enumerate(points)
            if p.kind == PROFILE_KIND
        ]
        self.missing = [
            p.signal
            for p in points
            if p.signal not in recording and not (p.kind == PROFILE_KIND and p.signal in recording.profiles)
        ]
        rows = np.nonzero(recording.rows_with(self.signals))[0]
        self.row_t = recording.t[rows]
        n = len(self.signals)
        self._values = np.full((len(rows), n), np.nan)
        self._quality = np.full((len(rows), n), BAD, dtype=np.int8)
        for j, s in enumerate(self.signals):
            if s in recording:
                self._values[:, j] = recording.values[s][rows]
                q = recording.quality[s][rows]
                self._quality[:, j] = np.where(q < 0, BAD, q)  # an empty cell: bad
        self._held_quality = np.maximum(self._quality, UNCERTAIN)
        self._row_t = self.row_t.tolist()  # Python floats: the cursor loop runs per cycle
        self._bad_values = [math.nan] * n
        self._bad_quality = [BAD] * n
        # A list image (the drive's few inputs) is filled from rows made Python lists a block at
        # a time, so a cycle allocates nothing; an array image by copies.
        self._block = -1
        self._rows: list[list[float]] = []
        self._rows_q: list[list[int]] = []
        self._rows_hq: list[list[int]] = []
        self.grace = 0.5 * self.period
        self.max_hold = 1.5 * self.period
        self._cursor = -1
        self._last = -1
        self.fresh = self.held = self.empty = 0

    def open(self) -> None:
        pass

    def read(self, t: float, dt: float, image: IOImage) -> None:
        rec_t = t + self.t_offset
        if self.on_read is not None:
            self.on_read(rec_t)
        rows, c = self._row_t, self._cursor
        limit = rec_t + self.grace
        while c + 1 < len(rows) and rows[c + 1] <= limit:
            c += 1
        self._cursor = c
        if c < 0 or (c == self._last and rec_t - rows[c] > self.max_hold):
            state = 0
            self.empty += 1
        elif c == self._last:
            state = 1
            self.held += 1
        else:
            state = 2
            self.fresh += 1
        self._last = c
        value, quality, stamp = image.value, image.quality, image.stamp
        if isinstance(value, np.ndarray):
            assert isinstance(quality, np.ndarray) and isinstance(stamp, np.ndarray)
            if state == 0:
                value.fill(math.nan)
                quality.fill(BAD)
            else:
                np.copyto(value, self._values[c])
                np.copyto(quality, self._held_quality[c] if state == 1 else self._quality[c])
            stamp.fill(t)
        else:
            if state == 0:
                value[:] = self._bad_values
                quality[:] = self._bad_quality
            else:
                b, k = divmod(c, _BLOCK_ROWS)
                if b != self._block:
                    rows_ = slice(b * _BLOCK_ROWS, (b + 1) * _BLOCK_ROWS)
                    self._block = b
                    self._rows = self._values[rows_].tolist()
                    self._rows_q = self._quality[rows_].tolist()
                    self._rows_hq = self._held_quality[rows_].tolist()
                value[:] = self._rows[k]
                quality[:] = self._rows_hq[k] if state == 1 else self._rows_q[k]
            for j in range(len(stamp)):
                stamp[j] = t
        for j, signal, rp in self._profiles:
            if rp is None:
                value[j], quality[j] = math.nan, BAD
            else:
                value[j], quality[j], rev_t = rp.fill(limit, image.profiles[signal])
                stamp[j] = rev_t - self.t_offset  # the revolution's own time, as a driver stamps it

    def write(self, t: float, dt: float, image: IOImage) -> None:
        pass  # the recorded plant never sees a replay's commands

    def close(self) -> None:
        pass

    def health(self) -> dict[str, str]:
        if self.missing:
            return {"recording": f"{len(self.missing)} signal(s) not recorded"}
        return {"recording": "ok"}


class RecordedProfile:
    """One profile signal's recorded revolutions, handed to an image's AxialProfile in time."""

    def __init__(self, series: ProfileSeries) -> None:
        self.series = series
        n = len(series)
        self.quality = np.full(n, BAD, dtype=np.int8)
        for k in range(n):
            _, v, q = series.at(k)
            has = np.isfinite(v)
            if has.any():
                self.quality[k] = int(q[has].max())
        gaps = np.diff(series.t)
        self.stale_s = 3.0 * float(np.median(gaps)) if gaps.size else math.inf
        self._k = -1

    def fill(self, t: float, profile) -> tuple[float, int, float]:
        """(value, quality, the revolution's recorded time) of the point at recording time
        ``t``; the profile gets the latest revolution at or before ``t`` when it is a new one."""
        s = self.series
        k = s.latest(t)
        if k < 0:
            return math.nan, BAD, t
        if k != self._k:
            pos, vals, q = s.at(k)
            profile.set(pos, vals, q, int(s.revolution[k]), float(s.t[k]))
            self._k = k
        quality = int(self.quality[k]) if t - s.t[k] <= self.stale_s else BAD
        return float(s.revolution[k]), quality, float(s.t[k])


class ReplayPublisher(MemoryPublisher):
    """A MemoryPublisher with history, of the replay's outputs only (the inputs the tasks publish
    again are the recording's own: storing them would only slow the replay down), that also keeps
    the ``std`` a Kalman filter publishes with a value, as the history of ``<signal>#std``."""

    def __init__(self, outputs: list[str]) -> None:
        super().__init__(keep_history=True)
        self._outputs = set(outputs)
        self._kept: list[bool] = []

    def declare(self, suffix: str, unit: str = "") -> int:
        handle = super().declare(suffix, unit)
        self._kept.append(suffix in self._outputs)
        return handle

    def wants(self, handle: int) -> bool:
        return self._kept[handle]

    def put_json(self, handle: int, obj: dict) -> bool:
        return True  # status and alarm objects are no part of RESULT.csv

    def put_many(self, handles, values, qualities, ts, extras=None) -> int:
        """A cycle's outputs straight into their histories (what put() does per sample)."""
        hist, kept, last = self._hist, self._kept, self._last
        std = extras.get("std") if extras else None
        for k, h in enumerate(handles):
            if not kept[h]:
                continue
            v = values[k]
            q = label = qualities[k]
            if v.__class__ is float and v - v != 0.0:
                v, q = None, "bad"
            last[h] = (v, q, ts, {})
            self._n[h] += 1
            hist[h].append((ts, v, q))
            if std is not None and std[k] is not None:
                self._std_history(h).append((ts, std[k], label))
        return len(handles)

    def _std_history(self, handle: int) -> list:
        assert self.history is not None
        return self.history.setdefault(self.suffixes[handle] + STD_SUFFIX, [])

    def put(self, handle: int, value, quality: str = "good", ts: float | None = None, **extra) -> bool:
        if not self._kept[handle]:
            return True
        ok = super().put(handle, value, quality, ts, **extra)
        std = extra.get("std")
        if std is not None:
            key = self.suffixes[handle] + STD_SUFFIX
            assert self.history is not None  # kept: made with keep_history=True
            with self._lock:
                self.history.setdefault(key, []).append((ts, std, quality))
        return ok


class NoHardware:
    truth: list = []

    def open(self) -> None: ...
    def read(self, t, dt, image) -> None: ...
    def write(self, t, dt, image) -> None: ...
    def close(self) -> None: ...
    def health(self) -> dict[str, str]:
        return {}
