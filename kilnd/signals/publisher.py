"""What a task needs of the bus: declare a signal once at start, then put it by handle."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from kilnd.signals.profiles import Decimals


class Publisher(Protocol):
    def declare(self, suffix: str, unit: str) -> int: ...

    def put(self, handle: int, value: float, quality: str, ts: float, **extra) -> bool: ...

    def put_json(self, handle: int, obj: dict) -> bool: ...

    def put_profile(
        self,
        handle: int,
        positions_m: np.ndarray,
        values: np.ndarray,
        quality: np.ndarray | int | str,
        ts: float,
        revolution: int,
        decimals: Decimals = (None, None),
    ) -> bool:
        """An axial profile (kilnd.signals.profiles: the documented payload, the unit declared),
        its positions and values rounded to ``decimals`` (None: every digit)."""
        ...
