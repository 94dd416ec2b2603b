"""Axial profiles in a recording: the long-format file beside it, ``<name>.profiles.csv``.

A profile (a scanner's image, an estimate per section: :mod:`kilnd.signals.profiles`) has
hundreds of points per revolution, positions that may move (the scanner's observed span), and
arrives every 15-60 s: a column per point in the recording would be hundreds of mostly empty
cells per 1 Hz row, and a header that cannot follow the positions. So ``kilnd record OUT.csv``
writes the profiles in long format beside the recording, in ``OUT.profiles.csv``::

    t,signal,revolution,position_m,value,quality
    1765555230.5,shell/profile,1234,0.0,231.5,good
    1765555230.5,shell/profile,1234,0.07,,bad
    ...

- one row per point and revolution; the rows of one revolution are consecutive and share ``t``
  (the payload's ``ts``, Unix seconds), ``signal`` (the bus key without the prefix) and
  ``revolution``; their positions (m from the kiln's inlet) increase;
- ``value`` is empty where the point had none (``null`` on the bus), and reads back as NaN,
  ``bad``; ``quality`` is the point's label (a payload's single label is repeated);
- per signal, ``t`` never decreases; several signals may interleave by revolution.

The recording itself (``OUT.csv``) holds the scalar signals only. :func:`read_profiles` gives
one :class:`ProfileSeries` per signal (``kilnd.tools.csv_format.read_recording`` reads it into
``Recording.profiles`` when the file is there), and :class:`ProfileWriter` writes the file
whole lines at a time, like the recording's writer.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kilnd.signals.quality import LABELS
from kilnd.tools.csv_format import RecordingError

__all__ = ["HEADER", "ProfileSeries", "ProfileWriter", "profiles_path", "read_profiles"]

HEADER = ("t", "signal", "revolution", "position_m", "value", "quality")
_CODE = {label: i for i, label in enumerate(LABELS)}


def profiles_path(recording: str | Path) -> Path:
    """``run.csv`` -> ``run.profiles.csv`` (another name: ``name.profiles.csv``)."""
    p = Path(recording)
    return p.with_name((p.stem if p.suffix == ".csv" else p.name) + ".profiles.csv")


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
@dataclass
class ProfileSeries:
    """The revolutions of one profile signal, in time order: revolution k's points are
    ``positions[start[k]:start[k + 1]]`` (and ``values``, ``quality`` alike)."""

    signal: str
    t: np.ndarray
    revolution: np.ndarray
    start: np.ndarray
    positions: np.ndarray
    values: np.ndarray
    quality: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions, values, quality) of revolution k (views)."""
        a, b = int(self.start[k]), int(self.start[k + 1])
        return self.positions[a:b], self.values[a:b], self.quality[a:b]

    def latest(self, t: float) -> int:
        """Index of the last revolution at or before ``t``; -1 if none."""
        return bisect.bisect_right(self._t, t) - 1

    def __post_init__(self) -> None:
        self._t = self.t.tolist()


class _Builder:
    def __init__(self, signal: str) -> None:
        self.signal = signal
        self.t: list[float] = []
        self.rev: list[int] = []
        self.start: list[int] = [0]
        self.pos: list[float] = []
        self.val: list[float] = []
        self.q: list[int] = []

    def series(self) -> ProfileSeries:
        return ProfileSeries(
            self.signal,
            np.asarray(self.t, dtype=float),
            np.asarray(self.rev, dtype=np.int64),
            np.asarray(self.start, dtype=np.int64),
            np.asarray(self.pos, dtype=float),
            np.asarray(self.val, dtype=float),
            np.asarray(self.q, dtype=np.int8),
        )


