"""A soft publisher: keeps the latest sample of every signal in memory instead of sending it.

For runs with no bus (virtual-time simulations, tests of the tasks) and for reading the
daemon's outputs in-process. It implements the same declare/put/put_json/put_profile as
SignalPublisher; a profile is kept as its payload (a dict).
"""

from __future__ import annotations

import math
import threading
from typing import Any

from kilnd.signals.profiles import Decimals, profile_payload


class MemoryPublisher:
    def __init__(self, keep_history: bool = False) -> None:
        self.suffixes: list[str] = []
        self.units: list[str] = []
        self.latest: dict[str, dict[str, Any]] = {}
        self.history: dict[str, list[tuple[float | None, Any, str]]] | None = {} if keep_history else None
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def declare(self, suffix: str, unit: str = "") -> int:
        with self._lock:
            self.suffixes.append(suffix)
            self.units.append(unit)
            self.counts[suffix] = 0
            if self.history is not None:
                self.history[suffix] = []
            return len(self.suffixes) - 1

    def put(self, handle: int, value: Any, quality: str = "good", ts: float | None = None, **extra: Any) -> bool:
        key = self.suffixes[handle]
        if isinstance(value, float) and not math.isfinite(value):
            value, quality = None, "bad"
        sample = {"value": value, "unit": self.units[handle], "quality": quality, "ts": ts, **extra}
        with self._lock:
            self.latest[key] = sample
            self.counts[key] += 1
            if self.history is not None:
                self.history[key].append((ts, value, quality))
        return True

    def put_json(self, handle: int, obj: dict) -> bool:
        key = self.suffixes[handle]
        with self._lock:
            self.latest[key] = dict(obj)
            self.counts[key] += 1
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

    def value(self, suffix: str) -> Any:
        return self.latest[suffix]["value"]
