"""What a task needs of the bus: declare a signal once at start, then put it by handle.

``put_many`` publishes a cycle's samples of many signals at once (one ``ts``). ``republish``
sends a handle's last status object again with a new ``ts``; False when it cannot, and then the
task builds the object and ``put_json``s it (``republish_many`` returns the handles it could
not). ``wants`` says whether a handle's samples are kept at all (a replay keeps only its
outputs), so a task may skip the others.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from kilnd.signals.profiles import Decimals


class Publisher(Protocol):
    def declare(self, suffix: str, unit: str) -> int: ...

    def put(self, handle: int, value: float, quality: str, ts: float, **extra) -> bool: ...

    def put_many(
        self,
        handles: list[int],
        values: list[float],
        qualities: list[str],
        ts: float,
        extras: dict[str, list[Any]] | None = None,
    ) -> int: ...

    def put_json(self, handle: int, obj: dict) -> bool: ...

    def republish(self, handle: int, ts: float) -> bool: ...

    def republish_many(self, handles: list[int], ts: float) -> list[int]: ...

    def wants(self, handle: int) -> bool: ...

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


def put_each(
    put: Callable[..., bool],
    handles: list[int],
    values: list[float],
    qualities: list[str],
    ts: float,
    extras: dict[str, list[Any]] | None = None,
) -> int:
    """``put_many`` as one ``put`` per sample (an extra that is None for a sample is left out),
    for a publisher with nothing faster to do."""
    if not extras:
        for h, v, q in zip(handles, values, qualities):
            put(h, v, q, ts)
        return len(handles)
    names = list(extras)
    for k, h in enumerate(handles):
        put(h, values[k], qualities[k], ts, **{n: extras[n][k] for n in names if extras[n][k] is not None})
    return len(handles)