def read_profiles(path: str | Path, signals: Iterable[str] | None = None) -> dict[str, ProfileSeries]:
    """Read a profiles file (only ``signals`` if given); RecordingError naming the line."""
    path = str(path)
    wanted = None if signals is None else set(signals)
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    out: dict[str, _Builder] = {}
    with f:
        reader = csv.reader(f)
        try:
            header = next(reader, None)
            if header is None:
                return {}
            if tuple(h.strip() for h in header) != HEADER:
                raise RecordingError(f"{path}: line 1: expected the header {','.join(HEADER)}")
            cur: tuple[str, float, int] | None = None
            b: _Builder | None = None
            for row in reader:
                line = reader.line_num
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if len(row) != 6:
                    raise RecordingError(f"{path}: line {line}: {len(row)} fields, the header has 6")
                signal = row[1]
                if wanted is not None and signal not in wanted:
                    continue
                try:
                    t, rev, z = float(row[0]), int(row[2]), float(row[3])
                    v = float(row[4]) if row[4].strip() else math.nan
                except ValueError:
                    raise RecordingError(
                        f"{path}: line {line}: t, revolution, position_m and value must be numbers"
                    ) from None
                q = _CODE.get(row[5].strip().lower())
                if q is None:
                    raise RecordingError(f"{path}: line {line}: quality {row[5]!r} is not good, uncertain or bad")
                if not (math.isfinite(t) and math.isfinite(z)):
                    raise RecordingError(f"{path}: line {line}: t and position_m must be finite")
                key = (signal, t, rev)
                if key != cur:  # a new revolution
                    b = out.get(signal)
                    if b is None:
                        b = out[signal] = _Builder(signal)
                    if b.t:
                        b.start.append(len(b.pos))
                        if t < b.t[-1]:
                            raise RecordingError(
                                f"{path}: line {line}: {signal}: time goes backwards ({t!r} after {b.t[-1]!r})"
                            )
                    b.t.append(t)
                    b.rev.append(rev)
                    cur = key
                elif z <= b.pos[-1]:  # type: ignore[union-attr]
                    raise RecordingError(f"{path}: line {line}: {signal}: positions must increase within a revolution")
                assert b is not None
                b.pos.append(z)
                b.val.append(v)
                b.q.append(2 if v != v else q)  # a point without a value is bad
        except csv.Error as exc:
            raise RecordingError(f"{path}: line {reader.line_num}: not valid CSV: {exc}") from None
    for bb in out.values():
        bb.start.append(len(bb.pos))
    return {s: bb.series() for s, bb in out.items()}


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
class ProfileWriter:
    """Write profiles to ``path`` in the long format. The file is made at the first profile (a
    recording without profiles has none); an existing one is removed at start when
    ``overwrite`` (a stale file must not pair with a new recording), else FileExistsError.
    ``add`` from one thread; ``tick()`` flushes every ``flush_interval_s``; ``close()`` flushes
    and fsyncs. A revolution older than the signal's last one is dropped and counted in
    ``late``; the same revolution again (a repeated sample) is skipped."""

    def __init__(
        self,
        path: str | Path,
        *,
        overwrite: bool = True,
        flush_interval_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise FileExistsError(str(self.path))
            self.path.unlink()
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._file: io.FileIO | None = None
        self._buf: list[str] = []
        self._last: dict[str, tuple[float, int]] = {}
        self._quoted: dict[str, str] = {}
        self._last_flush = clock()
        self.revolutions = 0
        self.points = 0
        self.late = 0
        self.closed = False

    def _cell(self, signal: str) -> str:
        q = self._quoted.get(signal)
        if q is None:
            s = io.StringIO()
            csv.writer(s, lineterminator="").writerow([signal])
            q = self._quoted[signal] = s.getvalue()
        return q

    def add(
        self, signal: str, ts: float, revolution: int, positions: np.ndarray, values: np.ndarray, quality: np.ndarray
    ) -> bool:
        """Queue one revolution; False if it was dropped (late) or a repeat."""
        if self.closed:
            raise ValueError("the profiles file is closed")
        ts = float(ts)
        if not math.isfinite(ts):
            raise ValueError(f"{signal}: ts must be finite seconds, got {ts!r}")
        last = self._last.get(signal)
        if last is not None:
            if (ts, revolution) == last:
                return False
            if ts < last[0]:
                self.late += 1
                return False
        self._last[signal] = (ts, int(revolution))
        head = f"{ts!r},{self._cell(signal)},{int(revolution)},"
        v = np.asarray(values, dtype=float)
        finite = np.isfinite(v)
        codes = np.where(finite, np.asarray(quality, dtype=np.int8), 2)
        cells = [repr(x) if ok else "" for x, ok in zip(v.tolist(), finite.tolist())]
        self._buf.extend(
            f"{head}{z!r},{cell},{LABELS[c]}\n"
            for z, cell, c in zip(np.asarray(positions, dtype=float).tolist(), cells, codes.tolist())
        )
        self.revolutions += 1
        self.points += len(cells)
        return True

    def tick(self) -> None:
        if self._buf and self._clock() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Hand whole lines to the OS in one write."""
        if not self._buf:
            return
        f = self._file
        if f is None:
            f = self._file = io.FileIO(self.path, "x")
            self._buf.insert(0, ",".join(HEADER) + "\n")
        data = memoryview("".join(self._buf).encode("utf-8"))
        self._buf.clear()
        while data:
            n = f.write(data) or 0
            data = data[n:]
        self._last_flush = self._clock()

    def close(self) -> None:
        if self.closed:
            return
        try:
            self.flush()
            if self._file is not None:
                os.fsync(self._file.fileno())
        finally:
            self.closed = True
            if self._file is not None:
                self._file.close()
