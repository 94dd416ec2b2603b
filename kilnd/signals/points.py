"""Points: one input or output of a task, named as on the bus, bound to a device channel."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

InputKind = Literal["thermocouple", "current_4_20", "analog", "encoder", "shell_profile"]
OutputKind = Literal["analog_out"]


@dataclass(frozen=True)
class Point:
    signal: str  # bus key suffix, e.g. "thermal/slice/3/t2"
    kind: str  # an InputKind or OutputKind
    device: str  # a name from [devices]
    channel: str  # the device's own channel name, e.g. "AIN50", "ai0", "DAC0"
    unit: str
    params: dict[str, Any] = field(default_factory=dict)  # tc type, span, scale, ...
