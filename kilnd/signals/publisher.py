"""What a task needs of the bus: declare a signal once at start, then put it by handle."""

from __future__ import annotations

from typing import Protocol


class Publisher(Protocol):
    def declare(self, suffix: str, unit: str) -> int: ...

    def put(self, handle: int, value: float, quality: str, ts: float, **extra) -> bool: ...

    def put_json(self, handle: int, obj: dict) -> bool: ...
