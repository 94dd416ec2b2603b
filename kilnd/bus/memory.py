"""A soft publisher: keeps the latest sample of every signal in memory instead of sending it.

For runs with no bus (virtual-time simulations, tests of the tasks) and for reading the
daemon's outputs in-process. It implements the same declare/put/put_json/put_profile as
SignalPublisher; a profile is kept as its payload (a dict).

``put`` is the light path of a virtual-time run: it stores one tuple per handle in a list made at
``declare`` (no dict per sample, no lock: a list item assignment is atomic under the GIL and each
handle has one writer task); ``latest`` and ``counts`` are built when read. ``wants(handle)``
says whether a put on that handle is kept at all (always, here; a subclass that keeps only some
signals lets a task skip the others).
"""

from __future__ import annotations

import threading
from typing import Any

from kilnd.signals.profiles import Decimals, profile_payload
from kilnd.signals.publisher import put_each


class MemoryPublisher:
    def __init__(self, keep_history: bool = False) -> None:
        self.suffixes: list[str] = []
        self.units: list[str] = []
        self.history: dict[str, list[tuple[float | None, Any, str]]] | None = {} if keep_history else None
        self._last: list[Any] = []  # (value, quality, ts, extra) or a put_json dict; None: nothing yet
        self._n: list[int] = []
        self._hist: list[list | None] = []
        self._handle: dict[str, int] = {}
        self._lock = threading.Lock()  # declare only

    def declare(self, suffix: str, unit: str = "") -> int:
        """The handle of ``suffix`` (the same one if it was declared before, as on the bus)."""
        with self._lock:
            h = self._handle.get(suffix)
            if h is not None:
                return h
            self._handle[suffix] = len(self.suffixes)
            self.suffixes.append(suffix)
            self.units.append(unit)
            self._last.append(None)
            self._n.append(0)
            hist = None
            if self.history is not None:
                hist = self.history[suffix] = []
            self._hist.append(hist)
            return len(self.suffixes) - 1

    def wants(self, handle: int) -> bool:
        return True

    def put(self, handle: int, value: Any, quality: str = "good", ts: float | None = None, **extra: Any) -> bool:
        if value.__class__ is float and value - value != 0.0:  # NaN, inf: no value, bad
            value, quality = None, "bad"
        self._last[handle] = (value, quality, ts, extra)
        self._n[handle] += 1
        h = self._hist[handle]
        if h is not None:
            h.append((ts, value, quality))
        return True

    def put_many(
        self,
        handles: list[int],
        values: list[float],
        qualities: list[str],
        ts: float,
        extras: dict[str, list[Any]] | None = None,
    ) -> int:
        if not extras and self.history is None and type(self).put is MemoryPublisher.put:
            # put() of each, inline (a virtual-time run's thermal task puts ~150 a cycle)
            last, counts = self._last, self._n
            empty: dict[str, Any] = {}
            for h, v, q in zip(handles, values, qualities):
                if v.__class__ is float and v - v != 0.0:
                    last[h] = (None, "bad", ts, empty)
                else:
                    last[h] = (v, q, ts, empty)
                counts[h] += 1
            return len(handles)
        return put_each(self.put, handles, values, qualities, ts, extras)

    def put_json(self, handle: int, obj: dict) -> bool:
        self._last[handle] = dict(obj)
        self._n[handle] += 1
        return True

    def put_profile(
        self,
        handle: int,
        positions_m: Any,
        values: Any,
        quality: Any,
        ts: float,
        revolution: int,
        decimals: Decimals = (None, None),
    ) -> bool:
        """Keep the profile as its payload (the dict the bus's JSON decodes to)."""
        obj = profile_payload(positions_m, values, self.units[handle], quality, ts, revolution, decimals)
        return self.put_json(handle, obj)

    def republish_many(self, handles: list[int], ts: float) -> list[int]:
        return [h for h in handles if not self.republish(h, ts)]

    def republish(self, handle: int, ts: float) -> bool:
        last = self._last[handle]
        if last.__class__ is tuple and len(last) == 2:
            last = last[0]
        if not isinstance(last, dict) or "ts" not in last:
            return False
        self._last[handle] = (last, ts)  # the object is copied with its new ts when read
        self._n[handle] += 1
        return True

    def _sample(self, handle: int) -> dict[str, Any]:
        s = self._last[handle]
        if isinstance(s, dict):
            return s
        if len(s) == 2:  # republished: the object and its new time
            return {**s[0], "ts": s[1]}
        value, quality, ts, extra = s
        return {"value": value, "unit": self.units[handle], "quality": quality, "ts": ts, **extra}

    @property
    def latest(self) -> dict[str, dict[str, Any]]:
        """The latest sample (or status object) of every signal put at least once."""
        return {self.suffixes[h]: self._sample(h) for h in range(len(self._last)) if self._last[h] is not None}

    @property
    def counts(self) -> dict[str, int]:
        return dict(zip(self.suffixes, self._n))

    def value(self, suffix: str) -> Any:
        h = self._handle[suffix]
        if self._last[h] is None:
            raise KeyError(suffix)
        return self._sample(h)["value"]
