"""The one interface every backend implements for a task (ros2_control style).

A Hardware object belongs to one task and is used only from that task's thread. read() fills
the image's inputs in engineering units with a quality; write() sends the image's outputs.
Neither raises for a device fault and neither blocks past the device's budget: a fault shows as
BAD quality on the affected points and in health().
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from kilnd.io.image import IOImage


@dataclass(frozen=True)
class TruthSignal:
    """A ground-truth value a simulated plant exposes, published under {prefix}/sim/{signal}."""

    signal: str
    unit: str
    read: Callable[[], float]


class Hardware(Protocol):
    truth: list[TruthSignal]

    def open(self) -> None: ...

    def read(self, t: float, dt: float, image: IOImage) -> None: ...

    def write(self, t: float, dt: float, image: IOImage) -> None: ...

    def close(self) -> None: ...

    def health(self) -> dict[str, str]:
        """Device name -> 'ok' or a short reason."""


class Backend(Protocol):
    """What a registry entry's factory returns: hardware for each task."""

    def hardware(self, task: str, inputs: list, outputs: list) -> Hardware: ...
